"""``priorlib evaluate`` of a map made from one's own recording: a ROS 1 bag without poses
mapped with --poses and --masks is culled with the frames, camera and poses the map used
(report.json's recording options, MAP/trajectory.txt), and scores as the same frames mapped
from vMAP's layout."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from PIL import Image

from online.sequences import write_vmap_replica
from tests.online.sequences.test_tum import _map
from tests.online.sequences.writers import color_stamps, write_bag, write_tum_poses

pytest.importorskip("rosbags")
pytest.importorskip("open3d")


def _evaluate(mapdir, scene, *flags) -> int:
    from pipeline.cli import main

    return main(["evaluate", str(mapdir), "--scene", str(scene), "--quiet", *flags])


def test_bag_map_evaluates_like_the_vmap_layout(tmp_path):
    from tests.online.mapping.scenes import _meshes, _sequence

    meshes = _meshes()
    frames = [
        replace(f, depth=(np.round(np.asarray(f.depth, np.float64) * 1000) / 1000).astype("f4"))
        for f in _sequence(meshes, 6)
    ]
    scene = tmp_path / "scene"
    (scene / "meshes").mkdir(parents=True)
    for k, m in enumerate(meshes, 1):  # mesh k is instance k + 1
        m.export(scene / "meshes" / f"obj_{k}.ply")
    write_vmap_replica(tmp_path / "vmap", frames)
    assert _map(tmp_path / "vmap", tmp_path / "map_vmap") == 0
    bag = write_bag(tmp_path / "room.bag", frames, with_poses=False)
    masks = tmp_path / "masks"
    masks.mkdir()
    for i, f in enumerate(frames):
        Image.fromarray(np.asarray(f.instances).astype(np.uint8)).save(masks / f"{i}.png")
    traj = write_tum_poses(tmp_path / "t.txt", color_stamps(6), [f.T_world_cam for f in frames])
    out = tmp_path / "map_bag"
    assert _map(bag, out, "--masks", str(masks), "--poses", str(traj)) == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["recording"]["poses"] == str(traj.resolve()) and rep["sequence"].endswith(".bag")
    docs = {}
    for name in ("vmap", "bag"):
        assert _evaluate(tmp_path / f"map_{name}", scene, "--points", "3000") == 0
        docs[name] = json.loads((tmp_path / f"map_{name}" / "eval" / "metrics.json").read_text())
    assert docs["bag"]["seen"]["culling"]["frames"] == 6
    assert docs["bag"]["seen"]["culling"]["frames_from"] == "report.json"
    for proto in ("whole", "seen"):
        a, b = docs["vmap"][proto]["mean"], docs["bag"][proto]["mean"]
        for key in ("accuracy_cm", "completion_cm"):
            assert abs(a[key] - b[key]) <= 0.05, (proto, key, a, b)
    # the trajectory the map wrote is what culling uses: without it, exit 2 naming the map
    (out / "trajectory.txt").unlink()
    assert _evaluate(out, scene, "-o", str(tmp_path / "e2")) == 2
    assert not (tmp_path / "e2").exists()
