"""What the readers of one's own recordings share (TUM RGB-D folders, ROS bags): the recording
options of the command line, colour–depth pairing by time stamp as TUM's ``associate.py``, TUM
trajectories (read, interpolated at frame stamps, written), instance-mask folders, and a pose
file replacing a sequence's own poses (``--poses``, any layout).

Time stamps are seconds (float64). A layout without stamps (vMAP's Replica, ScanNet) stamps its
frames by their file numbers (:meth:`~online.sequences.base.SequenceReader.stamp`), so a TUM
trajectory for it names frame k at time k.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np

from online.errors import InputError
from online.sequences.base import (
    VMAP_BACKGROUND_CLASS_NAMES,
    SequenceReader,
    read_image,
    read_trajectory,
)
from online.sequences.frame import Frame

__all__ = [
    "RecordingReader",
    "MaskDir",
    "RecordingOptions",
    "Reposed",
    "associate",
    "interpolate_poses",
    "read_pose_file",
    "read_tum_trajectory",
    "with_pose_file",
    "write_tum_trajectory",
]


@dataclass(frozen=True)
class RecordingOptions:
    """How a recording is read (``priorlib-map`` flags); every field but ``poses`` is for the
    recording layouts (``tum``, ``rosbag``) only."""

    masks: Path | None = None
    """``--masks DIR``: one instance-id PNG per colour frame, named by the frame's stem."""
    max_dt: float = 0.02
    """``--max-dt``: seconds within which colour and depth stamps pair (TUM's 0.02)."""
    depth_scale: float | None = None
    """``--depth-scale``: 16-bit depth units per metre (None: TUM 5000, ROS 16UC1 1000)."""
    rgb_topic: str | None = None
    depth_topic: str | None = None
    info_topic: str | None = None
    pose_topic: str | None = None
    poses: Path | None = None
    """``--poses FILE``: a trajectory replacing the recording's own poses (any layout)."""
    odometry: bool = False
    """``--odometry``: poses tracked from the frames (:mod:`online.sequences.odometry`)."""
    world_frame: str | None = None
    """``--world-frame``: the tf frame a bag's ``/tf`` poses are in (None: the tree's root)."""

    def __post_init__(self) -> None:
        if not (isinstance(self.max_dt, (int, float)) and self.max_dt > 0):
            raise ValueError(f"--max-dt must be > 0 seconds, got {self.max_dt!r}")
        if self.depth_scale is not None and not self.depth_scale > 0:
            raise ValueError(f"--depth-scale must be > 0, got {self.depth_scale!r}")
        if self.odometry and self.poses is not None:
            raise ValueError("--odometry tracks the poses: no --poses with it")

    def as_record(self) -> dict:
        """The options as report.json keeps them (paths absolute, None where not given)."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = (
                str(Path(v).resolve())
                if isinstance(v, (str, Path))
                and f.name
                in (
                    "masks",
                    "poses",
                )
                else v
            )
        return out

    def recording_only(self) -> list[str]:
        """The flags given that only the recording layouts read."""
        default = RecordingOptions()
        return [
            "--" + f.name.replace("_", "-")
            for f in fields(self)
            if f.name not in ("poses", "odometry")
            and getattr(self, f.name) != getattr(default, f.name)
        ]


def associate(first: np.ndarray, second: np.ndarray, max_dt: float) -> list[tuple[int, int]]:
    """Pairs (i, j) of stamps ``first[i]``, ``second[j]`` as TUM's ``associate.py``: every
    pair closer than ``max_dt`` is a candidate, the closest candidates are taken first, each
    stamp used once; sorted by i. Both arrays sorted ascending."""
    first, second = np.asarray(first, np.float64), np.asarray(second, np.float64)
    lo = np.searchsorted(second, first - max_dt, side="left")
    hi = np.searchsorted(second, first + max_dt, side="right")
    cand = [
        (abs(first[i] - second[j]), i, j)
        for i in range(len(first))
        for j in range(lo[i], hi[i])
        if abs(first[i] - second[j]) < max_dt
    ]
    cand.sort()
    used_a, used_b, out = set(), set(), []
    for _, i, j in cand:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            out.append((i, j))
    return sorted(out)


def check_increasing(stamps: np.ndarray, where, what: str = "time stamps") -> None:
    """InputError naming ``where`` unless ``stamps`` strictly increase."""
    stamps = np.asarray(stamps, np.float64)
    back = np.flatnonzero(np.diff(stamps) <= 0)
    if len(back):
        k = int(back[0]) + 1
        raise InputError(
            where,
            f"{what} are not increasing: entry {k} ({stamps[k]:.6f}) follows {stamps[k - 1]:.6f}",
        )


def read_tum_trajectory(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(stamps (N,), camera-to-world (N, 4, 4)) of a TUM trajectory (``# comments``, then
    ``timestamp tx ty tz qx qy qz qw`` per line); InputError naming the file and line."""
    from scipy.spatial.transform import Rotation

    stamps, rows = [], []
    try:
        lines = Path(path).read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"not readable ({exc})") from exc
    for n, line in enumerate(lines, 1):
        line = line.replace(",", " ").strip()
        if not line or line.startswith("#"):
            continue
        try:
            v = [float(x) for x in line.split()]
        except ValueError as exc:
            raise InputError(path, f"line {n}: not numbers ({exc})") from exc
        if len(v) != 8:
            raise InputError(
                path, f"line {n}: {len(v)} numbers, need 8 (timestamp tx ty tz qx qy qz qw)"
            )
        if not np.isfinite(v).all() or np.linalg.norm(v[4:]) < 1e-9:
            raise InputError(path, f"line {n}: a non-finite number or a zero quaternion")
        stamps.append(v[0])
        rows.append(v[1:])
    if not rows:
        raise InputError(path, "holds no poses")
    stamps, rows = np.array(stamps), np.array(rows)
    check_increasing(stamps, path)
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :3] = Rotation.from_quat(rows[:, 3:]).as_matrix()  # x y z w, normalised
    T[:, :3, 3] = rows[:, :3]
    return stamps, T


