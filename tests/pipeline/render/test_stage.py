"""RenderStage: the views file and contact sheet it writes, its CLI flags, bad input, extras."""

from __future__ import annotations

import argparse
import sys

import h5py
import numpy as np
import pytest
import trimesh
from PIL import Image

from online.camera import intrinsics_from_fov
from online.configs import from_dict
from online.errors import InputError, MissingExtraError
from online.views import read_views
from pipeline.engine.stage import ObjectInfo, StageContext
from pipeline.render import render_views
from pipeline.render.render_config import RenderConfig
from pipeline.render.testmeshes import sample_mesh_dir
from pipeline.stages.render import RenderStage


def _ctx(tmp_path, mesh_path, **cfg):
    clean = tmp_path / "clean"
    clean.mkdir(exist_ok=True)
    if mesh_path is not None:
        (clean / "mesh.ply").write_bytes(mesh_path.read_bytes())
    out = tmp_path / "out"
    out.mkdir(exist_ok=True)
    base = dict(views=5, resolution=48, threads=2, samples=2)
    base.update(cfg)
    return StageContext(
        ObjectInfo("obj_0001"), out, {"clean": clean}, RenderConfig(**base), tmp_path
    )


@pytest.fixture(scope="module")
def airplane_ply(tmp_path_factory):
    return sample_mesh_dir() / "colored_airplane.ply"


def test_stage_writes_views_file_and_contact_sheet(tmp_path, airplane_ply):
    ctx = _ctx(tmp_path, airplane_ply)
    summary = RenderStage().run(ctx)
    path = ctx.out_dir / "views.h5"
    v = read_views(path)
    assert v.color.shape == (5, 48, 48, 3) and v.depth.shape == (5, 48, 48)
    assert v.K.shape == (5, 3, 3) and v.T_world_cam.shape == (5, 4, 4)
    assert (v.mask.sum(axis=(1, 2)) > 50).all()
    assert (v.depth[~v.mask] == 0).all() and (v.depth[v.mask] > 0).all()
    with h5py.File(path) as f:
        assert f["color"].chunks == (1, 48, 48, 3) and f["color"].compression == "gzip"
        assert f["depth"].chunks == (1, 48, 48) and f["mask"].chunks == (1, 48, 48)
        assert f.attrs["backend"] == "raycast"
    sheet = Image.open(ctx.out_dir / "contact_sheet.png")
    assert sheet.size[0] > 3 * 96 and sheet.size[1] >= 2 * 96
    assert summary["views"] == 5 and summary["empty_views"] == 0
    assert summary["rays_per_second"] > 0
    assert sorted(p.name for p in ctx.out_dir.iterdir()) == ["contact_sheet.png", "views.h5"]


@pytest.mark.parametrize("backend", ["raycast", "mitsuba", "blender"])
def test_stage_outputs_match_the_backend_render(tmp_path, airplane_ply, backend):
    """The stage renders into a uint8 colour buffer (quantized view by view); what it stores is
    bit for bit ``to_uint8`` of a direct float render, depth, masks and poses equal."""
    from online.views import to_uint8
    from pipeline.render import render_object
    from pipeline.render.mesh import load_mesh

    ctx = _ctx(tmp_path, airplane_ply, backend=backend)
    RenderStage().run(ctx)
    stored = read_views(ctx.out_dir / "views.h5", uint8_color=True)
    direct = render_object(load_mesh(airplane_ply), ctx.config)
    assert stored.color.dtype == np.uint8 and direct.color.dtype == np.float32
    assert np.array_equal(stored.T_world_cam, direct.T_world_cam)
    assert np.array_equal(stored.mask, direct.mask)
    assert np.array_equal(stored.depth, direct.depth)
    assert np.array_equal(stored.color, to_uint8(direct.color))
    u8 = render_object(load_mesh(airplane_ply), ctx.config, uint8_color=True)
    assert u8.color.dtype == np.uint8 and np.array_equal(u8.color, stored.color)


