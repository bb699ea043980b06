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
from pipeline.render import render_views
from pipeline.render.config import RenderConfig
from pipeline.render.stage import RenderStage
from pipeline.render.testmeshes import sample_mesh_dir
from pipeline.stage import ObjectInfo, StageContext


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


def test_stage_outputs_match_the_backend_render(tmp_path, airplane_ply):
    """The stored views equal a direct render (colour up to uint8 rounding), poses included."""
    from pipeline.render import render_object
    from pipeline.render.mesh import load_mesh

    ctx = _ctx(tmp_path, airplane_ply, backend="mitsuba")
    RenderStage().run(ctx)
    stored = read_views(ctx.out_dir / "views.h5")
    direct = render_object(load_mesh(airplane_ply), ctx.config)
    assert np.array_equal(stored.T_world_cam, direct.T_world_cam)
    assert np.array_equal(stored.mask, direct.mask)
    assert np.allclose(stored.depth, direct.depth)
    assert np.abs(stored.color - direct.color).max() <= 0.5 / 255 + 1e-6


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
    args = p.parse_args(["--backend", "blender", "--views", "7", "--resolution", "256"])
    assert RenderStage.cli_overrides(args) == {"backend": "blender", "views": 7, "resolution": 256}
    assert RenderStage.cli_overrides(p.parse_args([])) == {
        "backend": None, "views": None, "resolution": None
    }  # fmt: skip
    with pytest.raises(SystemExit):
        p.parse_args(["--backend", "povray"])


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
