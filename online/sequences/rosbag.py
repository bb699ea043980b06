"""ROS 1 ``.bag`` files, ROS 2 bag folders (sqlite3 or mcap storage) and ``.mcap`` files, read
through ``rosbags`` (pure Python, no ROS install: the ``rosbag`` extra), streamed.

Topics (:func:`online.sequences.rosbag_msgs.choose_topics`): ``--rgb-topic``, ``--depth-topic``,
``--info-topic``, ``--pose-topic`` if given, else the RealSense ROS wrapper's names
(``/camera/color/image_raw``, ``/camera/aligned_depth_to_color/image_raw``,
``/camera/color/camera_info``; Azure Kinect's and openni's too), else the only topic of its
message type. Colour: ``sensor_msgs/Image`` (rgb8, bgr8, rgba8, bgra8) or
``CompressedImage`` (jpeg, png); depth: Image 16UC1 (millimetres, or ``--depth-scale`` units
per metre) or 32FC1 (metres), or a 16UC1 compressedDepth PNG. Depth must be registered to the
colour camera (the same pixels: RealSense's ``aligned_depth_to_color``): a bag whose depth
topics are not is refused with the topics it has. K from the colour topic's ``CameraInfo``
(its distortion is said, the images used as given) or ``--intrinsics``.

RealSense Viewer's own recordings (librealsense's ``/device_0/sensor_*/Color_0/image/data``
names, :mod:`online.sequences.realsense`) are found too; their depth, in the depth camera, is
registered to colour with the recorded extrinsics, or refused without them.

Colour and depth pair by ``header.stamp`` as TUM's ``associate.py`` (within ``max_dt``).
Poses: ``geometry_msgs/PoseStamped`` or ``nav_msgs/Odometry`` on the pose topic, the pose of
the colour camera's optical frame in the world (OpenCV axes: x right, y down, z forward),
interpolated at each colour stamp as TUM's ground truth; frames outside its span left out.
Without a pose topic (or with ``--pose-topic /tf``), ``/tf`` + ``/tf_static`` chained to the
colour images' frame (:mod:`online.sequences.rosbag_tf`). ``--poses FILE`` replaces them.

Streaming: opening reads every colour and depth message once to index its bag time and
header stamp (nothing kept but those); a frame is then read on demand by its bag time, so
memory does not grow with the bag's length. Frame numbers are the colour messages' order
(0, 1, ...): a frame's mask is ``MASKS/<number>.png``, zero-padded or not.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from online.errors import InputError, require
from online.sequences import realsense as rs
from online.sequences import rosbag_msgs as rm
from online.sequences.base import check_intrinsics
from online.sequences.frame import Frame
from online.sequences.layouts import Layout, register
from online.sequences.recording import (
    RecordingOptions,
    RecordingReader,
    associate,
    check_increasing,
    interpolate_poses,
)
from online.sequences.rosbag_tf import TF_TYPES, TfTree, tf_topics

__all__ = ["RosbagSequence", "is_bag"]


def is_bag(path: Path) -> bool:
    """A ``.bag`` or ``.mcap`` file, or a folder with a ROS 2 ``metadata.yaml``."""
    path = Path(path)
    if path.is_file():
        return path.suffix in (".bag", ".mcap")
    return (path / "metadata.yaml").is_file()


class RosbagSequence(RecordingReader):
    """A bag's colour, depth, camera and poses as frames (module docstring). Args: path (a
    ``.bag``, a ``.mcap`` or a ROS 2 bag folder); K (3, 3) replacing the camera info; options
    (topics, masks, ``max_dt``, ``depth_scale``; with ``poses`` set no pose topic is read)."""

    def __init__(self, path, K=None, options: RecordingOptions | None = None):
        self.path = Path(path)
        opt = options or RecordingOptions()
        self.notes = []
        self.scale16 = float(opt.depth_scale or 1000.0)
        self._reader = None
        reader = self._open()
        types = {t: info.msgtype for t, info in reader.topics.items()}
        self.topics = rm.choose_topics(types, opt, self.path)
        self._all_types, self._world_frame = types, opt.world_frame
        self.types = {k: types[t] for k, t in self.topics.items() if t is not None}
        if (
            opt.world_frame is not None
            and opt.poses is None
            and self.types.get("pose") not in TF_TYPES
        ):
            raise InputError(
                self.path,
                f"--world-frame {opt.world_frame}: for poses from /tf, not "
                f"{self.topics['pose'] or 'a bag without tf'} (--pose-topic /tf)",
            )
        rgb_t, self._rgb = self._index("rgb")
        dep_t, self._dep = self._index("depth")
        pairs = associate(rgb_t / 1e9, dep_t / 1e9, opt.max_dt)
        if not pairs:
            raise InputError(
                self.path,
                f"topics {self.topics['rgb']} and {self.topics['depth']}: no depth image "
                f"within {opt.max_dt:g} s of any colour image (--max-dt)",
            )
        if len(pairs) < max(len(rgb_t), len(dep_t)):
            self.notes.append(
                f"{len(rgb_t) - len(pairs)} of {len(rgb_t)} colour and "
                f"{len(dep_t) - len(pairs)} of {len(dep_t)} depth images have no partner "
                f"within {opt.max_dt:g} s: left out"
            )
        self._pairs = pairs
        stamps = np.array([rgb_t[i] for i, _ in pairs], np.int64)
        self._camera(K)
        self._register = self._registration(types, opt)
        keep = np.ones(len(pairs), bool)
        if opt.poses is None and not opt.odometry:  # else replaced by open_sequence
            keep, poses = self._poses(stamps)
        else:
            poses = np.tile(np.eye(4), (len(pairs), 1, 1))  # replaced by open_sequence
        self.ids = [int(i) for i in np.flatnonzero(keep)]
        self.stamps_ns = stamps[keep]
        self.poses = poses
        self._open_masks(opt.masks)

    # -- the bag ------------------------------------------------------------------------

    def _open(self):
        if self._reader is None:
            hl = require("rosbags.highlevel", "rosbag", "reading ROS bags")
            stores = require("rosbags.typesys", "rosbag", "reading ROS bags")
            try:
                r = hl.AnyReader(
                    [self.path], default_typestore=stores.get_typestore(stores.Stores.ROS2_HUMBLE)
                )
                r.open()
            except Exception as exc:  # rosbags' own errors, a truncated or foreign file
                raise InputError(self.path, f"not a readable bag ({_why(exc)})") from exc
            self._reader = r
        return self._reader

    def __getstate__(self):  # an open file does not travel to another process
        return {**self.__dict__, "_reader": None}

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def _messages(self, key: str, start=None, stop=None):
        """(bag time, message) of a topic, deserialised; InputError naming the bag and topic
        when the bag is corrupt or cut short."""
        for _, t, msg in self._messages_on([self.topics[key]], start, stop):
            yield t, msg

    def _messages_on(self, topics: list[str], start=None, stop=None):
        """(topic, bag time, message) of ``topics``, in bag time order."""
        r = self._open()
        conns = [c for c in r.connections if c.topic in topics]
        it = r.messages(connections=conns, start=start, stop=stop)
        topic = " and ".join(topics)
        while True:
            try:
                conn, t, raw = next(it)
                topic = conn.topic
                msg = r.deserialize(raw, conn.msgtype)
            except StopIteration:
                return
            except Exception as exc:  # a corrupt chunk, a record cut short
                raise InputError(self.path, f"topic {topic}: unreadable ({_why(exc)})") from exc
            yield conn.topic, t, msg

    def _index(self, key: str) -> tuple[np.ndarray, list[tuple[int, int]]]:
        """(header stamps ns, [(bag time, rank among messages at that time)]) of a topic's
        messages, the first one's encoding checked; stamps must increase."""
        stamps, where, last_t, rank = [], [], None, 0
        for t, msg in self._messages(key):
            if not stamps:
                rm.check_encoding(self.types[key], msg, key == "depth", self.path, self.topics[key])
                if key == "rgb":
                    self.rgb_frame = str(msg.header.frame_id)
                    self.rgb_size = (int(getattr(msg, "height", 0)), int(getattr(msg, "width", 0)))
            rank = rank + 1 if t == last_t else 0
            last_t = t
            stamps.append(rm.stamp_ns(msg))
            where.append((t, rank))
        if not stamps:
            raise InputError(self.path, f"topic {self.topics[key]}: no messages")
        stamps = np.array(stamps, np.int64)
        check_increasing(stamps / 1e9, f"{self.path}: topic {self.topics[key]}", "header stamps")
        return stamps, where

    def _one(self, key: str, at: tuple[int, int]):
        t, rank = at
        for k, (_, msg) in enumerate(self._messages(key, t, t + 1)):
            if k == rank:
                return msg
        raise InputError(self.path, f"topic {self.topics[key]}: message at {t} ns is gone")

    def _camera(self, K) -> None:
        if K is not None:
            self.K, self.K_source = np.asarray(K, np.float64), "--intrinsics"
            return
        topic = self.topics["info"]
        if topic is None:
            raise InputError(
                self.path,
                f"no camera_info topic beside {self.topics['rgb']}: name one with "
                "--info-topic, or give --intrinsics FX FY CX CY",
            )
        msg = next((m for _, m in self._messages("info")), None)
        if msg is None:
            raise InputError(self.path, f"topic {topic}: no messages")
        self.K, model, d, self.info_size = rm.camera_K(msg)
        self.K_source = f"{self.path.name}:{topic}"
        check_intrinsics(f"{self.path}: topic {topic}", self.K)
        if np.any(d != 0):
            self.notes.append(
                f"{topic} gives {model} distortion ({' '.join(f'{v:.4g}' for v in d)}): the "
                "images are used as given, not undistorted"
            )

    def _first(self, topic: str):
        msg = next((m for _, _, m in self._messages_on([topic])), None)
        if msg is None:
            raise InputError(self.path, f"topic {topic}: no messages")
        return msg

    def _registration(self, types: dict, opt):
        """(K_depth, T_color_depth, colour (H, W)) to register a RealSense Viewer recording's
        depth to colour (:mod:`online.sequences.realsense`), None for depth already
        registered; the depth units from its option topic unless ``--depth-scale``."""
        depth, rgb = self.topics["depth"], self.topics["rgb"]
        if not rs.viewer_streams([depth]):
            return None
        units = rs.units_topic(depth, types)
        if opt.depth_scale is None and units is not None:
            u = float(f"{float(self._first(units).data):.7g}")  # float32's 0.001 is 0.001
            if not (np.isfinite(u) and u > 0):
                raise InputError(self.path, f"topic {units}: depth units {u} are not > 0")
            self.scale16 = 1.0 / u
        info_d = rs.info_topic(depth)
        tf_c, tf_d = rs.extrinsics_topics(rgb, types), rs.extrinsics_topics(depth, types)
        groups = sorted({t.rsplit("/", 1)[1] for t in tf_c} & {t.rsplit("/", 1)[1] for t in tf_d})
        if not groups or info_d not in types or not rs.viewer_streams([rgb]):
            heads = (rs.prefix(rgb) + "/", rs.prefix(depth) + "/")
            have = sorted(t for t in types if t.startswith(heads) and "/image/" not in t)
            raise InputError(
                self.path,
                f"depth {depth} is in the depth camera, not registered to colour {rgb}, and "
                f"the bag lacks what registering needs ({info_d}, {rs.prefix(rgb)}/tf/N and "
                f"{rs.prefix(depth)}/tf/N; the streams' other topics: {have or 'none'}): "
                "record with realsense2_camera, align_depth:=true",
            )
        try:
            E_c = rs.transform_matrix(self._first(f"{rs.prefix(rgb)}/tf/{groups[0]}"))
            E_d = rs.transform_matrix(self._first(f"{rs.prefix(depth)}/tf/{groups[0]}"))
        except ValueError as exc:
            raise InputError(self.path, f"{rs.prefix(rgb)}/tf/{groups[0]}: {exc}") from exc
        Kd = rm.camera_K(self._first(info_d))[0]
        check_intrinsics(f"{self.path}: topic {info_d}", Kd)
        self.notes.append(
            f"{depth} is in the depth camera: registered to {rgb} with the recorded extrinsics"
        )
        return Kd, E_c @ np.linalg.inv(E_d), self.rgb_size

    def _poses(self, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        topic = self.topics["pose"]
        if topic is None:
            raise InputError(
                self.path,
                "no pose topic (geometry_msgs/PoseStamped or nav_msgs/Odometry): give a "
                "trajectory with --poses FILE (TUM format), or --pose-topic",
            )
        if self.types.get("pose") in TF_TYPES:
            return self._tf_poses(stamps)
        ts, Ts = [], []
        for _, msg in self._messages("pose"):
            try:
                Ts.append(rm.pose_matrix(msg))
            except ValueError as exc:
                raise InputError(self.path, f"topic {topic}: {exc}") from exc
            ts.append(rm.stamp_ns(msg) / 1e9)
        if not ts:
            raise InputError(self.path, f"topic {topic}: no messages")
        ts = np.array(ts)
        check_increasing(ts, f"{self.path}: topic {topic}", "header stamps")
        keep, poses = interpolate_poses(ts, np.array(Ts), stamps / 1e9)
        if not keep.any():
            raise InputError(self.path, f"topic {topic}: its time span covers no colour frame")
        if not keep.all():
            self.notes.append(
                f"{int((~keep).sum())} of {len(keep)} frames lie outside {topic}'s time "
                "span: left out"
            )
        self.pose_source = {"source": "recording", "path": str(self.path.resolve()), "topic": topic}
        return keep, poses

    def _tf_poses(self, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The colour optical frame's poses chained through the bag's tf topics."""
        topics = tf_topics(self._all_types)
        tree = TfTree(self.path)
        for topic, _, msg in self._messages_on(topics):
            tree.add(msg, topic)
        keep, poses, chain = tree.poses(self.rgb_frame, stamps / 1e9, self._world_frame)
        if not keep.any():
            raise InputError(
                self.path,
                f"tf chain {' → '.join(chain)}: its dynamic links' time spans cover no colour "
                "frame",
            )
        if not keep.all():
            self.notes.append(
                f"{int((~keep).sum())} of {len(keep)} frames lie outside the time span of the "
                f"tf chain {' → '.join(chain)}: left out"
            )
        self.pose_source = {
            "source": "recording",
            "path": str(self.path.resolve()),
            "topic": " + ".join(topics),
            "tf_chain": chain,
        }
        return keep, poses

    # -- frames -------------------------------------------------------------------------

    def _depth(self, i: int) -> np.ndarray:
        msg = self._one("depth", self._dep[self._pairs[self.ids[i]][1]])
        try:
            d = rm.decode_depth(self.types["depth"], msg, self.scale16)
        except (ValueError, OSError) as exc:
            raise InputError(self.path, f"topic {self.topics['depth']}: {_why(exc)}") from exc
        if self._register is not None:
            Kd, T, size = self._register
            d = rs.register_depth(d, Kd, T, self.K, size)
        self._fit_camera(f"{self.path}: topic {self.topics['depth']}", d.shape)
        return d

    def __getitem__(self, i: int) -> Frame:
        self._check(i)
        depth = self._depth(i)
        msg = self._one("rgb", self._rgb[self._pairs[self.ids[i]][0]])
        try:
            color = rm.decode_color(self.types["rgb"], msg)
        except (ValueError, OSError) as exc:
            raise InputError(self.path, f"topic {self.topics['rgb']}: {_why(exc)}") from exc
        if color.shape[:2] != depth.shape:
            raise InputError(
                self.path,
                f"colour ({self.topics['rgb']}) is {color.shape[1]}×{color.shape[0]}, depth "
                f"({self.topics['depth']}) {depth.shape[1]}×{depth.shape[0]}: depth must be "
                "registered to colour (RealSense: aligned_depth_to_color)",
            )
        return self._frame(i, color, depth)

    def depth_path(self, i: int) -> Path:
        return self.path

    def camera(self) -> dict:
        """The camera and the image size (the first frame's depth, read)."""
        H, W = self._depth(0).shape
        return {"K": self.K.tolist(), "width": W, "height": H, "source": self.K_source}

    def number(self, i: int) -> int:
        """Frame i's colour message's place on its topic (0, 1, ...)."""
        self._check(i)
        return int(self._pairs[self.ids[i]][0])

    def index_of(self, number: int) -> int | None:
        if not hasattr(self, "_index_of"):
            self._index_of = {self.number(i): i for i in range(len(self))}
        return self._index_of.get(number)

    def stamp(self, i: int) -> float:
        self._check(i)
        return int(self.stamps_ns[i]) / 1e9


def _why(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _open(path: Path, K=None, filter_depth=None, options=None) -> RosbagSequence:
    return RosbagSequence(path, K=K, options=options)


register(Layout("rosbag", is_bag, _open, priority=3, takes_options=True))
