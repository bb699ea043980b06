"""online.sequences.odometry: poses tracked from the frames (``priorlib-map --odometry``), on
frames ray cast from real meshes (pymeshlab's bunny and cow) by a camera moving 7.5° a frame."""

from __future__ import annotations

import json

import numpy as np
import pytest

from online.errors import InputError
from online.sequences.odometry import ate, odometry_poses
from tests.maphelpers import map_argv
from tests.online.mapping.scenes import _meshes, _sequence


def test_ate_of_a_hand_made_offset_is_zero_and_of_a_shift_is_the_shift():
    G = np.repeat(np.eye(4)[None], 3, 0)
    G[:, 0, 3] = [0.0, 1.0, 2.0]
    P = G.copy()
    P[:, :3, 3] += [5.0, -1.0, 2.0]  # the same path elsewhere: aligned away
    assert ate(P, G)[0] == pytest.approx(0.0, abs=1e-12)
    P = G.copy()
    P[1, 1, 3] = 0.3  # one point 0.3 m off a line: the fit spreads it
    assert 0.05 < ate(P, G)[0] < 0.3


@pytest.fixture(scope="module")
def walk():
    frames = _sequence(_meshes(), 12, arc=np.pi / 2)
    return frames


def test_tracked_poses_follow_the_true_ones(walk):
    P = odometry_poses(((f.color, f.depth) for f in walk), walk[0].K)
    G = np.stack([f.T_world_cam for f in walk])
    G = np.linalg.inv(G[0]) @ G  # the world of --odometry: the first camera
    np.testing.assert_allclose(P[0], np.eye(4))
    assert ate(P, G)[0] < 0.01, ate(P, G)  # measured: 0.48 cm


def test_a_frame_without_depth_is_said_with_its_number(walk):
    empty = [(f.color, f.depth) for f in walk[:3]]
    empty[2] = (empty[2][0], np.zeros_like(empty[2][1]))
    with pytest.raises(InputError, match="lost track at frame 2"):
        odometry_poses(empty, walk[0].K)


def test_map_with_odometry_records_its_trajectory(walk, tmp_path):
    from online.mapping.cli import main
    from online.sequences import write_vmap_replica

    write_vmap_replica(tmp_path / "seq", walk)
    out = tmp_path / "out"
    argv = map_argv(tmp_path / "seq", out, "--method", "tsdf", "--odometry", K=walk[0].K)
    assert main(argv) == 0
    doc = json.loads((out / "report.json").read_text())
    assert doc["poses"]["source"] == "odometry"
    rows = np.loadtxt(out / "trajectory.txt", ndmin=2)
    assert rows.shape == (len(walk), 8)
    np.testing.assert_allclose(rows[0, 1:], [0, 0, 0, 0, 0, 0, 1], atol=1e-9)
    assert main(map_argv(tmp_path / "seq", tmp_path / "o2", "--odometry", "--poses", "x")) == 2


