"""The fit stage (views.h5 → model.safetensors, fit_report.json, mesh.ply) and `priorlib mesh`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from online.configs import from_dict
from online.errors import InputError
from pipeline.engine.stage import ObjectInfo, StageContext
from pipeline.stages.fit import FitStage, FitStageConfig


@pytest.fixture(scope="module")
def views_h5(tmp_path_factory):
    import pymeshlab
    import trimesh

    from online.raycast import raycast_views
    from online.views import write_views

    torch.set_num_threads(2)
    path = Path(pymeshlab.__file__).parent / "tests" / "sample_meshes" / "bunny.obj"
    m = trimesh.load(path, process=False)
    v = (m.vertices - m.bounds.mean(0)) / m.extents.max() * 0.15
    out = tmp_path_factory.mktemp("render") / "views.h5"
    write_views(out, raycast_views(v, m.faces, n_views=16, size=64))
    return out


def _run(views_h5: Path, tmp_path: Path, **cfg):
    stage = FitStage()
    config = from_dict(FitStageConfig, {"steps": 150, "rays": 1024, "backend": "cpu", **cfg})
    out = tmp_path / f"out{len(list(tmp_path.glob('out*')))}"
    out.mkdir()
    ctx = StageContext(
        obj=ObjectInfo(id="obj_0001", class_name="bunny"),
        out_dir=out,
        inputs={"render": views_h5.parent},
        config=config,
        workdir=tmp_path,
    )
    return stage.run(ctx), out


def test_fit_stage_writes_model_report_and_preview(views_h5, tmp_path):
    from online.model.store import load_model

    summary, out = _run(views_h5, tmp_path)
    assert FitStage.name == "fit" and FitStage.upstream == ("render",)
    assert (out / FitStage.main_output).is_file()
    report = json.loads((out / "fit_report.json").read_text())
    assert report["object_id"] == "obj_0001" and report["steps"] == 150
    assert len(report["loss_curve"]) >= 6
    assert report["loss_curve"][-1]["total"] < report["loss_curve"][0]["total"]
    assert report["heldout"]["depth_mae_cm"] == summary["heldout_depth_mae_cm"]
    model, meta = load_model(out / "model.safetensors")
    assert meta["object_id"] == "obj_0001" and len(meta["views"]["K"]) == 14
    assert np.all(model.box_max > model.box_min)
    assert (out / "mesh.ply").is_file() and summary["preview_faces"] > 0
    json.dumps(summary)  # JSON-able


def test_fit_stage_config_from_workflow_dict():
    cfg = from_dict(FitStageConfig, {"steps": 10, "model": {"hidden": 16}, "preview_mesh": False})
    assert cfg.model.hidden == 16 and cfg.rays == 9600 and cfg.lr_grid == 5e-3
    with pytest.raises(ValueError, match="unknown setting"):
        from_dict(FitStageConfig, {"stepz": 10})
    p = argparse.ArgumentParser()
    FitStage.add_cli_args(p)
    over = FitStage.cli_overrides(p.parse_args(["--steps", "7", "--fit-backend", "torch"]))
    assert over == {"steps": 7, "rays": None, "backend": "torch", "device": None, "batch": None}


def test_fit_stage_bad_inputs(tmp_path, views_h5):
    missing = tmp_path / "none" / "views.h5"
    missing.parent.mkdir()
    with pytest.raises(InputError, match="views file not found"):
        _run(missing, tmp_path)
    from online.views import read_views, write_views

    vs = read_views(views_h5)
    vs.mask[:] = False
    vs.depth[:] = 0
    empty = tmp_path / "empty" / "views.h5"
    write_views(empty, vs)
    with pytest.raises(InputError, match="no view shows the object"):
        _run(empty, tmp_path)
    assert not [p for d in tmp_path.glob("out*") for p in d.iterdir()]  # nothing half written


def _mesh_cli(argv):
    from pipeline.commands import mesh as meshcmd

    parser = argparse.ArgumentParser(prog="priorlib")
    sub = parser.add_subparsers()
    meshcmd.register(sub)
    args = parser.parse_args(argv)
    return args.func(args)


def test_mesh_command_from_work_directory(views_h5, tmp_path, capsys):
    import trimesh

    _, out = _run(views_h5, tmp_path, preview_mesh=False)
    work = tmp_path / "work"
    (work / "objects" / "obj_0001").mkdir(parents=True)
    out.rename(work / "objects" / "obj_0001" / "fit")
    ply, glb = tmp_path / "m.ply", tmp_path / "m.glb"
    capsys.readouterr()
    assert (
        _mesh_cli(["mesh", str(work), "--object", "obj_0001", "-o", str(ply), "--grid", "48"]) == 0
    )
    bar = capsys.readouterr().err.replace("\r", "\n").splitlines()
    # progress: the occupancy in 1 chunk (48² points an x value, 113 x values a chunk),
    # marching cubes, colours
    assert any(ln.startswith("mesh obj_0001: 100%") and "3/3 step" in ln for ln in bar), bar
    assert (
        _mesh_cli(["mesh", str(work), "--object", "obj_0001", "-o", str(glb), "--voxel", "0.01"])
        == 0
    )
    a = trimesh.load(ply, process=False)
    assert len(a.faces) > 100 and a.visual.vertex_colors.shape[0] == len(a.vertices)
    b = trimesh.load(glb, force="mesh", process=False)  # as a glTF viewer sees it: Y-up
    assert len(b.faces) > 50
    # glTF (x, y, z) = scene (x, z, -y): scene up (+z) is glTF +y
    lo, hi = a.bounds
    np.testing.assert_allclose(b.bounds[0], [lo[0], lo[2], -hi[1]], atol=0.02)
    np.testing.assert_allclose(b.bounds[1], [hi[0], hi[2], -lo[1]], atol=0.02)
    from online.gltf import load_mesh

    np.testing.assert_allclose(load_mesh(glb).bounds, a.bounds, atol=0.02)  # back in the scene
    with pytest.raises(InputError, match="no fitted model"):
        _mesh_cli(["mesh", str(work), "--object", "obj_9999", "-o", str(ply)])
    with pytest.raises(InputError, match=r"\.ply or \.glb"):
        _mesh_cli(["mesh", str(work), "--object", "obj_0001", "-o", str(tmp_path / "m.obj")])
    with pytest.raises(SystemExit):
        _mesh_cli(
            [
                "mesh",
                str(work),
                "--object",
                "obj_0001",
                "-o",
                str(ply),
                "--grid",
                "8",
                "--voxel",
                "1",
            ]
        )
