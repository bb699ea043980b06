"""Camera poses from a bag's ``/tf`` and ``/tf_static`` (``tf2_msgs/TFMessage`` of
``geometry_msgs/TransformStamped``): the transforms chained from the world frame to the colour
images' ``header.frame_id`` (the optical frame, OpenCV axes), as ``tf2`` would look them up.

Each ``TransformStamped`` is a link parent → child (``T_parent_child``: the child frame's pose
in the parent frame). Static links (a ``*tf_static`` topic) are taken once; dynamic links are
interpolated at each colour stamp (position linearly, rotation by slerp, as
:func:`~online.sequences.recording.interpolate_poses`), and a frame outside a dynamic link's
time span is left out. The world is the root of the optical frame's tree (``map``, ``odom``,
``world``: the frame with no parent) unless ``world`` names another frame of the same tree.
Frame names are compared without a leading ``/`` (ROS 1's tf prefix).
"""

from __future__ import annotations

import math
from array import array

import numpy as np

from online.errors import InputError
from online.sequences.recording import check_increasing, interpolate_poses

__all__ = ["TF", "TfTree", "tf_topics"]

TF = "tf2_msgs/msg/TFMessage"
TF_TYPES = (TF, "tf/msg/tfMessage")
"""tf2's message, and tf's of older ROS 1 bags (the same fields)."""


def tf_topics(types: dict[str, str]) -> list[str]:
    """The bag's topics of tf messages, sorted."""
    return sorted(t for t, ty in types.items() if ty in TF_TYPES)


def is_static(topic: str) -> bool:
    return topic.rstrip("/").endswith("tf_static")


def _name(frame: str) -> str:
    return str(frame).strip().lstrip("/")


def _row(tr) -> tuple[float, ...]:
    """(tx, ty, tz, qx, qy, qz, qw) of a ``geometry_msgs/Transform``; ValueError for a zero
    or non-finite one."""
    r = (
        float(tr.translation.x),
        float(tr.translation.y),
        float(tr.translation.z),
        float(tr.rotation.x),
        float(tr.rotation.y),
        float(tr.rotation.z),
        float(tr.rotation.w),
    )
    if not all(math.isfinite(v) for v in r) or math.hypot(*r[3:]) < 1e-9:
        raise ValueError("a zero or non-finite rotation")
    return r


def _matrices(rows: np.ndarray) -> np.ndarray:
    """(N, 4, 4) of (N, 7) rows (:func:`_row`)."""
    from scipy.spatial.transform import Rotation

    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :3] = Rotation.from_quat(rows[:, 3:]).as_matrix()
    T[:, :3, 3] = rows[:, :3]
    return T


class TfTree:
    """The links of a bag's tf topics, added message by message (:meth:`add`), then chained
    (:meth:`poses`). ``where``: the bag, for messages."""

    def __init__(self, where):
        self.where = where
        self.parent: dict[str, str] = {}
        self.static: dict[str, tuple[float, ...]] = {}
        self.dynamic: dict[str, array] = {}  # child → (t, tx .. qw) × samples, flat
        self.topic_of: dict[str, str] = {}

    def add(self, msg, topic: str) -> None:
        """The transforms of one ``TFMessage`` on ``topic`` (kept as 8 numbers each: a long
        bag's /tf holds millions)."""
        static = is_static(topic)
        for tr in msg.transforms:
            parent, child = _name(tr.header.frame_id), _name(tr.child_frame_id)
            had = self.parent.get(child)
            if had is not None and had != parent:
                raise InputError(
                    self.where,
                    f"topic {topic}: frame {child!r} has two parents, {had!r} and {parent!r} "
                    "(tf is a tree)",
                )
            try:
                row = _row(tr.transform)
            except ValueError as exc:
                raise InputError(self.where, f"topic {topic}: {parent} → {child}: {exc}") from exc
            self.parent[child] = parent
            self.topic_of.setdefault(child, topic)
            if static:
                self.static[child] = row  # the last one holds
            else:
                s = tr.header.stamp
                t = (int(s.sec) * 1_000_000_000 + int(s.nanosec)) / 1e9
                a = self.dynamic.setdefault(child, array("d"))
                if len(a) and t == a[-8]:  # the same transform sent twice
                    continue
                a.extend((t, *row))

    def frames(self) -> list[str]:
        return sorted(set(self.parent) | set(self.parent.values()))

    def up(self, frame: str) -> list[str]:
        """``frame``, its parent, ..., its tree's root."""
        out = [frame]
        while out[-1] in self.parent:
            out.append(self.parent[out[-1]])
            if len(out) > len(self.parent) + 1:
                raise InputError(self.where, f"tf frames form a loop through {frame!r}")
        return out

    def _link(self, child: str, at: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(kept (N,), T_parent_child (N, 4, 4)) of one link at times ``at``."""
        if child in self.dynamic:
            rows = np.frombuffer(self.dynamic[child], np.float64).reshape(-1, 8)
            where = f"{self.where}: topic {self.topic_of[child]}: {self.parent[child]} → {child}"
            check_increasing(rows[:, 0], where, "header stamps")
            keep, T = interpolate_poses(rows[:, 0], _matrices(rows[:, 1:]), at)
            out = np.tile(np.eye(4), (len(at), 1, 1))
            out[keep] = T
            return keep, out
        T = _matrices(np.array([self.static[child]]))[0]
        return np.ones(len(at), bool), np.tile(T, (len(at), 1, 1))

    def _from_root(self, chain: list[str], at: np.ndarray):
        """(kept, T_top_frame (N, 4, 4)) along ``chain`` (frame ... top, part of :meth:`up`)."""
        keep = np.ones(len(at), bool)
        T = np.tile(np.eye(4), (len(at), 1, 1))
        for child in chain[:-1]:
            k, L = self._link(child, at)
            keep &= k
            T = L @ T
        return keep, T

    def poses(self, target: str, at: np.ndarray, world: str | None = None):
        """(kept (N,), T_world_target (kept, 4, 4), the chain world … target) at times ``at``
        (seconds). ``world``: None for the target's tree's root. InputError naming the bag
        and the frames found when ``target`` or ``world`` is not in the target's tree."""
        target = _name(target)
        found = f"tf frames found: {self.frames() or 'none'}"
        if target not in self.parent:
            raise InputError(
                self.where,
                f"the colour images' frame {target!r} (their header.frame_id) is not a child "
                f"in /tf or /tf_static ({found}): give --poses FILE or --odometry",
            )
        chain = self.up(target)
        root = chain[-1]
        world = root if world is None else _name(world)
        wchain = self.up(world) if world in self.parent or world == root else [world]
        if wchain[-1] != root:
            raise InputError(
                self.where,
                f"--world-frame {world!r} is not connected to the colour images' frame "
                f"{target!r} (whose tf root is {root!r}; {found})",
            )
        # from the frame both hang from: links above it cancel (and need no stamps)
        common = next(f for f in wchain if f in chain)
        down, up = chain[: chain.index(common) + 1], wchain[: wchain.index(common) + 1]
        keep, T = self._from_root(down, at)
        wkeep, W = self._from_root(up, at)
        keep &= wkeep
        T = np.linalg.inv(W) @ T
        path = up + down[:-1][::-1]
        return keep, T[keep], path
