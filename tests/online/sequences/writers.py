"""Recordings written by code independent of the readers: TUM RGB-D folders by hand (text
files and PNGs as TUM documents them), ROS bags with rosbags' own writers (ROS 1, ROS 2 with
sqlite3 or mcap storage), from a list of :class:`online.sequences.Frame`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image
from scipy.spatial.transform import Rotation

T0 = 1305031102.175304
"""The first colour stamp (seconds)."""
RATE = 30.0


def image_msg(types, header, arr: np.ndarray, enc: str):
    """A ``sensor_msgs/msg/Image`` of the store ``types`` holding ``arr`` (H, W[, C]) as
    ``enc``, rows packed (``step`` = bytes per row)."""
    arr = np.ascontiguousarray(arr)
    data = arr.view(np.uint8).reshape(-1)
    h, w = arr.shape[:2]
    return types["sensor_msgs/msg/Image"](
        header=header,
        height=h,
        width=w,
        encoding=enc,
        is_bigendian=0,
        step=data.size // h,
        data=data,
    )


def color_stamps(n: int) -> np.ndarray:
    """Colour stamps, µs-rounded as TUM writes them."""
    return np.round(T0 + np.arange(n) / RATE, 6)


def _quat_lines(stamps, poses) -> list[str]:
    out = []
    for t, T in zip(stamps, poses):
        q = Rotation.from_matrix(np.asarray(T)[:3, :3]).as_quat()  # x y z w
        p = np.asarray(T)[:3, 3]
        out.append(f"{t:.6f} " + " ".join(repr(float(v)) for v in (*p, *q)))
    return out


def write_tum(
    root: Path, frames, depth_offset: float = 0.004, gt: bool = True, masks=True, rgb_order=None
) -> Path:
    """A TUM RGB-D folder of ``frames`` (colour stamps :func:`color_stamps`, depth
    ``depth_offset`` s later, ground truth at the colour stamps plus one sample before and after
    the span); masks (when ``masks``) in ``root/masks/<colour stem>.png``, 16-bit."""
    root = Path(root)
    for d in ("rgb", "depth", "masks"):
        (root / d).mkdir(parents=True, exist_ok=True)
    ts = color_stamps(len(frames))
    rgb_lines = ["# color images", "# file: 'rgbd_dataset_test.bag'", "# timestamp filename"]
    dep_lines = ["# depth maps", "# file: 'rgbd_dataset_test.bag'", "# timestamp filename"]
    order = range(len(frames)) if rgb_order is None else rgb_order
    for i in order:
        f, t = frames[i], ts[i]
        name = f"{t:.6f}"
        rgb = np.clip(np.round(f.color * 255), 0, 255).astype(np.uint8)
        Image.fromarray(rgb).save(root / "rgb" / f"{name}.png")
        td = t + depth_offset
        dep = np.round(np.asarray(f.depth, np.float64) * 5000).astype(np.uint16)
        Image.fromarray(dep).save(root / "depth" / f"{td:.6f}.png")
        if masks:
            Image.fromarray(np.asarray(f.instances).astype(np.uint16)).save(
                root / "masks" / f"{name}.png"
            )
        rgb_lines.append(f"{name} rgb/{name}.png")
        dep_lines.append(f"{td:.6f} depth/{td:.6f}.png")
    (root / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (root / "depth.txt").write_text("\n".join(dep_lines) + "\n")
    if gt:
        poses = [f.T_world_cam for f in frames]
        lines = ["# ground truth trajectory", "# timestamp tx ty tz qx qy qz qw"]
        lines += _quat_lines([ts[0] - 0.01], poses[:1]) + _quat_lines(ts, poses)
        lines += _quat_lines([ts[-1] + 0.01], poses[-1:])
        (root / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    return root


def write_tum_poses(path: Path, stamps, poses) -> Path:
    Path(path).write_text(
        "# t tx ty tz qx qy qz qw\n" + "\n".join(_quat_lines(stamps, poses)) + "\n"
    )
    return Path(path)


RS = {
    "rgb": "/camera/color/image_raw",
    "depth": "/camera/aligned_depth_to_color/image_raw",
    "info": "/camera/color/camera_info",
    "pose": "/orb_slam/camera_pose",
}


def write_bag(
    path: Path,
    frames,
    kind: str = "ros1",
    depth_offset: float = 0.004,
    topics=None,
    color_encoding: str = "rgb8",
    depth_encoding: str = "16UC1",
    stamps=None,
    with_depth: bool = True,
    with_poses: bool = True,
    header_stamps=None,
    tf=None,
    frame_id: str = "camera_color_optical_frame",
) -> Path:
    """A bag of ``frames`` with the RealSense wrapper's topic names (``topics`` overrides):
    colour (``color_encoding``), registered depth (16UC1 mm or 32FC1 m), camera info, and
    PoseStamped poses at the colour stamps. ``kind``: ros1 (``path`` a .bag), sqlite3 or
    mcap (``path`` a ROS 2 bag folder). ``header_stamps``: the colour messages' header
    stamps when they differ from their bag times (``stamps``). ``tf``: ``(t, parent, child,
    T_parent_child)`` links as tf2_msgs/TFMessage, ``t`` None for ``/tf_static`` (one message
    at the first colour stamp), else one ``/tf`` message stamped ``t``. ``frame_id``: the
    images' header.frame_id."""
    from rosbags.typesys import Stores, get_typestore

    topics = {**RS, **(topics or {})}
    ros1 = kind == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    T = ts.types
    if ros1 and "tf2_msgs/msg/TFMessage" not in T:  # not in rosbags' noetic store
        from rosbags.typesys import get_types_from_msg

        ts.register(
            get_types_from_msg(
                "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
            )
        )
        T = ts.types
    Time = T["builtin_interfaces/msg/Time"]
    stamps = color_stamps(len(frames)) if stamps is None else np.asarray(stamps)

    image_frame = frame_id

    def header(t, frame_id=image_frame):
        ns = int(round(t * 1e9))
        stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        H = T["std_msgs/msg/Header"]
        return (
            H(seq=0, stamp=stamp, frame_id=frame_id) if ros1 else H(stamp=stamp, frame_id=frame_id)
        )

    def image(t, arr, enc):
        return image_msg(T, header(t), arr, enc)

    def info(t, K, h, w):
        roi = T["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        P = np.zeros(12)
        P[[0, 2, 5, 6, 10]] = K[0, 0], K[0, 2], K[1, 1], K[1, 2], 1.0
        kw = dict(D=np.zeros(5), K=K.reshape(-1), R=np.eye(3).reshape(-1), P=P)
        if not ros1:
            kw = {k.lower(): v for k, v in kw.items()}
        return T["sensor_msgs/msg/CameraInfo"](
            header=header(t),
            height=h,
            width=w,
            distortion_model="plumb_bob",
            binning_x=0,
            binning_y=0,
            roi=roi,
            **kw,
        )

    def pose(t, M):
        q = Rotation.from_matrix(M[:3, :3]).as_quat()
        P = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=M[0, 3], y=M[1, 3], z=M[2, 3]),
            orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        )
        return T["geometry_msgs/msg/PoseStamped"](header=header(t, "world"), pose=P)

    def transform(t, parent, child, M):
        q = Rotation.from_matrix(M[:3, :3]).as_quat()
        tr = T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=M[0, 3], y=M[1, 3], z=M[2, 3]),
            rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        )
        return T["geometry_msgs/msg/TransformStamped"](
            header=header(t, parent), child_frame_id=child, transform=tr
        )

    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    if ros1:
        from rosbags.rosbag1 import Writer

        w = Writer(Path(path))
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        w = Writer(Path(path), version=9, storage_plugin=plugin)
    msgs = []  # (bag time ns, topic, type, message)
    for i, f in enumerate(frames):
        t = float(stamps[i])
        rgb = np.clip(np.round(f.color * 255), 0, 255).astype(np.uint8)
        if color_encoding == "bgr8":
            rgb = rgb[..., ::-1]
        elif color_encoding in ("rgba8", "bgra8"):
            a = rgb[..., ::-1] if color_encoding == "bgra8" else rgb
            rgb = np.concatenate([a, np.full(a.shape[:2] + (1,), 255, np.uint8)], -1)
        th = t if header_stamps is None else float(header_stamps[i])
        msgs.append((t, topics["rgb"], "sensor_msgs/msg/Image", image(th, rgb, color_encoding)))
        if with_depth:
            td = t + depth_offset
            if depth_encoding == "32FC1":
                d = (np.round(np.asarray(f.depth, np.float64) * 1000) / 1000).astype("<f4")
            else:
                d = np.round(np.asarray(f.depth, np.float64) * 1000).astype("<u2")
            msgs.append(
                (td, topics["depth"], "sensor_msgs/msg/Image", image(td, d, depth_encoding))
            )
        h, wd = f.depth.shape
        msgs.append(
            (
                t,
                topics["info"],
                "sensor_msgs/msg/CameraInfo",
                info(t, np.asarray(f.K, float), h, wd),
            )
        )
        if with_poses:
            msgs.append(
                (
                    t,
                    topics["pose"],
                    "geometry_msgs/msg/PoseStamped",
                    pose(t, np.asarray(f.T_world_cam)),
                )
            )
    TFM = "tf2_msgs/msg/TFMessage"
    static = [transform(stamps[0], p, c, np.asarray(M)) for t, p, c, M in tf or () if t is None]
    if static:
        msgs.append((float(stamps[0]), "/tf_static", TFM, T[TFM](transforms=static)))
    for t, p, c, M in tf or ():
        if t is not None:
            msgs.append((float(t), "/tf", TFM, T[TFM](transforms=[transform(t, p, c, M)])))
    with w:
        conns = {}
        for _, topic, ty, _ in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, ty, typestore=ts)
        for t, topic, ty, m in sorted(msgs, key=lambda x: x[0]):
            w.write(conns[topic], int(round(t * 1e9)), ser(m, ty))
    return Path(path)


