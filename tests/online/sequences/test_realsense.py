"""RealSense Viewer's own .bag recordings (online.sequences.realsense): bags laid out as
librealsense writes them, written with rosbags' ROS 1 writer; depth recorded in the depth camera
registered to colour, checked against depth worked by hand; mapped like vMAP's layout."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from online.sequences import RecordingOptions, open_sequence, write_vmap_replica
from online.sequences.realsense import register_depth
from tests.online.sequences.test_rosbag import _masks
from tests.online.sequences.test_tum import _map, _vertices
from tests.online.sequences.writers import (
    VIEWER,
    color_stamps,
    write_tum_poses,
    write_viewer_bag,
)

pytest.importorskip("rosbags")

K = np.array([[100.0, 0, 29.5], [0, 100, 3.5], [0, 0, 1]])
"""A 60×8 camera, both streams."""


def _wall_and_box() -> np.ndarray:
    """The depth camera's 60×8 view: a wall at 1 m, a box face at 0.5 m in columns 30-39."""
    d = np.ones((8, 60))
    d[:, 30:40] = 0.5
    return d


def _shifted() -> np.ndarray:
    """That view from a colour camera 10 cm to the right (+x), worked by hand: a point at
    depth z moves 100 · 0.1 / z pixels left, 10 for the wall, 20 for the box. Colour columns
    0-9 see the wall of depth columns 10-19, 10-19 the box (depth 30-39, in front of the
    wall of 20-29), 20-29 the wall the box hides from the depth camera (no depth), 30-49 the
    wall of depth columns 40-59, 50-59 what the depth camera did not see."""
    row = np.zeros(60)
    row[0:10], row[10:20], row[30:50] = 1.0, 0.5, 1.0
    return np.tile(row, (8, 1)).astype(np.float32)


def _right(dx: float) -> np.ndarray:
    """p_color = T p_depth for a colour camera dx to the right of the depth camera."""
    T = np.eye(4)
    T[0, 3] = -dx
    return T


def test_register_depth_by_hand():
    got = register_depth(_wall_and_box(), K, _right(0.1), K, (8, 60))
    np.testing.assert_array_equal(got, _shifted())
    # the same camera: the same depth
    np.testing.assert_array_equal(
        register_depth(_wall_and_box(), K, np.eye(4), K, (8, 60)), _wall_and_box()
    )
    # a colour camera of twice the resolution: each depth pixel covers 2×2 colour pixels
    K2 = np.array([[200.0, 0, 59.5], [0, 200, 7.5], [0, 0, 1]])
    got = register_depth(_wall_and_box(), K, np.eye(4), K2, (16, 120))
    np.testing.assert_array_equal(got, np.kron(_wall_and_box(), np.ones((2, 2))))


def _E() -> np.ndarray:
    """The depth stream's extrinsics from the reference stream: any rigid motion."""
    E = np.eye(4)
    E[:3, :3] = Rotation.from_euler("y", 10, degrees=True).as_matrix()
    E[:3, 3] = [0.02, -0.01, 0.003]
    return E


def _poses(tmp_path, n, frames=None):
    poses = [np.eye(4)] * n if frames is None else [f.T_world_cam for f in frames]
    return write_tum_poses(tmp_path / "traj.txt", color_stamps(n), poses)


def test_viewer_bag_depth_registered_to_colour(tmp_path):
    colors = [np.full((8, 60, 3), 40 * i, np.uint8) for i in range(3)]
    depths = [_wall_and_box()] * 3
    # p_color = E_c p_ref, p_depth = E_d p_ref: p_color = E_c E_d⁻¹ p_depth = _right(0.1)
    p = write_viewer_bag(
        tmp_path / "viewer.bag", colors, depths, K, K, _right(0.1) @ _E(), _E(), 0.0001
    )
    seq = open_sequence(p, options=RecordingOptions(poses=_poses(tmp_path, 3)), say=False)
    assert seq.topics["rgb"] == VIEWER["rgb"] and seq.topics["depth"] == VIEWER["depth"]
    assert seq.topics["info"] == VIEWER["rgb_info"] and len(seq) == 3
    assert seq.scale16 == 10000.0  # the Depth Units option, 0.1 mm
    assert any("registered to" in n for n in seq.notes)
    for i in range(3):
        f = seq[i]
        np.testing.assert_allclose(f.depth, _shifted(), atol=1e-6)
        np.testing.assert_array_equal(np.round(f.color * 255), colors[i])


def test_viewer_bag_maps_like_vmap_layout(frames, tmp_path):
    """Depth and colour cameras the same (E_c = E_d, any E): the frames as recorded, mapped
    as vMAP's layout maps them."""
    write_vmap_replica(tmp_path / "vmap", frames)
    assert _map(tmp_path / "vmap", tmp_path / "a") == 0
    want = _vertices(tmp_path / "a")
    colors = [np.clip(np.round(f.color * 255), 0, 255).astype(np.uint8) for f in frames]
    p = write_viewer_bag(
        tmp_path / "v.bag", colors, [f.depth for f in frames], frames[0].K, frames[0].K, _E(), _E()
    )
    masks = _masks(tmp_path / "masks", frames, padded=False)
    out = tmp_path / "out"
    traj = _poses(tmp_path, len(frames), frames)
    assert _map(p, out, "--masks", str(masks), "--poses", str(traj)) == 0
    assert _vertices(out) == want


def test_viewer_bag_without_extrinsics_refused(tmp_path, capsys):
    p = write_viewer_bag(
        tmp_path / "noext.bag",
        [np.zeros((8, 60, 3), np.uint8)],
        [_wall_and_box()],
        K,
        K,
        extrinsics=False,
    )
    out = tmp_path / "o"
    assert _map(p, out, "--poses", str(_poses(tmp_path, 1))) == 2
    assert not out.exists()
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"noext.bag: depth {VIEWER['depth']} is in the depth camera, not registered" in line
    assert "/device_0/sensor_1/Color_0/tf/N" in line and "align_depth:=true" in line
