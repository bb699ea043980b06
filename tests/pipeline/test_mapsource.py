"""``priorlib-map --save-models`` and ``priorlib build MAP_OUT``: library entries from a map's
models, without refitting."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from tests.maphelpers import assert_map_ran

pytest.importorskip("open3d")
pytest.importorskip("h5py")
try:
    import rerun  # noqa: F401 - the rerun extra: the oracle run is recorded too

    has_rerun = True
except ImportError:
    has_rerun = False

WORKFLOW = """
name: maptest
embed: {clip_model: ViT-B-32, download: false, optional: true}
synth: {size: 64}
"""


@pytest.fixture(scope="module")
def mapped(tmp_path_factory):
    from online.mapping.cli import main as map_main
    from pipeline.scenes.make_sequence import SequenceSpec, make_sequence
    from pipeline.scenes.synthetic import SceneSpec, write_scene

    root = tmp_path_factory.mktemp("mapsrc")
    write_scene(root / "scene", SceneSpec(n_objects=1, traps=False))
    make_sequence(root / "scene", root / "seq", SequenceSpec(frames=4, width=200))
    (root / "wf.yaml").write_text(WORKFLOW)
    out = root / "map"
    rc = map_main(
        [
            str(root / "seq"),
            "-o",
            str(out),
            "--save-models",
            "--rays",
            "256",
            "--keyframe-every",
            "2",
            "--quiet",
            "--voxel",
            "0.02",
        ]
    )
    assert_map_ran(rc, out)
    return root, out


def test_save_models_writes_model_box_frame_and_keyframe_poses(mapped):
    from online.model.store import load_state
    from online.sequences import VmapReplicaSequence

    root, out = mapped
    rep = json.loads((out / "report.json").read_text())["objects"]
    assert sorted(rep) == ["obj_0003"]
    _, meta = load_state(out / "models" / "obj_0003" / "model.safetensors")
    assert meta["keyframes"] == rep["obj_0003"]["keyframes"] == [0, 2]
    assert meta["instance_id"] == 3 and meta["frames_seen"] == 4
    np.testing.assert_array_equal(meta["T_world_model"], np.eye(4))  # no prior: world frame
    seq = VmapReplicaSequence(root / "seq")
    np.testing.assert_allclose(meta["views"]["T_world_cam"], [seq.poses[0], seq.poses[2]])
    np.testing.assert_allclose(meta["views"]["K"][0], seq.K)
    assert meta["views"]["hw"] == [113, 200] and len(meta["box_min"]) == 3


def test_build_from_map_output_does_not_refit(mapped, tmp_path):
    from online.library import Library
    from online.model.store import load_state
    from pipeline.cli import main
    from pipeline.commands.inspect import describe

    root, out = mapped
    lib = tmp_path / "lib.h5"
    argv = ["build", str(out), "-o", str(lib), "--workflow", str(root / "wf.yaml"), "--quiet"]
    assert main(argv) == 0
    run = json.loads((tmp_path / "lib.h5.work" / "last_run.json").read_text())["events"]
    assert [(e["stage"], e["action"]) for e in run] == [("synth", "ran"), ("embed", "ran")]
    saved, _ = load_state(out / "models" / "obj_0003" / "model.safetensors")
    with Library(lib) as L:
        tensors, _ = L.model_state("obj_0003")
        assert sorted(tensors) == sorted(saved)
        for k in saved:  # the map's parameters, bit for bit
            np.testing.assert_array_equal(tensors[k], saved[k])
        r = L.info("obj_0003")
        assert r.n_views == 2 and r.instance_id == 3
    p = describe(lib)["objects"][0]["provenance"]
    assert p["source"] == "sequence" and p["route"] == "map" and p["frames"] == [0, 2]
    assert p["path"] == str((root / "seq").resolve()) and p["map"] == str(out)
    # the library serves as oracle prior for the same instance
    from online.mapping.cli import main as map_main

    o2 = tmp_path / "map2"
    rc = map_main(
        [
            str(root / "seq"),
            "-o",
            str(o2),
            "--library",
            str(lib),
            "--oracle-priors",
            "--steps-per-frame",
            "0",
            "--max-frames",
            "1",
            "--quiet",
            "--voxel",
            "0.02",
            *(["--rerun", str(o2 / "run.rrd")] if has_rerun else []),
        ]
    )
    assert_map_ran(rc, o2)
    tries = json.loads((o2 / "report.json").read_text())["objects"]["obj_0003"]["prior"]
    assert tries[0]["match"] == "obj_0003" and tries[0]["accepted"]
    if has_rerun:  # the try in the recording: a green box labelled with it, a log line
        _prior_try_recorded(o2 / "run.rrd", tries[0])


def _prior_try_recorded(rrd, entry: dict) -> None:
    from tests.online.mapping.test_rerunlog import column, read_rrd

    rec = read_rrd(rrd)
    boxes = rec["/world/priors/obj_0003"]
    ((frame, label),) = column(boxes, "Boxes3D:labels")
    assert frame == entry["frame"] == 0 and label.startswith("obj_0003: obj_0003"), label
    assert "accepted" in label and column(boxes, "Boxes3D:colors")[0][1] == 0x28C83CFF  # green
    ((_, line),) = column(rec["/priors/log"], "TextLog:text")
    assert line.startswith("frame 0: obj_0003: ") and "accepted" in line, line
    assert len(column(rec["/world/priors/tries"], "Points3D:positions")) == 1
    labels = {
        c["class_id"]: c["class_description"]["info"]["label"]
        for c in column(rec["/world"], "AnnotationContext:context")[-1][1]
    }
    assert labels[3].startswith("obj_0003 ← obj_0003 ("), labels  # the library object, its class


def test_bad_map_outputs(mapped, tmp_path, capsys):
    from online.mapping.cli import main as map_main
    from pipeline.cli import main

    root, out = mapped
    bad = tmp_path / "map"
    shutil.copytree(out, bad)
    (bad / "models" / "obj_0003" / "model.safetensors").write_bytes(b"not a model")
    lib = tmp_path / "lib.h5"
    assert main(["build", str(bad), "-o", str(lib), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "obj_0003/model.safetensors" in err[0], err
    assert not lib.exists() and not (tmp_path / "lib.h5.work").exists()
    shutil.rmtree(bad / "models" / "obj_0003")
    assert main(["build", str(bad), "-o", str(lib), "--quiet"]) == 2
    assert "holds no saved models" in capsys.readouterr().err
    assert (
        map_main(
            [
                str(root / "seq"),
                "-o",
                str(tmp_path / "t"),
                "--method",
                "tsdf",
                "--save-models",
                "--quiet",
            ]
        )
        == 2
    )
    assert "--save-models" in capsys.readouterr().err
