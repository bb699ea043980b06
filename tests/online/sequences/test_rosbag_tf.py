"""Poses from a bag's /tf + /tf_static (online.sequences.rosbag_tf): bags written with rosbags'
own writers (ROS 1, ROS 2 mcap) holding a robot's usual tree, odom → base_link (dynamic, 10 Hz,
the images at 30 Hz) → camera_link → camera_color_optical_frame (static, ROS's optical
rotation), chained at the colour stamps and checked against poses worked by hand."""

from __future__ import annotations

import json

import numpy as np
import pytest

from online.sequences import RecordingOptions, open_sequence
from tests.online.sequences.test_rosbag import _masks
from tests.online.sequences.test_tum import _map
from tests.online.sequences.writers import T0, write_bag

pytest.importorskip("rosbags")

OPTICAL = np.array([[0.0, 0, 1, 0], [-1, 0, 0, 0.015], [0, -1, 0, 0], [0, 0, 0, 1]])
"""camera_link → camera_color_optical_frame: 1.5 cm to the left, z forward = x of camera_link
(quaternion x y z w = -0.5 0.5 -0.5 0.5, what realsense2_camera publishes)."""
BASE_LINK = np.array([[1.0, 0, 0, 0.2], [0, 1, 0, 0], [0, 0, 1, 0.5], [0, 0, 0, 1]])
"""base_link → camera_link: 20 cm ahead, 50 cm up."""


def _odom_base(dt: float) -> np.ndarray:
    """odom → base_link at T0 + dt: driving along x at 1 m/s, turning left at 90°/s."""
    a = np.radians(90.0 * dt)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0, dt], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def _tf(extra=()):
    static = [
        (None, "base_link", "camera_link", BASE_LINK),
        (None, "camera_link", "camera_color_optical_frame", OPTICAL),
    ]
    # 10 Hz from T0 + 0.05 s: the first two images (T0, T0 + 1/30 s) come before it
    dyn = [(T0 + dt, "odom", "base_link", _odom_base(dt)) for dt in (0.05, 0.15, 0.25, 0.35)]
    return static + dyn + list(extra)


def _bag(tmp_path, frames, kind, **kw):
    path = tmp_path / ("a.bag" if kind == "ros1" else "r2")
    return write_bag(path, frames, kind, with_poses=False, tf=_tf(), **kw)


@pytest.mark.parametrize("kind", ["ros1", "mcap"])
def test_camera_pose_chained_at_an_image_stamp(frames, tmp_path, kind):
    seq = open_sequence(_bag(tmp_path, frames, kind), say=False)
    assert seq.topics["pose"] == "/tf"
    # images 0 and 1 lie before the first odom → base_link sample
    assert len(seq) == 8 and seq.number(0) == 2 and seq.number(1) == 3
    assert any("2 of 10 frames lie outside" in n for n in seq.notes)
    src = seq.pose_source
    assert src["tf_chain"] == ["odom", "base_link", "camera_link", "camera_color_optical_frame"]
    # image 3 at T0 + 0.1 s, halfway between the samples at 0.05 s and 0.15 s: the base at
    # x = 0.1 m turned 9°; the camera 20 cm ahead, 1.5 cm left, 50 cm up of it, looking
    # along the base's x (OpenCV axes: x right = -y of the base, y down = -z, z forward = x)
    c, s = np.cos(np.radians(9)), np.sin(np.radians(9))
    want = np.array(
        [
            [s, 0, c, 0.1 + 0.2 * c - 0.015 * s],
            [-c, 0, s, 0.2 * s + 0.015 * c],
            [0, -1, 0, 0.5],
            [0, 0, 0, 1],
        ]
    )
    np.testing.assert_allclose(seq[1].T_world_cam, want, atol=1e-6)
    assert seq.stamp(1) == pytest.approx(T0 + 0.1, abs=1e-6)