def read_pose_file(path: Path) -> tuple[np.ndarray | None, np.ndarray]:
    """A ``--poses`` file: TUM format (8 numbers a line: stamps and poses) or vMAP's
    ``traj_w_c.txt`` (16 numbers a line, or 4 lines of 4: no stamps, one pose per frame)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "not found")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"not readable ({exc})") from exc
    first = next((ln for ln in text.splitlines() if ln.strip() and ln[0] != "#"), "")
    if len(first.replace(",", " ").split()) == 8:
        return read_tum_trajectory(path)
    return None, read_trajectory(path)


def interpolate_poses(
    stamps: np.ndarray, T: np.ndarray, at: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(kept (M,) bool, poses (kept, 4, 4)): trajectory ``stamps``/``T`` at times ``at``,
    position linear and rotation slerped between the samples around each time; times outside
    the trajectory's span are not kept. ``stamps`` increasing."""
    from scipy.spatial.transform import Rotation, Slerp

    at = np.asarray(at, np.float64)
    keep = (at >= stamps[0]) & (at <= stamps[-1])
    t = at[keep]
    out = np.tile(np.eye(4), (len(t), 1, 1))
    if len(t) == 0:
        return keep, out
    for k in range(3):
        out[:, k, 3] = np.interp(t, stamps, T[:, k, 3])
    if len(stamps) == 1:
        out[:, :3, :3] = T[0, :3, :3]
    else:
        out[:, :3, :3] = Slerp(stamps, Rotation.from_matrix(T[:, :3, :3]))(t).as_matrix()
    return keep, out


def write_tum_trajectory(path: Path, stamps, poses) -> None:
    """``timestamp tx ty tz qx qy qz qw`` per pose (TUM's format), a comment line first."""
    from scipy.spatial.transform import Rotation

    poses = np.asarray(poses, np.float64).reshape(-1, 4, 4)
    lines = ["# timestamp tx ty tz qx qy qz qw (camera-to-world, OpenCV camera axes)"]
    if len(poses):
        q = Rotation.from_matrix(poses[:, :3, :3]).as_quat()
        for t, T, qq in zip(stamps, poses, q):
            vals = " ".join(f"{v:.9g}" for v in (*T[:3, 3], *qq))
            lines.append(f"{float(t):.6f} {vals}")
    Path(path).write_text("\n".join(lines) + "\n")


def read_mask(path: Path) -> np.ndarray:
    """(H, W) int64 instance ids of a mask PNG: 8- or 16-bit grey, or RGB with the id in its
    three bytes, ``R + 256 G + 256² B`` (COCO panoptic's ``rgb2id``: ids past 16 bits)."""
    try:
        a = read_image(path, (np.uint8, np.uint16, np.int32), 2)
    except InputError:
        rgb = read_image(path, (np.uint8,), 3)  # the message of a 3-D image that is not RGB
        if rgb.shape[2] != 3:
            raise
        a = rgb[..., 0].astype(np.int64) + 256 * rgb[..., 1] + 65536 * rgb[..., 2].astype(np.int64)
    return np.asarray(a, np.int64)