VIEWER = {
    "rgb": "/device_0/sensor_1/Color_0/image/data",
    "depth": "/device_0/sensor_0/Depth_0/image/data",
    "rgb_info": "/device_0/sensor_1/Color_0/info/camera_info",
    "depth_info": "/device_0/sensor_0/Depth_0/info/camera_info",
    "rgb_tf": "/device_0/sensor_1/Color_0/tf/0",
    "depth_tf": "/device_0/sensor_0/Depth_0/tf/0",
    "units": "/device_0/sensor_0/option/Depth Units/value",
}
"""The topics RealSense Viewer writes for a D400's colour and depth (librealsense's
ros_file_format.h: /device_<d>/sensor_<s>/<Stream>_<i>/...)."""


def write_viewer_bag(
    path: Path,
    colors,
    depths,
    K_color,
    K_depth,
    E_color=None,
    E_depth=None,
    depth_units: float = 0.001,
    extrinsics: bool = True,
    depth_offset: float = 0.004,
) -> Path:
    """A ROS 1 bag laid out as RealSense Viewer records one: ``colors`` (uint8 RGB) and
    ``depths`` (metres, in the depth camera) with their stamps :func:`color_stamps` (depth
    ``depth_offset`` later), bag times from 1 s (librealsense's are relative to the
    recording's start), camera infos, the streams' extrinsics from the reference stream
    (``E_*``: 4×4, ``p_stream = E p_ref``; identity when None) on ``<stream>/tf/0`` unless not
    ``extrinsics``, and the depth sensor's ``Depth Units`` option (metres per unit)."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    stamps = color_stamps(len(colors))

    def header(t):
        ns = int(round(t * 1e9))
        stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="")

    def image(t, arr, enc):
        return image_msg(T, header(t), arr, enc)

    def info(K, h, w):
        K = np.asarray(K, float)
        roi = T["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        return T["sensor_msgs/msg/CameraInfo"](
            header=header(0.0),
            height=h,
            width=w,
            distortion_model="Brown Conrady",
            D=np.zeros(5),
            K=K.reshape(-1),
            R=np.zeros(9),
            P=np.zeros(12),
            binning_x=0,
            binning_y=0,
            roi=roi,
        )

    def transform(E):
        E = np.eye(4) if E is None else np.asarray(E, float)
        q = Rotation.from_matrix(E[:3, :3]).as_quat()
        return T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=E[0, 3], y=E[1, 3], z=E[2, 3]),
            rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        )

    static_ns = 1
    msgs = [
        (static_ns, "/file_version", "std_msgs/msg/UInt32", T["std_msgs/msg/UInt32"](data=3)),
        (
            static_ns,
            VIEWER["units"],
            "std_msgs/msg/Float32",
            T["std_msgs/msg/Float32"](data=depth_units),
        ),
    ]
    h, w = colors[0].shape[:2]
    hd, wd = depths[0].shape
    msgs.append((static_ns, VIEWER["rgb_info"], "sensor_msgs/msg/CameraInfo", info(K_color, h, w)))
    msgs.append(
        (static_ns, VIEWER["depth_info"], "sensor_msgs/msg/CameraInfo", info(K_depth, hd, wd))
    )
    if extrinsics:
        msgs.append(
            (static_ns, VIEWER["rgb_tf"], "geometry_msgs/msg/Transform", transform(E_color))
        )
        msgs.append(
            (static_ns, VIEWER["depth_tf"], "geometry_msgs/msg/Transform", transform(E_depth))
        )
    for i, (c, d) in enumerate(zip(colors, depths)):
        t = float(stamps[i])
        bag = int(round((t - T0 + 1.0) * 1e9))
        msgs.append((bag, VIEWER["rgb"], "sensor_msgs/msg/Image", image(t, c, "rgb8")))
        raw = np.round(np.asarray(d, np.float64) / depth_units).astype("<u2")
        td = t + depth_offset
        bag_d = bag + int(round(depth_offset * 1e9))
        msgs.append((bag_d, VIEWER["depth"], "sensor_msgs/msg/Image", image(td, raw, "mono16")))
    with Writer(Path(path)) as wr:
        conns = {}
        for _, topic, ty, _ in msgs:
            if topic not in conns:
                conns[topic] = wr.add_connection(topic, ty, typestore=ts)
        for t, topic, ty, m in sorted(msgs, key=lambda x: x[0]):
            wr.write(conns[topic], t, ts.serialize_ros1(m, ty))
    return Path(path)


def write_recording(sequence: Path, out: Path, kind: str = "mcap") -> Path:
    """``sequence`` (any layout priorlib reads) as a user's recording would come: ``out/bag``
    (a ROS 2 bag, ``kind`` its storage, or a ROS 1 ``out/bag.bag``) without poses,
    ``out/masks/<frame>.png`` (8- or 16-bit instance ids, as a segmenter writes them) and the
    true camera poses ``out/truth.txt`` (TUM format, the bag's colour stamps): what
    ``make demo`` maps with ``--odometry`` and scores with ``priorlib evaluate --align-to``."""
    from online.sequences import open_sequence

    seq = open_sequence(Path(sequence), say=False)
    frames = [seq[i] for i in range(len(seq))]
    out = Path(out)
    if out.exists():
        raise SystemExit(f"{out}: exists; not overwritten")
    (out / "masks").mkdir(parents=True)
    for i, f in enumerate(frames):
        ids = np.asarray(f.instances)
        Image.fromarray(ids.astype(np.uint8 if ids.max() < 256 else np.uint16)).save(
            out / "masks" / f"{i}.png"
        )
    write_tum_poses(out / "truth.txt", color_stamps(len(frames)), [f.T_world_cam for f in frames])
    return write_bag(
        out / ("bag.bag" if kind == "ros1" else "bag"), frames, kind=kind, with_poses=False
    )


if __name__ == "__main__":
    import sys

    if len(sys.argv) not in (3, 4):
        raise SystemExit(
            "usage: python -m tests.online.sequences.writers SEQUENCE OUT [mcap|sqlite3|ros1]"
        )
    print(write_recording(*sys.argv[1:]))