def test_world_frame_picks_another_frame_of_the_tree(frames, tmp_path):
    opt = RecordingOptions(world_frame="base_link")
    seq = open_sequence(_bag(tmp_path, frames, "ros1"), options=opt, say=False)
    # only static links below base_link: every frame, one pose
    assert len(seq) == 10
    assert seq.pose_source["tf_chain"] == ["base_link", "camera_link", "camera_color_optical_frame"]
    want = np.array([[0.0, 0, 1, 0.2], [-1, 0, 0, 0.015], [0, -1, 0, 0.5], [0, 0, 0, 1]])
    for i in (0, 9):
        np.testing.assert_allclose(seq[i].T_world_cam, want, atol=1e-9)
    # a frame beside the chain: camera_link seen from a second camera's frame on the base
    side = np.eye(4)
    side[:3, 3] = [0, 0.3, 0]
    p = write_bag(
        tmp_path / "b.bag",
        frames[:3],
        with_poses=False,
        tf=_tf([(None, "base_link", "side_cam", side)]),
    )
    seq = open_sequence(p, options=RecordingOptions(world_frame="side_cam"), say=False)
    assert seq.pose_source["tf_chain"] == [
        "side_cam",
        "base_link",
        "camera_link",
        "camera_color_optical_frame",
    ]
    np.testing.assert_allclose(seq[0].T_world_cam[:3, 3], [0.2, 0.015 - 0.3, 0.5], atol=1e-9)


def test_pose_topic_preferred_unless_tf_is_asked(frames, tmp_path):
    p = write_bag(tmp_path / "a.bag", frames, with_poses=True, tf=_tf())
    seq = open_sequence(p, say=False)
    assert seq.topics["pose"] == "/orb_slam/camera_pose" and len(seq) == 10
    np.testing.assert_allclose(seq[0].T_world_cam, frames[0].T_world_cam, atol=1e-6)
    seq = open_sequence(p, options=RecordingOptions(pose_topic="/tf"), say=False)
    assert seq.pose_source["tf_chain"][0] == "odom" and len(seq) == 8


def test_map_reports_the_tf_chain(frames, tmp_path):
    out = tmp_path / "out"
    masks = _masks(tmp_path / "masks", frames, padded=True)
    assert _map(_bag(tmp_path, frames, "ros1"), out, "--masks", str(masks)) == 0
    doc = json.loads((out / "report.json").read_text())
    assert doc["poses"]["topic"] == "/tf + /tf_static" and doc["poses"]["tf_chain"][0] == "odom"
    traj = np.loadtxt(out / "trajectory.txt")
    assert traj.shape == (8, 8)
    c, s = np.cos(np.radians(9)), np.sin(np.radians(9))
    np.testing.assert_allclose(
        traj[1, 1:4], [0.1 + 0.2 * c - 0.015 * s, 0.2 * s + 0.015 * c, 0.5], atol=1e-6
    )


def _exit_2(path, out, capsys, *flags) -> str:
    assert _map(path, out, *flags) == 2
    assert not out.exists()
    return capsys.readouterr().err.strip().splitlines()[-1]


def test_tf_errors_exit_2_naming_the_bag_and_frames(frames, tmp_path, capsys):
    few = frames[:3]
    # the images' frame is not in the tree
    p = write_bag(
        tmp_path / "depthframe.bag",
        few,
        with_poses=False,
        tf=_tf(),
        frame_id="camera_depth_optical_frame",
    )
    line = _exit_2(p, tmp_path / "o", capsys)
    assert "depthframe.bag: the colour images' frame 'camera_depth_optical_frame'" in line
    assert (
        "tf frames found: ['base_link', 'camera_color_optical_frame', 'camera_link', 'odom']"
        in line
    )
    # --world-frame of another tree
    p = write_bag(
        tmp_path / "two.bag", few, with_poses=False, tf=_tf([(None, "map", "beacon", np.eye(4))])
    )
    line = _exit_2(p, tmp_path / "o", capsys, "--world-frame", "beacon")
    assert "two.bag: --world-frame 'beacon' is not connected" in line and "'odom'" in line
    # --world-frame without tf poses
    p = write_bag(tmp_path / "pose.bag", few)
    line = _exit_2(p, tmp_path / "o", capsys, "--world-frame", "odom")
    assert "pose.bag: --world-frame odom: for poses from /tf" in line
    # a frame with two parents
    p = write_bag(
        tmp_path / "loop.bag",
        few,
        with_poses=False,
        tf=_tf([(None, "odom", "camera_link", np.eye(4))]),
    )
    line = _exit_2(p, tmp_path / "o", capsys)
    assert "loop.bag: topic /tf_static: frame 'camera_link' has two parents" in line