class MaskDir:
    """A ``--masks`` folder: one PNG per colour frame (8- or 16-bit instance ids, or RGB ids
    ``R + 256 G + 256² B`` as COCO panoptic writes them; 0 = none),
    named by the frame's stem (a TUM frame: its colour file's; a bag's frame: its number,
    zero-padded or not); optional ``classes.json`` (``{"id": "name"}`` or a list of ``{"id",
    "name"}``) whose background class names (:data:`VMAP_BACKGROUND_CLASS_NAMES`) become 0;
    optional per-frame ``<stem>.json`` beside a mask, as segmenters export them, for ids that
    mean something only in that frame: ``{"id": "name"}``, ``{"id": {"class": name, "score":
    s}}`` or a list of ``{"id", "class" (or "name"), "score"}`` — background names become 0,
    the others are the frame's :attr:`~online.sequences.Frame.classes`."""

    def __init__(self, root: Path):
        self.root = Path(root)
        if not self.root.is_dir():
            raise InputError(self.root, "not found: --masks needs a folder of PNG masks")
        self.by_name = {p.stem: p for p in self.root.glob("*.png")}
        if not self.by_name:
            raise InputError(self.root, "holds no .png masks")
        self.by_number: dict[int, Path] = {}
        for stem, p in sorted(self.by_name.items()):
            if stem.isdigit():
                if int(stem) in self.by_number:
                    raise InputError(p, f"names the same frame as {self.by_number[int(stem)].name}")
                self.by_number[int(stem)] = p
        self.background = self._classes(self.root / "classes.json")

    @staticmethod
    def _table(path: Path) -> dict[int, str]:
        """Instance id → class name (lower case) of a classes file (class docstring)."""
        try:
            doc = json.loads(path.read_text())
            if isinstance(doc, dict):
                items = [(k, v["class"] if isinstance(v, dict) else v) for k, v in doc.items()]
            else:  # a list of {"id", "class" or "name", "score"}
                items = [(c["id"], c["class"] if "class" in c else c["name"]) for c in doc]
            return {int(k): str(v).strip().lower() for k, v in items}
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            raise InputError(path, f"needs instance id → class name ({exc})") from exc

    @classmethod
    def _classes(cls, path: Path) -> set[int]:
        if not path.is_file():
            return set()
        return {i for i, n in cls._table(path).items() if n in VMAP_BACKGROUND_CLASS_NAMES}

    def frame_classes(self, key: str | int) -> dict[int, str] | None:
        """The frame's own ``<stem>.json`` (id → class name), None without one."""
        p = self.path(key)
        j = None if p is None else p.with_suffix(".json")
        return self._table(j) if j is not None and j.is_file() else None

    def path(self, key: str | int) -> Path | None:
        """The mask of a frame (stem or number), or None."""
        return self.by_number.get(key) if isinstance(key, int) else self.by_name.get(key)

    def read(self, key: str | int, shape: tuple[int, int]) -> np.ndarray:
        """(H, W) int64 ids of the frame's mask (zeros without one); InputError naming the
        mask when its size is not ``shape``."""
        p = self.path(key)
        if p is None:
            return np.zeros(shape, np.int64)
        inst = read_mask(p)
        if inst.shape != tuple(shape):
            raise InputError(
                p,
                f"mask is {inst.shape[1]}×{inst.shape[0]}, the frame's images are "
                f"{shape[1]}×{shape[0]}",
            )
        bg = set(self.background)
        own = self.frame_classes(key)
        if own:
            bg |= {i for i, n in own.items() if n in VMAP_BACKGROUND_CLASS_NAMES}
        if bg:
            inst[np.isin(inst, list(bg))] = 0
        return inst

    def note_missing(self, keys: list) -> str | None:
        """The note for frames without a mask (None: all have one)."""
        missing = sum(self.path(k) is None for k in keys)
        if not missing:
            return None
        return (
            f"{missing} of {len(keys)} frames have no mask in {self.root} (named by the "
            "frame's stem): they have no objects"
        )


NO_MASKS = (
    "no --masks: the frames have no instance ids, so no object is mapped (--segment geometric "
    "finds objects in the depth; --method tsdf-scene fuses the scene; docs/recordings.md)"
)


