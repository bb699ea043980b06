"""``priorlib build REC`` of one's own recording (a TUM RGB-D folder, a ROS bag) with the
recording flags priorlib-map takes (--masks, --poses, --intrinsics, --depth-scale, ...): the
same frames as a TUM folder and as a ROS 1 bag ingest to the same objects, byte for byte; a
mask edited re-ingests; the bag builds a library; bad flags exit 2."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from PIL import Image

from tests.online.sequences.writers import color_stamps, write_bag, write_tum, write_tum_poses

pytest.importorskip("rosbags")
pytest.importorskip("open3d")
pytest.importorskip("h5py")

WORKFLOW = """
name: rectest
ingest: {sequence: {min_pixels: 10}}
embed: {clip_model: ViT-B-32, download: false, optional: true}
fit: {steps: 4, rays: 256, preview_mesh: false, holdout_views: 0}
frames: {max_views: 3, min_pixels: 10}
"""


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    """The same 6 frames (two meshes ray cast at 160×120, depth on whole millimetres) as a TUM
    folder (masks by colour stem), a ROS 1 bag without poses (masks by number), one TUM
    trajectory for both."""
    from tests.online.mapping.scenes import _meshes, _sequence

    frames = [
        replace(f, depth=(np.round(np.asarray(f.depth, np.float64) * 1000) / 1000).astype("f4"))
        for f in _sequence(_meshes(), 6)
    ]
    root = tmp_path_factory.mktemp("rec")
    tum = write_tum(root / "room_tum", frames, gt=False)
    bag = write_bag(root / "room.bag", frames, with_poses=False)
    (root / "masks").mkdir()
    for i, f in enumerate(frames):
        Image.fromarray(np.asarray(f.instances).astype(np.uint16)).save(root / "masks" / f"{i}.png")
    traj = write_tum_poses(root / "traj.txt", color_stamps(6), [f.T_world_cam for f in frames])
    (root / "wf.yaml").write_text(WORKFLOW)
    K = frames[0].K
    return {
        "root": root,
        "tum": tum,
        "bag": bag,
        "traj": traj,
        "intr": [str(K[0, 0]), str(K[1, 1]), str(K[0, 2]), str(K[1, 2])],
    }


def _main(rec, cmd, src, out, *flags) -> int:
    from pipeline.cli import main

    args = [cmd, str(src), "-o", str(out), "--workflow", str(rec["root"] / "wf.yaml"), "--quiet"]
    return main([*args, *flags])


def _digests(workdir) -> dict[str, str]:
    doc = json.loads((workdir / "ingest" / "manifest.json").read_text())
    return {o["id"]: o["digest"] for o in doc["objects"] if o["keep"]}


def test_tum_folder_and_bag_ingest_the_same_objects(rec, tmp_path):
    tum_flags = ["--masks", str(rec["tum"] / "masks"), "--poses", str(rec["traj"])]
    assert (
        _main(
            rec, "clean", rec["tum"], tmp_path / "w_tum", *tum_flags, "--intrinsics", *rec["intr"]
        )
        == 0
    )
    bag_flags = ["--masks", str(rec["root"] / "masks"), "--poses", str(rec["traj"])]
    assert _main(rec, "clean", rec["bag"], tmp_path / "w_bag", *bag_flags) == 0
    tum, bag = _digests(tmp_path / "w_tum"), _digests(tmp_path / "w_bag")
    assert sorted(tum) == ["obj_0001", "obj_0002"] and tum == bag
    # the bag's ingest is keyed on its masks: one object's pixels edited in one mask
    masks = tmp_path / "masks"
    masks.mkdir()
    for p in (rec["root"] / "masks").iterdir():
        (masks / p.name).write_bytes(p.read_bytes())
    m = np.asarray(Image.open(masks / "2.png")).copy()
    assert (m == 2).any()
    m[m == 2] = 0
    Image.fromarray(m).save(masks / "2.png")
    flags = ["--masks", str(masks), "--poses", str(rec["traj"])]
    assert _main(rec, "clean", rec["bag"], tmp_path / "w_edit", *flags) == 0
    edit = _digests(tmp_path / "w_edit")
    assert edit["obj_0001"] == bag["obj_0001"] and edit["obj_0002"] != bag["obj_0002"]
    saved = json.loads((tmp_path / "w_edit" / "ingest" / "manifest.json").read_text())
    rc = saved["config"]["sequence"]["recording"]
    assert rc["masks"] == str(masks.resolve()) and rc["poses"] == str(rec["traj"].resolve())


def test_bag_builds_a_library(rec, tmp_path):
    from online.library import Library

    lib = tmp_path / "lib.h5"
    flags = ["--masks", str(rec["root"] / "masks"), "--poses", str(rec["traj"])]
    assert _main(rec, "build", rec["bag"], lib, *flags) == 0
    with Library(lib) as L:
        assert sorted(L.ids) == ["obj_0001", "obj_0002"]
        assert L.info("obj_0001").source_kind == "sequence"


def test_recording_flags_refused_where_they_do_not_apply(rec, tmp_path, capsys):
    # a bag without a pose topic and no --poses
    assert _main(rec, "clean", rec["bag"], tmp_path / "w1") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "room.bag: no pose topic" in err[0], err
    # --masks for a layout that has its own
    from online.sequences import write_vmap_replica
    from tests.online.mapping.scenes import _meshes, _sequence

    vmap = tmp_path / "vmap"
    write_vmap_replica(vmap, _sequence(_meshes(), 2))
    out = tmp_path / "w2"
    assert _main(rec, "clean", vmap, out, "--masks", str(rec["root"] / "masks")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--masks: for the rosbag and tum layouts, not replica" in err[0], err
    assert not out.exists()


def test_a_segmenters_masks_ingest_one_object_each_with_associate(rec, tmp_path):
    """Masks numbered anew in every frame (a segmenter's): without --associate each frame's
    ids are objects of their own; with it the two meshes are two objects, as with the
    consistent masks, each from all 6 frames."""
    rng = np.random.default_rng(3)
    seg = tmp_path / "seg"
    seg.mkdir()
    for p in sorted((rec["root"] / "masks").iterdir()):
        m = np.asarray(Image.open(p)).astype(np.int64)
        new = rng.choice(np.arange(1, 500), size=m.max() + 1, replace=False)
        new[0] = 0
        Image.fromarray(new[m].astype(np.uint16)).save(seg / p.name)
    flags = ["--masks", str(seg), "--poses", str(rec["traj"])]
    assert _main(rec, "clean", rec["bag"], tmp_path / "w_raw", *flags) == 0
    assert len(_digests(tmp_path / "w_raw")) > 2
    assert _main(rec, "clean", rec["bag"], tmp_path / "w", *flags, "--associate") == 0
    doc = json.loads((tmp_path / "w" / "ingest" / "manifest.json").read_text())
    assert [o["id"] for o in doc["objects"] if o["keep"]] == ["obj_0001", "obj_0002"]
    assert doc["config"]["sequence"]["associate"] is True


def test_no_masks_segment_geometric_ingests_the_objects_on_a_floor(rec, tmp_path):
    """``--segment geometric``: four objects above a floor, no masks (the ground truth's
    ids zeroed): all but at most one found, at most two spurious."""
    from online.sequences import write_vmap_replica
    from tests.online.mapping.scenes import on_floor_scene

    _, frames = on_floor_scene(0.55, 30)
    write_vmap_replica(tmp_path / "seq", [replace(f, instances=np.zeros_like(f.instances))
                                          for f in frames])  # fmt: skip
    assert _main(rec, "clean", tmp_path / "seq", tmp_path / "w", "--segment", "geometric") == 0
    doc = json.loads((tmp_path / "w" / "ingest" / "manifest.json").read_text())
    kept = [o["id"] for o in doc["objects"] if o["keep"]]
    assert 3 <= len(kept) <= 6, doc["objects"]
    gone = [o for o in doc["objects"] if not o["keep"]]
    assert all("reason" in o for o in gone), gone
