"""online.camera: the OpenCV conventions (x right, y down, z forward, T_world_cam camera-to-world)
worked by hand, and the shape checks of the single-camera functions."""

from __future__ import annotations

import numpy as np
import pytest

from online.camera import (
    backproject_depth,
    box_image_rect,
    camera_rays,
    invert_pose,
    look_at,
    project,
)

K = np.array([[100.0, 0.0, 49.5], [0.0, 100.0, 39.5], [0.0, 0.0, 1.0]])


def test_conventions_by_hand():
    """A camera at the origin looking down +z (identity pose): the point (0.1, 0.2, 2) is right
    of and below the centre, at u = 100 · 0.1 / 2 + 49.5 = 54.5, v = 100 · 0.2 / 2 + 39.5 = 49.5,
    z = 2; depth 2 at that pixel back-projects to the point."""
    uv, z = project(np.array([[0.1, 0.2, 2.0]]), K, np.eye(4))
    np.testing.assert_allclose(uv, [[54.5, 49.5]])
    np.testing.assert_allclose(z, [2.0])
    depth = np.zeros((80, 100))
    depth[49, 54] = 2.0
    np.testing.assert_allclose(backproject_depth(depth, K, np.eye(4)), [[0.09, 0.19, 2.0]])
    # look_at: z toward the target, x right, y down (the world's up is −y in the image)
    T = look_at(np.array([0.0, -3.0, 0.0]), np.zeros(3))
    np.testing.assert_allclose(T[:3, 2], [0, 1, 0], atol=1e-12)  # forward
    np.testing.assert_allclose(T[:3, 1], [0, 0, -1], atol=1e-12)  # down
    np.testing.assert_allclose(invert_pose(T) @ T, np.eye(4), atol=1e-12)
    o, d = camera_rays(K, T, 100, 80)
    assert o.shape == d.shape == (8000, 3)
    np.testing.assert_allclose((d @ T[:3, :3])[:, 2], 1.0)  # camera-frame z of every ray is 1


def test_box_image_rect_by_hand():
    """A 0.2 m cube centred 2 m ahead: its near face spans ±0.1 / 1.9 · 100 = ±5.26 px about the
    centre; with pad 1: x 49.5 − 5.26 → floor − 1 = 43, 49.5 + 5.26 → ceil + 1 = 56."""
    rect = box_image_rect(
        np.array([-0.1, -0.1, 1.9]), np.array([0.1, 0.1, 2.1]), K, np.eye(4), 100, 80
    )
    assert rect == (43, 33, 56, 46)
    behind = box_image_rect(np.array([-1, -1, -1.0]), np.array([1, 1, 1.0]), K, np.eye(4), 100, 80)
    assert behind == (0, 0, 99, 79)  # a corner behind the camera: the whole image


@pytest.mark.parametrize(
    "call, message",
    [
        (
            lambda: project(np.zeros((4, 3)), K[None], np.eye(4)),
            r"K must be \(3, 3\), got \(1, 3, 3\)",
        ),
        (
            lambda: project(np.zeros((4, 3)), K, np.eye(4)[None]),
            r"T_world_cam must be \(4, 4\), got \(1, 4, 4\)",
        ),
        (lambda: project(np.zeros((4, 2)), K, np.eye(4)), r"points must be \(N, 3\), got \(4, 2\)"),
        (lambda: backproject_depth(np.ones((8, 8)), K, np.eye(4)[None]), r"got \(1, 4, 4\)"),
        (
            lambda: backproject_depth(np.ones(8), K, np.eye(4)),
            r"depth must be \(H, W\), got \(8,\)",
        ),
        (lambda: box_image_rect(np.zeros(2), np.ones(2), K, np.eye(4), 10, 10), r"got \(2,\)"),
        (lambda: camera_rays(K, np.eye(4)[:3], 10, 10), r"got \(3, 4\)"),
    ],
)
def test_single_camera_functions_refuse_other_shapes(call, message):
    with pytest.raises(ValueError, match=message):
        call()
