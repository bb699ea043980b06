"""The ROS messages a bag's frames are made of, decoded without ROS: ``sensor_msgs/Image``,
``sensor_msgs/CompressedImage``, ``sensor_msgs/CameraInfo``, ``geometry_msgs/PoseStamped``,
``nav_msgs/Odometry``; and which topics hold colour, depth, camera info and poses."""

from __future__ import annotations

import io

import numpy as np

from online.errors import InputError
from online.sequences import realsense as rs
from online.sequences.rosbag_tf import TF_TYPES

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
INFO = "sensor_msgs/msg/CameraInfo"
POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry")
"""Pose topics' types; without one, ``/tf`` + ``/tf_static`` (:mod:`online.sequences.rosbag_tf`)."""

COLOR_TOPICS = (
    "/camera/color/image_raw",  # RealSense ROS wrapper
    "/camera/camera/color/image_raw",  # its ROS 2 default namespace
    "/camera/color/image_raw/compressed",
    "/rgb/image_raw",  # Azure Kinect ROS driver
    "/camera/rgb/image_color",  # openni_launch (TUM's bags)
    "/camera/rgb/image_raw",
)
"""Colour topics preferred, in order (``--rgb-topic`` chooses another); then RealSense
Viewer's ``/device_0/sensor_1/Color_0/image/data``."""

DEPTH_TOPICS = (
    "/camera/aligned_depth_to_color/image_raw",  # RealSense, align_depth on
    "/camera/camera/aligned_depth_to_color/image_raw",
    "/depth_to_rgb/image_raw",  # Azure Kinect, registered to colour
    "/camera/depth_registered/image_raw",  # openni / freenect registered depth
    "/camera/depth_registered/image",
    "/camera/depth/image",  # TUM's bags (registered by the OpenNI driver)
)
"""Depth topics registered to colour, preferred in order (``--depth-topic`` chooses another);
then RealSense Viewer's ``/device_0/sensor_0/Depth_0/image/data`` beside its colour (in the
depth camera: registered to colour when read, :mod:`online.sequences.realsense`)."""

REGISTERED = ("aligned", "registered", "depth_to_rgb", "depth_to_color")
"""Words in a depth topic's name that say it is registered to the colour camera."""

COLOR_ENCODINGS = {"rgb8": (3, False), "bgr8": (3, True), "rgba8": (4, False), "bgra8": (4, True)}
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")


def stamp_ns(msg) -> int:
    """A message's ``header.stamp`` in nanoseconds (ROS 1 ``secs``/``nsecs`` or ROS 2
    ``sec``/``nanosec``, as rosbags names them)."""
    s = msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def _field(msg, *names):
    for n in names:
        if hasattr(msg, n):
            return getattr(msg, n)
    raise AttributeError(names[0])


def camera_K(msg) -> tuple[np.ndarray, str, np.ndarray, tuple[int, int]]:
    """(K (3, 3), distortion model, coefficients, (width, height)) of a CameraInfo."""
    K = np.asarray(_field(msg, "k", "K"), np.float64).reshape(3, 3)
    d = np.asarray(_field(msg, "d", "D"), np.float64)
    return K, str(msg.distortion_model), d, (int(msg.width), int(msg.height))


def pose_matrix(msg) -> np.ndarray:
    """(4, 4) of a PoseStamped's ``pose`` or an Odometry's ``pose.pose``."""
    from scipy.spatial.transform import Rotation

    p = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
    T = np.eye(4)
    q = [p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]
    if not np.isfinite(q).all() or np.linalg.norm(q) < 1e-9:
        raise ValueError("a zero or non-finite orientation")
    T[:3, :3] = Rotation.from_quat(q).as_matrix()
    T[:3, 3] = [p.position.x, p.position.y, p.position.z]
    return T


def check_encoding(msgtype: str, msg, depth: bool, where, topic: str) -> None:
    """InputError naming the bag and topic unless the image is one this module decodes."""
    if msgtype == COMPRESSED:
        fmt = str(msg.format).lower()
        ok = (
            ("compresseddepth" in fmt and "16uc1" in fmt)
            if depth
            else ("jpeg" in fmt or "png" in fmt or "jpg" in fmt)
        )
        kinds = "16UC1 compressedDepth png" if depth else "jpeg, png"
        if not ok:
            raise InputError(
                where, f"topic {topic}: compressed format {msg.format!r} is not read ({kinds})"
            )
        return
    enc = str(msg.encoding)
    known = DEPTH_ENCODINGS if depth else tuple(COLOR_ENCODINGS)
    if enc not in known:
        raise InputError(
            where,
            f"topic {topic}: image encoding {enc!r} is not read as "
            f"{'depth' if depth else 'colour'} (known: {', '.join(known)})",
        )


def _rows(msg, itemsize: int, channels: int) -> np.ndarray:
    """An Image's pixels as (H, W·channels·itemsize) bytes, its row padding (``step``) cut."""
    H, W, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, np.uint8)
    need = W * channels * itemsize
    if step < need or data.size < H * step:
        raise ValueError(f"{data.size} bytes for {W}×{H} at step {step}")
    return data[: H * step].reshape(H, step)[:, :need]


