"""RealSense Viewer's own ``.bag`` recordings (librealsense's ROS 1 file format, as ``rs-convert``
and ``rs2::playback`` read it) and depth registered to colour by reprojection.

librealsense names a stream's topics ``/device_<d>/sensor_<s>/<Stream>_<i>/...``:
``image/data`` (``sensor_msgs/Image``; depth ``mono16``, colour ``rgb8`` by default),
``info/camera_info`` (``sensor_msgs/CameraInfo``, K and its own distortion names), and
``tf/<group>`` (``geometry_msgs/Transform``: the extrinsics from the group's reference stream to
this stream, ``p_stream = R p_ref + t``, written once). The depth sensor's units are the option
``/device_<d>/sensor_<s>/option/Depth Units/value`` (``std_msgs/Float32``, metres per unit).

The Viewer records depth in the depth camera, not registered to colour: with both streams'
extrinsics and the depth camera's K, :func:`register_depth` moves each depth pixel into the
colour camera (a z-buffer keeps the nearest surface), as librealsense's ``align`` block does.
"""

from __future__ import annotations

import re

import numpy as np

__all__ = ["viewer_streams", "register_depth", "transform_matrix"]

_STREAM = re.compile(r"^/device_(\d+)/sensor_(\d+)/(Color|Depth)_(\d+)/image/data$")
_UNITS = re.compile(r"^/device_(\d+)/sensor_(\d+)/option/depth[ _]units/value$", re.IGNORECASE)


def viewer_streams(topics) -> dict[str, str]:
    """``{"rgb", "depth"}`` image topics of a Viewer recording (the lowest-numbered of each
    stream), empty when the bag has none of librealsense's names."""
    out: dict[str, str] = {}
    for t in sorted(topics):
        m = _STREAM.match(t)
        if m:
            out.setdefault("rgb" if m.group(3) == "Color" else "depth", t)
    return out


def prefix(image_topic: str) -> str:
    """``/device_0/sensor_1/Color_0`` of ``/device_0/sensor_1/Color_0/image/data``."""
    return image_topic.removesuffix("/image/data")


def info_topic(image_topic: str) -> str:
    return prefix(image_topic) + "/info/camera_info"


def extrinsics_topics(image_topic: str, topics) -> list[str]:
    """The stream's ``tf/<group>`` topics present in ``topics``, sorted."""
    head = prefix(image_topic) + "/tf/"
    return sorted(t for t in topics if t.startswith(head) and t[len(head) :].isdigit())


def units_topic(depth_topic: str, topics) -> str | None:
    """The depth sensor's ``Depth Units`` option topic, None without one."""
    m = _STREAM.match(depth_topic)
    for t in sorted(topics):
        u = _UNITS.match(t)
        if u and m and u.groups() == m.groups()[:2]:
            return t
    return None


def transform_matrix(tr) -> np.ndarray:
    """(4, 4) ``[R t]`` of a ``geometry_msgs/Transform`` (quaternion x y z w)."""
    from scipy.spatial.transform import Rotation

    q = [tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w]
    if not np.isfinite(q).all() or np.linalg.norm(q) < 1e-9:
        raise ValueError("a zero or non-finite rotation")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q).as_matrix()
    T[:3, 3] = [tr.translation.x, tr.translation.y, tr.translation.z]
    return T


def register_depth(
    depth: np.ndarray, K_depth: np.ndarray, T_color_depth: np.ndarray, K_color, shape
) -> np.ndarray:
    """(H, W) float32 depth in the colour camera (``shape`` = (H, W)) of ``depth`` (metres, 0 =
    none) seen by the depth camera: each depth pixel's footprint, its corners (u ± ½, v ± ½)
    at its depth moved by ``T_color_depth`` (``p_color = T p_depth``) and projected with
    ``K_color``, covers the colour pixels whose centres fall inside it (at least the one under
    its centre); where several cover a pixel the nearest wins. Colour pixels no depth pixel
    reaches are 0. Pixel centres are at whole coordinates (OpenCV)."""
    H, W = int(shape[0]), int(shape[1])
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    Kd, Kc = np.asarray(K_depth, np.float64), np.asarray(K_color, np.float64)
    R, t = np.asarray(T_color_depth, np.float64)[:3, :3], np.asarray(T_color_depth)[:3, 3]

    def to_color(du: float, dv: float):
        x = (u + du - Kd[0, 2]) / Kd[0, 0] * z
        y = (v + dv - Kd[1, 2]) / Kd[1, 1] * z
        p = np.stack([x, y, z], 1) @ R.T + t
        zc = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            return Kc[0, 0] * p[:, 0] / zc + Kc[0, 2], Kc[1, 1] * p[:, 1] / zc + Kc[1, 2], zc

    xa, ya, _ = to_color(-0.5, -0.5)
    xb, yb, _ = to_color(0.5, 0.5)
    xc, yc, zc = to_color(0.0, 0.0)
    ok = (zc > 0) & np.isfinite(xa + ya + xb + yb + xc + yc)
    x0, x1 = np.minimum(xa, xb)[ok], np.maximum(xa, xb)[ok]
    y0, y1 = np.minimum(ya, yb)[ok], np.maximum(ya, yb)[ok]
    xc, yc, zc = xc[ok], yc[ok], zc[ok]
    # centres c with x0 <= c < x1; none inside: the one under the centre
    c0, c1 = np.ceil(x0), np.ceil(x1) - 1
    r0, r1 = np.ceil(y0), np.ceil(y1) - 1
    empty_x, empty_y = c1 < c0, r1 < r0
    c0[empty_x] = c1[empty_x] = np.round(xc[empty_x])
    r0[empty_y] = r1[empty_y] = np.round(yc[empty_y])
    out = np.full(H * W, np.inf)
    nx = int(np.max(c1 - c0, initial=0)) + 1
    ny = int(np.max(r1 - r0, initial=0)) + 1
    for dy in range(min(ny, H)):
        for dx in range(min(nx, W)):
            cx, cy = c0 + dx, r0 + dy
            m = (cx <= c1) & (cy <= r1) & (cx >= 0) & (cx < W) & (cy >= 0) & (cy < H)
            np.minimum.at(out, (cy[m] * W + cx[m]).astype(np.int64), zc[m])
    out[~np.isfinite(out)] = 0.0
    return out.reshape(H, W).astype(np.float32)