def test_uint8_view_buffer_quantizes_each_view_and_its_background():
    """By hand: put() of 0.5 → 128 (floor(127.5 + 0.5)), background (0.2, 0.4, 1.0) →
    (51, 102, 255) outside the mask; target() hands out a float view holding the background,
    commit() quantizes its masked pixels (0.25 → floor(63.75 + 0.5) = 64)."""
    from pipeline.render.common import ViewBuffer

    buf = ViewBuffer(2, 2, 3, background=(0.2, 0.4, 1.0), uint8_color=True)
    assert buf.color.dtype == np.uint8 and (buf.color == [51, 102, 255]).all()
    mask = np.array([[True, False, True], [False, False, True]])
    buf.put(0, np.full((2, 3, 3), 0.5), np.ones((2, 3)), mask)
    assert (buf.color[0][mask] == 128).all() and (buf.color[0][~mask] == [51, 102, 255]).all()
    color, depth, m = buf.target(1)
    assert color.dtype == np.float32 and np.allclose(color, [0.2, 0.4, 1.0])
    color[0, 0], m[0, 0] = (1.0, 0.0, 0.25), True  # a renderer writes hits: colour and mask
    buf.commit(1)
    assert buf.color[1, 0, 0].tolist() == [255, 0, 64] and buf.color[1, 1, 2].tolist() == [
        51,
        102,
        255,
    ]
    assert np.allclose(buf.target(1)[0], [0.2, 0.4, 1.0])  # the scratch is background again


@pytest.mark.parametrize("numpy_only", [False, True])
def test_commit_matches_to_uint8_on_random_colours(numpy_only):
    """The numba kernel and the numpy version both give to_uint8 bit for bit, also on values
    just around the rounding points (k + 0.5) / 255 and outside [0, 1]."""
    from online.views import to_uint8
    from pipeline.render.common import ViewBuffer

    rng = np.random.default_rng(0)
    c = rng.uniform(-0.1, 1.1, (64, 64, 3)).astype(np.float32)
    c[:8] = ((np.arange(8 * 64 * 3).reshape(8, 64, 3) % 255 + 0.5) / 255).astype(np.float32)
    mask = rng.random((64, 64)) < 0.6
    buf = ViewBuffer(1, 64, 64, uint8_color=True)
    color, _, m = buf.target(0)
    color[mask], m[:] = c[mask], mask
    buf.commit(0, numpy_only=numpy_only)
    np.testing.assert_array_equal(buf.color[0], np.where(mask[..., None], to_uint8(c), 0))


@pytest.mark.parametrize("problem", ["no_faces", "nan"])
def test_bad_mesh_is_an_input_error_and_nothing_is_written(tmp_path, problem):
    bad = tmp_path / "bad.ply"
    if problem == "no_faces":
        trimesh.PointCloud(np.random.default_rng(0).normal(size=(20, 3))).export(bad)
    else:
        src = trimesh.creation.icosphere(1)
        v = np.array(src.vertices)
        v[:2] = np.nan
        trimesh.Trimesh(v, src.faces, process=False).export(bad)
    ctx = _ctx(tmp_path, bad)
    with pytest.raises(InputError) as err:
        RenderStage().run(ctx)
    assert "mesh.ply" in str(err.value)
    assert ("faces" if problem == "no_faces" else "NaN") in str(err.value)
    assert list(ctx.out_dir.iterdir()) == []


def test_missing_mesh_is_an_input_error(tmp_path):
    ctx = _ctx(tmp_path, None)
    with pytest.raises(InputError, match="not found"):
        RenderStage().run(ctx)


def test_cli_flags():
    p = argparse.ArgumentParser()
    RenderStage.add_cli_args(p)
    args = p.parse_args(["--render-backend", "blender", "--views", "7", "--resolution", "256"])
    assert RenderStage.cli_overrides(args) == {"backend": "blender", "views": 7, "resolution": 256}
    assert RenderStage.cli_overrides(p.parse_args([])) == {
        "backend": None,
        "views": None,
        "resolution": None,
    }
    with pytest.raises(SystemExit):
        p.parse_args(["--render-backend", "povray"])


def test_config_defaults_are_the_papers_and_keys_are_strict():
    cfg = RenderConfig()
    assert (cfg.backend, cfg.views, cfg.resolution) == ("raycast", 40, 1024)
    cfg = from_dict(RenderConfig, {"backend": "mitsuba", "views": 12, "up": [0, 1, 0]})
    assert cfg.up == (0.0, 1.0, 0.0)
    with pytest.raises(ValueError, match="render.veiws"):
        from_dict(RenderConfig, {"veiws": 3}, "render")
    with pytest.raises(ValueError, match="backend"):
        RenderConfig(backend="povray")


@pytest.mark.parametrize("backend, module", [("mitsuba", "mitsuba"), ("blender", "bpy")])
def test_missing_backend_package_names_the_extra(monkeypatch, airplane_open, backend, module):
    import pipeline.render.blender_backend as bb

    monkeypatch.setitem(sys.modules, module, None)  # makes `import <module>` fail
    monkeypatch.setattr(bb, "_SESSION", None)
    K = intrinsics_from_fov(32, 32, 60.0)[None]
    with pytest.raises(MissingExtraError, match=rf"priorlib\[{backend}\]"):
        render_views(airplane_open, K, np.eye(4)[None], 32, 32, RenderConfig(backend=backend))