@pytest.mark.parametrize("kind", ["mcap", "ros1", "tum"])
def test_a_recording_without_poses_maps_with_odometry_and_scores_aligned(walk, tmp_path, kind):
    """A bag without a pose topic, or a TUM folder without groundtruth.txt, maps with
    --odometry (no poses asked for), and ``priorlib evaluate --align-to`` its true poses scores
    it as the map made with them."""
    from online.mapping.cli import main
    from online.sequences import write_vmap_replica
    from pipeline.cli import main as pipeline
    from tests.online.sequences.writers import write_recording, write_tum

    pytest.importorskip("rosbags")
    write_vmap_replica(tmp_path / "seq", walk)
    rec = tmp_path / "rec"  # the bag, its masks and the true poses truth.txt
    src = write_recording(tmp_path / "seq", rec, "mcap" if kind == "tum" else kind)
    masks = rec / "masks"
    if kind == "tum":
        src = write_tum(tmp_path / "tum", walk, gt=False)
        masks = src / "masks"  # named by the colour stamps
    scene = tmp_path / "scene"
    (scene / "meshes").mkdir(parents=True)
    for k, m in enumerate(_meshes(), 1):  # mesh k is instance k + 1
        m.export(scene / "meshes" / f"obj_{k}.ply")
    flags = ("--method", "tsdf", "--masks", str(masks))
    assert main(map_argv(src, tmp_path / "out", *flags, K=walk[0].K)) == 2  # no poses
    assert not (tmp_path / "out").exists()
    assert main(map_argv(src, tmp_path / "odo", *flags, "--odometry", K=walk[0].K)) == 0
    assert main(map_argv(tmp_path / "seq", tmp_path / "true", "--method", "tsdf", K=walk[0].K)) == 0
    means = {}
    for name, extra in (("odo", ["--align-to", str(rec / "truth.txt")]), ("true", [])):
        argv = ["evaluate", str(tmp_path / name), "--scene", str(scene), "--quiet"]
        assert pipeline([*argv, "--protocol", "whole", "--points", "3000", *extra]) == 0
        means[name] = json.loads((tmp_path / name / "eval" / "metrics.json").read_text())
    aligned = means["odo"]["aligned"]
    assert aligned["ate_rmse_cm"] < 1.0 and aligned["frames"] == len(walk)
    # the world of --odometry is the first camera: the alignment is about its true pose
    D = np.linalg.inv(walk[0].T_world_cam) @ np.array(aligned["T_scene_map"])
    assert np.linalg.norm(D[:3, 3]) < 0.02 and np.trace(D[:3, :3]) > 1 + 2 * np.cos(np.radians(5))
    a, b = means["odo"]["whole"]["mean"], means["true"]["whole"]["mean"]
    # measured (mcap): completion 1.16 vs 1.12 cm, accuracy 0.28 vs 0.27 (aligned by camera
    # positions alone, as TUM's ATE, the map was turned 7° off: completion 1.86 cm)
    assert a["completion_cm"] < 1.25 * b["completion_cm"], (a, b)
    assert a["accuracy_cm"] < 1.25 * b["accuracy_cm"], (a, b)


def test_reprojection_cost_by_hand():
    """A fronto-parallel plane at 1 m, 40 × 30 px, one colour. Placed on itself: cost 0. Moved
    10 cm along the optical axis: every pixel lands 10 cm (9 % of its 1.1 m) behind the
    other frame's depth, over the 3 % tolerance, so its depth cost is full and its colour's 0:
    0.5. The other frame's colour 0.05 brighter (half the 0.1 tolerance) at the same pose:
    0.25. Moved sideways so that its left half lands outside the other image: those pixels
    cost 1, the rest 0: 0.5."""
    from online.sequences.odometry import OdometryConfig, reprojection_cost

    H, W, f = 30, 40, 40.0
    K = np.array([[f, 0.0, (W - 1) / 2], [0.0, f, (H - 1) / 2], [0.0, 0.0, 1.0]])
    depth = np.ones((H, W))
    color = np.full((H, W, 3), 0.5)
    cfg = OdometryConfig()
    assert reprojection_cost(color, depth, np.eye(4), color, depth, K, cfg) == 0.0
    T = np.eye(4)
    T[2, 3] = 0.1
    assert reprojection_cost(color, depth, T, color, depth, K, cfg) == pytest.approx(0.5)
    assert reprojection_cost(color, depth, np.eye(4), color + 0.05, depth, K, cfg) == (
        pytest.approx(0.25)
    )
    T = np.eye(4)
    T[0, 3] = -0.5 * W / f  # half the image width at 1 m: columns 0-19 land left of column 0
    assert reprojection_cost(color, depth, T, color, depth, K, cfg) == pytest.approx(0.5)
    assert reprojection_cost(color, np.zeros((H, W)), np.eye(4), color, depth, K, cfg) == 1.0