class RecordingReader(SequenceReader):
    """What the readers of recordings (TUM folders, bags) share: frames from their colour,
    depth and optional masks folder (``masks``, keyed by :meth:`mask_key`)."""

    masks: MaskDir | None = None

    def _open_masks(self, folder: Path | None) -> None:
        """``--masks`` (None: no objects in any frame) and its notes: frames without a mask."""
        self.masks = None if folder is None else MaskDir(folder)
        if self.masks is None:
            self.notes.append(NO_MASKS)
            return
        note = self.masks.note_missing([self.mask_key(i) for i in range(len(self))])
        if note:
            self.notes.append(note)

    def _depth(self, i: int) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def mask_key(self, i: int) -> str | int:
        """The name frame ``i``'s mask has in the masks folder (its number by default)."""
        return self.number(i)

    def _frame(self, i: int, color: np.ndarray, depth: np.ndarray) -> Frame:
        """Frame ``i`` of uint8 ``color`` and ``depth`` in metres, with its mask (none: 0)."""
        inst = (
            np.zeros(depth.shape, np.int64)
            if self.masks is None
            else self.masks.read(self.mask_key(i), depth.shape)
        )
        classes = None if self.masks is None else self.masks.frame_classes(self.mask_key(i))
        if classes is not None:
            classes = {k: v for k, v in classes.items() if v not in VMAP_BACKGROUND_CLASS_NAMES}
        return Frame(
            color.astype(np.float32) / 255.0,
            depth,
            inst,
            self.K.copy(),
            self.poses[i].copy(),
            classes,
        )

    def depth_frame(self, i: int):
        self._check(i)
        return self._depth(i), self.K.copy(), self.poses[i].copy()


class Reposed(SequenceReader):
    """A sequence with other poses: frames ``keep`` of ``seq`` at ``poses`` (one per kept
    frame); everything else is ``seq``'s."""

    def __init__(self, seq, keep, poses, source: dict):
        self.seq, self.keep = seq, [int(k) for k in keep]
        self.poses = np.asarray(poses, np.float64).reshape(-1, 4, 4)
        self.pose_source = source
        self.notes = list(getattr(seq, "notes", []))
        self._index = {seq.number(k): j for j, k in enumerate(self.keep)}

    def __getattr__(self, name):  # has_labels, root, ...: the sequence's
        if name in ("seq", "keep"):
            raise AttributeError(name)
        return getattr(self.seq, name)

    @property
    def K(self):
        return self.seq.K

    @K.setter
    def K(self, value):
        self.seq.K = value

    @property
    def K_source(self):
        return self.seq.K_source

    @K_source.setter
    def K_source(self, value):
        self.seq.K_source = value

    def __getitem__(self, i: int):
        self._check(i)
        return replace(self.seq[self.keep[i]], T_world_cam=self.poses[i].copy())

    def depth_frame(self, i: int):
        self._check(i)
        d, K, _ = self.seq.depth_frame(self.keep[i])
        return d, K, self.poses[i].copy()

    def depth_path(self, i: int) -> Path:
        return self.seq.depth_path(self.keep[i])

    def camera(self) -> dict:
        return self.seq.camera()

    def number(self, i: int) -> int:
        self._check(i)
        return self.seq.number(self.keep[i])

    def index_of(self, number: int) -> int | None:
        return self._index.get(number)

    def stamp(self, i: int) -> float:
        self._check(i)
        return self.seq.stamp(self.keep[i])


def with_pose_file(seq, path: Path) -> Reposed:
    """``seq`` with the poses of ``path`` (:func:`read_pose_file`): a TUM trajectory is
    interpolated at each frame's stamp (frames outside its span dropped, counted in a note); a
    4×4-per-line file gives frame i the i-th pose."""
    path = Path(path)
    stamps, T = read_pose_file(path)
    n = len(seq)
    src = {"source": "file", "path": str(path.resolve())}
    if stamps is None:
        if len(T) < n:
            raise InputError(path, f"{len(T)} poses for {n} frames")
        return Reposed(seq, range(n), T[:n], {**src, "format": "4x4 per frame"})
    at = np.array([seq.stamp(i) for i in range(n)])
    keep, poses = interpolate_poses(stamps, T, at)
    if not keep.any():
        raise InputError(
            path,
            f"its stamps ({stamps[0]:.6f} to {stamps[-1]:.6f} s) cover none of the "
            f"{n} frames ({at.min():.6f} to {at.max():.6f} s)",
        )
    out = Reposed(seq, np.flatnonzero(keep), poses, {**src, "format": "tum"})
    if not keep.all():
        out.notes.append(
            f"{int((~keep).sum())} of {n} frames lie outside {path.name}'s time span: left out"
        )
    return out
