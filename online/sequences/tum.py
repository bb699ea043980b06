"""TUM RGB-D folders (the benchmark's documented file formats), with instance masks from
``--masks``.

Layout (a TUM RGB-D sequence as downloaded)::

    rgb.txt          # comment lines, then "timestamp filename" (rgb/<stamp>.png, 8-bit RGB)
    depth.txt        # the same for depth/<stamp>.png (16-bit, 5000 per metre, 0 = no data)
    groundtruth.txt  # "timestamp tx ty tz qx qy qz qw": the colour camera's optical centre in
                     # the world (motion capture), on its own clock and rate (optional with
                     # --poses)

Colour and depth are paired as TUM's ``associate.py`` pairs them (closest stamps first, within
``max_dt``, 0.02 s; each image used once); unpaired images are counted in a note. The ground
truth is interpolated at each colour stamp (position linear, rotation slerped between the two
samples around it); frames outside its time span are left out and counted. Frame numbers are
the pairs' order (0, 1, ...); a frame's mask is ``MASKS/<colour file's stem>.png``.

Camera: ``--intrinsics`` if given, else TUM's calibration of the folder's sensor when its name
says ``freiburg1``, ``freiburg2`` or ``freiburg3`` (:data:`TUM_CAMERAS`). TUM's fr1 and fr2
colour cameras are distorted (TUM gives the coefficients); their images, and the depth
registered to them by the OpenNI driver, are used as given, not undistorted (said in a note);
fr3's images are undistorted already.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from online.errors import InputError
from online.sequences.base import check_intrinsics, read_image
from online.sequences.frame import Frame
from online.sequences.layouts import Layout, register
from online.sequences.recording import (
    RecordingOptions,
    RecordingReader,
    associate,
    check_increasing,
    interpolate_poses,
    read_tum_trajectory,
)

__all__ = ["TUM_CAMERAS", "TUM_DEPTH_SCALE", "TumSequence", "read_file_list"]

TUM_DEPTH_SCALE = 5000.0
"""Depth PNG units per metre (TUM: 5000 = 1 m)."""

TUM_CAMERAS = {
    "freiburg1": ((517.3, 516.5, 318.6, 255.3), (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),
    "freiburg2": ((520.9, 521.0, 325.1, 249.7), (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)),
    "freiburg3": ((535.4, 539.2, 320.1, 247.6), (0.0, 0.0, 0.0, 0.0, 0.0)),
}
"""TUM's calibration of its colour cameras (fx fy cx cy; distortion d0..d4), from the
dataset's "Intrinsic Camera Calibration of the Kinect" page."""


def read_file_list(path: Path) -> tuple[np.ndarray, list[str]]:
    """(stamps, file names) of ``rgb.txt`` / ``depth.txt``: comment lines (``#``), then
    ``timestamp filename`` per line; InputError naming the file and line, or when the stamps
    do not increase."""
    if not path.is_file():
        raise InputError(path, "not found: not a TUM RGB-D folder")
    stamps, names = [], []
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"not readable ({exc})") from exc
    for n, line in enumerate(lines, 1):
        parts = line.replace(",", " ").split()
        if not parts or parts[0].startswith("#"):
            continue
        try:
            t = float(parts[0])
        except ValueError as exc:
            raise InputError(path, f"line {n}: not 'timestamp filename' ({exc})") from exc
        if len(parts) < 2 or not np.isfinite(t):
            raise InputError(path, f"line {n}: not 'timestamp filename'")
        stamps.append(t)
        names.append(parts[1])
    if not names:
        raise InputError(path, "lists no images")
    stamps = np.array(stamps)
    check_increasing(stamps, path)
    return stamps, names


def tum_camera(root: Path) -> tuple[str, np.ndarray, tuple] | None:
    """(sensor, K, distortion) of the TUM sensor the folder's name says, or None."""
    m = re.search(r"freiburg([123])", Path(root).resolve().name)
    if m is None:
        return None
    name = f"freiburg{m.group(1)}"
    (fx, fy, cx, cy), dist = TUM_CAMERAS[name]
    return name, np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), dist