def decode_color(msgtype: str, msg) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a colour Image or CompressedImage."""
    if msgtype == COMPRESSED:
        from PIL import Image

        with Image.open(io.BytesIO(np.asarray(msg.data, np.uint8).tobytes())) as im:
            return np.asarray(im.convert("RGB"))
    ch, bgr = COLOR_ENCODINGS[str(msg.encoding)]
    px = _rows(msg, 1, ch).reshape(int(msg.height), int(msg.width), ch)[..., :3]
    return np.ascontiguousarray(px[..., ::-1] if bgr else px)


def decode_depth(msgtype: str, msg, scale16: float) -> np.ndarray:
    """(H, W) float32 metres of a depth Image (16UC1 / mono16: ``scale16`` units per metre,
    REP 118's millimetres by default; 32FC1: metres) or a 16UC1 compressedDepth PNG; 0 where
    invalid."""
    if msgtype == COMPRESSED:
        from PIL import Image

        raw = np.asarray(msg.data, np.uint8).tobytes()[
            12:
        ]  # compressed_depth_image_transport's header
        with Image.open(io.BytesIO(raw)) as im:
            a = np.asarray(im)
        return a.astype(np.float32) / np.float32(scale16)
    enc = str(msg.encoding)
    H, W = int(msg.height), int(msg.width)
    if enc == "32FC1":
        dt = np.dtype(">f4" if msg.is_bigendian else "<f4")
        d = _rows(msg, 4, 1).copy().view(dt).reshape(H, W).astype(np.float32)
    else:
        dt = np.dtype(">u2" if msg.is_bigendian else "<u2")
        d = _rows(msg, 2, 1).copy().view(dt).reshape(H, W).astype(np.float32) / np.float32(scale16)
    d[~np.isfinite(d) | (d < 0)] = 0.0
    return d


def _is_depth_name(topic: str) -> bool:
    return "depth" in topic.lower()


def choose_topics(types: dict[str, str], opt, where) -> dict[str, str | None]:
    """``{"rgb", "depth", "info", "pose"}`` topics of a bag whose topics have message types
    ``types`` (topic → type): the flags' (checked), else the preferred names, else the only
    one of its kind. InputError naming the bag and the topics found otherwise."""
    images = sorted(t for t, ty in types.items() if ty in (IMAGE, COMPRESSED))

    def given(flag: str, topic: str | None, kinds: tuple[str, ...]) -> str | None:
        if topic is None:
            return None
        if topic not in types:
            raise InputError(
                where, f"--{flag}-topic {topic}: no such topic (topics: {sorted(types)})"
            )
        if types[topic] not in kinds:
            raise InputError(
                where, f"--{flag}-topic {topic}: holds {types[topic]}, not {' or '.join(kinds)}"
            )
        return topic

    found = f"image topics found: {images or 'none'}"
    rgb = given("rgb", opt.rgb_topic, (IMAGE, COMPRESSED))
    viewer = rs.viewer_streams(images)  # RealSense Viewer's own recording
    if rgb is None:
        rgb = next((t for t in COLOR_TOPICS if t in images), viewer.get("rgb"))
    if rgb is None:
        cands = [
            t
            for t in images
            if not _is_depth_name(t) and not any(w in t.lower() for w in ("infra", "/ir", "mono"))
        ]
        named = [t for t in cands if "color" in t.lower() or "rgb" in t.lower()]
        cands = named or cands
        if len(cands) != 1:
            raise InputError(
                where,
                ("no colour image topic" if not cands else f"several colour topics {cands}")
                + f" ({found}): choose one with --rgb-topic",
            )
        rgb = cands[0]
    depth = given("depth", opt.depth_topic, (IMAGE, COMPRESSED))
    if depth is None:
        depth = next((t for t in DEPTH_TOPICS if t in images), None)
    if depth is None and rgb == viewer.get("rgb"):
        depth = viewer.get("depth")  # in the depth camera: registered by the reader
    if depth is None:
        deps = [t for t in images if _is_depth_name(t)]
        reg = [t for t in deps if any(w in t.lower() for w in REGISTERED)]
        if not deps:
            raise InputError(where, f"no depth image topic ({found}): --depth-topic names one")
        if len(reg) != 1:
            raise InputError(
                where,
                (
                    f"several registered depth topics {reg}"
                    if reg
                    else f"no depth topic registered to the colour camera (depth topics: {deps}); "
                    "record depth aligned to colour (RealSense: align_depth:=true, "
                    "/camera/aligned_depth_to_color/image_raw)"
                )
                + ": choose one with --depth-topic",
            )
        depth = reg[0]
    info = given("info", opt.info_topic, (INFO,))
    if info is None:
        ns = rgb.removesuffix("/compressed").rpartition("/")[0]
        infos = sorted(t for t, ty in types.items() if ty == INFO)
        info = next((t for t in infos if t in (f"{ns}/camera_info", rs.info_topic(rgb))), None)
        if info is None:
            near = [t for t in infos if t.startswith(ns + "/")]
            info = near[0] if len(near) == 1 else None
    pose = given("pose", opt.pose_topic, (*POSE_TYPES, *TF_TYPES))
    if pose is None:
        poses = sorted(t for t, ty in types.items() if ty in POSE_TYPES)
        if len(poses) > 1:
            raise InputError(where, f"several pose topics {poses}: choose one with --pose-topic")
        tfs = [t for t, ty in types.items() if ty in TF_TYPES]
        pose = poses[0] if poses else ("/tf" if "/tf" in tfs else min(tfs, default=None))
    return {"rgb": rgb, "depth": depth, "info": info, "pose": pose}