class TumSequence(RecordingReader):
    """A TUM RGB-D folder (module docstring): ``len``, ``seq[i] -> Frame``, ``depth_frame``,
    ``stamp``. Args: root; K (3, 3) (default: the folder's TUM sensor); options (masks,
    ``max_dt``, ``depth_scale``; with ``poses`` set the ground truth is not read)."""

    def __init__(self, root, K=None, options: RecordingOptions | None = None):
        self.root = Path(root)
        opt = options or RecordingOptions()
        self.notes = []
        self.depth_scale = float(opt.depth_scale or TUM_DEPTH_SCALE)
        if K is not None:
            self.K, self.K_source = np.asarray(K, np.float64), "--intrinsics"
        else:
            cam = tum_camera(self.root)
            if cam is None:
                raise InputError(
                    self.root,
                    "the camera is unknown: the folder's name does not say freiburg1, "
                    "freiburg2 or freiburg3 (TUM's sensors): give --intrinsics FX FY CX CY",
                )
            name, self.K, dist = cam
            self.K_source = f"TUM {name}"
            if any(dist):
                self.notes.append(
                    f"TUM's {name} colour camera is distorted (d = {' '.join(map(str, dist))}): "
                    "its images and registered depth are used as given, not undistorted"
                )
        check_intrinsics(self.root, self.K)
        rgb_t, rgb_f = read_file_list(self.root / "rgb.txt")
        dep_t, dep_f = read_file_list(self.root / "depth.txt")
        pairs = associate(rgb_t, dep_t, opt.max_dt)
        if not pairs:
            raise InputError(
                self.root / "depth.txt",
                f"no depth image within {opt.max_dt:g} s of any colour image (colour "
                f"{rgb_t[0]:.6f} to {rgb_t[-1]:.6f} s, depth {dep_t[0]:.6f} to "
                f"{dep_t[-1]:.6f} s; --max-dt)",
            )
        if len(pairs) < max(len(rgb_t), len(dep_t)):
            self.notes.append(
                f"{len(rgb_t) - len(pairs)} of {len(rgb_t)} colour and {len(dep_t) - len(pairs)} "
                f"of {len(dep_t)} depth images have no partner within {opt.max_dt:g} s: left out"
            )
        stamps = np.array([rgb_t[i] for i, _ in pairs])
        self.rgb = [self.root / rgb_f[i] for i, _ in pairs]
        self.depth = [self.root / dep_f[j] for _, j in pairs]
        keep = np.ones(len(pairs), bool)
        if opt.poses is None and not opt.odometry:  # else replaced by open_sequence
            gt = self.root / "groundtruth.txt"
            if not gt.is_file():
                raise InputError(
                    gt,
                    "not found: the recording has no poses; give a trajectory with --poses "
                    "FILE (TUM format, e.g. ORB-SLAM's)",
                )
            keep, poses = interpolate_poses(*read_tum_trajectory(gt), stamps)
            if not keep.any():
                raise InputError(gt, "its time span covers none of the colour frames")
            if not keep.all():
                self.notes.append(
                    f"{int((~keep).sum())} of {len(keep)} frames lie outside "
                    "groundtruth.txt's time span: left out"
                )
            self.pose_source = {"source": "recording", "path": str(gt.resolve())}
        else:
            poses = np.tile(np.eye(4), (len(pairs), 1, 1))  # replaced by open_sequence
        self.ids = [int(k) for k in np.flatnonzero(keep)]
        self.stamps = stamps[keep]
        self.poses = poses
        self._open_masks(opt.masks)

    def mask_key(self, i: int) -> str:
        """A TUM frame's mask is named by its colour file's stem (its time stamp)."""
        return self.rgb[self.ids[i]].stem

    def _depth(self, i: int) -> np.ndarray:
        path = self.depth_path(i)
        raw = read_image(path, (np.uint16, np.int32, np.uint8), 2)
        self._fit_camera(path, raw.shape)
        return raw.astype(np.float32) / np.float32(self.depth_scale)

    def __getitem__(self, i: int) -> Frame:
        self._check(i)
        depth = self._depth(i)
        path = self.rgb[self.ids[i]]
        color = read_image(path, (np.uint8,), 3)
        if color.shape[:2] != depth.shape:
            raise InputError(path, f"colour {color.shape[:2]} and depth {depth.shape} sizes differ")
        return self._frame(i, color, depth)

    def depth_path(self, i: int) -> Path:
        return self.depth[self.ids[i]]

    def number(self, i: int) -> int:
        """Frame i's place among the paired frames (frames outside the ground truth left
        out)."""
        self._check(i)
        return self.ids[i]

    def index_of(self, number: int) -> int | None:
        if not hasattr(self, "_index"):
            self._index = {n: i for i, n in enumerate(self.ids)}
        return self._index.get(number)

    def stamp(self, i: int) -> float:
        self._check(i)
        return float(self.stamps[i])


def _open(path: Path, K=None, filter_depth=None, options=None) -> TumSequence:
    return TumSequence(path, K=K, options=options)


register(
    Layout(
        "tum",
        lambda p: (p / "rgb.txt").is_file() and (p / "depth.txt").is_file(),
        _open,
        priority=1,
        takes_options=True,
    )
)
