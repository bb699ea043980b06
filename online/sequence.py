"""Posed RGB-D sequences with instance masks on disk: vMAP's Replica layout, ScanNet exports.

Layout (vMAP's Replica sequences; ``docs/mapper.md``)::

    rgb/rgb_{i}.png                          colour, uint8
    depth/depth_{i}.png                      uint16 millimetres (/ 1000 → metres; > 8 m invalid)
    semantic_instance/semantic_instance_{i}.png   uint16 instance ids
    semantic_class/semantic_class_{i}.png    uint8 class ids (optional)
    traj_w_c.txt                             one row-major 4×4 camera-to-world per line (OpenCV)
    camera.json                              {"K": 3×3} (priorlib's addition, optional)

Camera: ``K`` if given, else ``camera.json`` if present, else Replica's 1200×680, fx = fy = 600,
cx = 599.5, cy = 339.5 (vMAP keeps it in its config, not with the data). The images must fit
the camera (InputError naming the image otherwise): 1200×680 for Replica's default, and the
principal point inside the image for any K, so a sequence of other images without its camera
is refused rather than mapped or culled with the wrong one. As
vMAP, instances of background classes (:data:`VMAP_BACKGROUND_CLASS_IDS`) become id 0.
:func:`write_vmap_replica` writes the same layout (tests, synthetic data).
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from online.atomic import atomic_dir
from online.errors import InputError

__all__ = ["VMAP_BACKGROUND_CLASS_IDS", "VMAP_BACKGROUND_CLASS_NAMES",
           "VMAP_SCANNET_BACKGROUND_LABELS", "REPLICA_K", "Frame", "VmapReplicaSequence",
           "write_vmap_replica", "ScanNetSequence", "filter_object_depth", "erode_object_depth"]  # fmt: skip

VMAP_BACKGROUND_CLASS_IDS = (5, 12, 30, 31, 40, 60, 92, 93, 95, 97, 98, 79)
"""Replica class ids vMAP treats as background (walls, floor, ceiling, ...)."""

VMAP_BACKGROUND_CLASS_NAMES = ("beam", "blinds", "curtain", "ceiling", "floor", "pillar", "vent",
                               "wall", "wall-plug", "window", "rug", "switch")  # fmt: skip
"""The names of :data:`VMAP_BACKGROUND_CLASS_IDS` in Replica's class table (vMAP's comment in
its ``dataset.py``), to find them in a scene whose class numbering differs."""

VMAP_SCANNET_BACKGROUND_LABELS = (0, 1, 3, 16, 21, 41, 128, 161, 232)
"""ScanNet ``label-filt`` ids vMAP sends to the background (its ``dataset.py``, ids of
scannetv2-labels.combined.tsv): 0 unannotated, 1 wall, 3 floor, 16 window, 21 curtain, 41
ceiling, 128 shower walls, 161 doorframe, 232 light switch."""

REPLICA_K = np.array([[600.0, 0.0, 599.5], [0.0, 600.0, 339.5], [0.0, 0.0, 1.0]])
"""Intrinsics of Replica's sequences (1200×680)."""

MAX_DEPTH = 8.0
"""Depths beyond this (metres) are invalid (vMAP)."""


@dataclass
class Frame:
    """One posed RGB-D frame with instance ids (conventions of :mod:`online.camera`)."""

    color: np.ndarray
    """(H, W, 3) float32 in [0, 1]."""
    depth: np.ndarray
    """(H, W) float32 z-depth in metres, 0 where invalid."""
    instances: np.ndarray
    """(H, W) int64 instance ids, 0 = none / background."""
    K: np.ndarray
    """(3, 3) float64."""
    T_world_cam: np.ndarray
    """(4, 4) float64 camera-to-world."""

    def astuple(self):
        """(color, depth, instances, K, T_world_cam): the arguments of ``ObjectMapper.add_frame``."""
        return self.color, self.depth, self.instances, self.K, self.T_world_cam


class _Sequence:
    """What both readers share: ``self.poses`` (one per frame), ``len``, iteration, the index
    check (subclasses give ``__getitem__`` and ``depth_frame``)."""

    poses: list | np.ndarray

    def __len__(self) -> int:
        return len(self.poses)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    K: np.ndarray
    K_source: str = ""
    """Where ``K`` came from: "--intrinsics", "camera.json", "replica-default", a file path."""
    _fitted: tuple[int, int] | None = None

    def _check(self, i: int) -> None:
        if not 0 <= i < len(self):
            raise IndexError(f"frame {i} of a sequence of {len(self)}")

    def number(self, i: int) -> int:
        """The file number of frame ``i`` (``rgb_{n}.png``, ScanNet's ``{n}.png``): ``i`` here."""
        self._check(i)
        return i

    def numbers(self) -> list[int]:
        """File numbers of all frames, in order."""
        return [self.number(i) for i in range(len(self))]

    def index_of(self, number: int) -> int | None:
        """The frame index of file number ``number``, or None when the sequence has no such
        frame."""
        return number if 0 <= number < len(self) else None

    def camera(self) -> dict:
        """``{"K": 3×3, "width", "height", "source"}``: the camera and the size of the images it
        must fit (those of the first frame's depth image, checked against K)."""
        path = self.depth_path(0)
        W, H = _image_size(path)
        self._fit_camera(path, (H, W))
        return {"K": self.K.tolist(), "width": W, "height": H, "source": self.K_source}

    def depth_path(self, i: int) -> Path:  # pragma: no cover - interface
        raise NotImplementedError

    def _fit_camera(self, path: Path, shape: tuple[int, int]) -> None:
        """InputError naming ``path`` when images of ``shape`` (H, W) cannot be this camera's:
        Replica's default camera (no K given, no camera.json) is 1200×680; any other K must
        have its principal point inside the image, 0 < cx < W and 0 < cy < H."""
        if self._fitted == shape:
            return
        H, W = shape
        cx, cy = float(self.K[0, 2]), float(self.K[1, 2])
        if self.K_source == "replica-default" and (W, H) != (1200, 680):
            raise InputError(path, f"images are {W}×{H}, but the sequence gives no camera "
                             "(no camera.json) and Replica's default is 1200×680: give the "
                             "camera with --intrinsics FX FY CX CY")  # fmt: skip
        if not (0 < cx < W and 0 < cy < H):
            raise InputError(path, f"images are {W}×{H}, but the camera ({self.K_source}) has "
                             f"its principal point at ({cx:g}, {cy:g}), outside them: these "
                             "intrinsics are not these images' (--intrinsics FX FY CX CY)")  # fmt: skip
        self._fitted = shape


class VmapReplicaSequence(_Sequence):
    """A sequence in vMAP's Replica layout (module docstring): ``len(seq)``, ``seq[i]``, iteration.

    As lenient as vMAP's reader: the frame count is the number of ``depth/depth_{i}.png`` files
    (rows of ``traj_w_c.txt`` beyond it are fine, fewer are an error), and the trajectory may
    hold one 4×4 matrix per line (16 numbers) or per 4 lines (4 numbers each).

    Background classes: ``background_class_ids`` if given; else, when ``info_semantic.json``
    (Replica's class table, ``classes[]`` with ``id`` and ``name``) lies in the folder, the ids
    whose name is one of :data:`VMAP_BACKGROUND_CLASS_NAMES` (a scene numbering its classes
    otherwise keeps its objects); else Replica's ids :data:`VMAP_BACKGROUND_CLASS_IDS`.

    Args: root folder; K (3, 3) intrinsics (Replica's by default); background_class_ids;
    max_depth (metres).
    """

    def __init__(self, root: str | Path, K: np.ndarray | None = None,
                 background_class_ids=None, max_depth: float = MAX_DEPTH):  # fmt: skip
        self.root = Path(root)
        traj = self.root / "traj_w_c.txt"
        if not traj.is_file():
            from online.niceslam import is_niceslam_replica, no_masks_error

            if is_niceslam_replica(self.root):  # depth at 6553.5 per metre, not millimetres
                raise no_masks_error(self.root)
            raise InputError(traj, "not found: not a vMAP Replica sequence")
        poses = read_trajectory(traj)
        n = len(list((self.root / "depth").glob("depth_*.png")))
        if n == 0:
            raise InputError(self.root / "depth", "no depth_<i>.png frames")
        if n > len(poses):
            raise InputError(traj, f"{len(poses)} poses for {n} frames in depth/")
        self.poses = poses[:n]
        self.K = REPLICA_K.copy() if K is None else np.asarray(K, np.float64)
        self.K_source = "replica-default" if K is None else "--intrinsics"
        if self.K.shape != (3, 3):
            raise ValueError(f"K must be (3, 3), got {self.K.shape}")
        cam = self.root / "camera.json"
        if K is None and cam.is_file():
            try:
                self.K = np.asarray(json.loads(cam.read_text())["K"], np.float64).reshape(3, 3)
            except (ValueError, KeyError, TypeError) as exc:
                raise InputError(cam, f"needs a 3×3 'K' ({exc})") from exc
            _check_intrinsics(cam, self.K)
            self.K_source = "camera.json"
        if background_class_ids is None:
            background_class_ids = background_classes_by_name(self.root / "info_semantic.json")
        self.background = set(int(c) for c in background_class_ids)
        self.max_depth = max_depth

    def __getitem__(self, i: int) -> Frame:
        self._check(i)
        color = _read(self.root / "rgb" / f"rgb_{i}.png", (np.uint8,), 3)
        depth = _read(self.root / "depth" / f"depth_{i}.png", (np.uint16, np.int32), 2)
        inst_path = self.root / "semantic_instance" / f"semantic_instance_{i}.png"
        inst = _read(inst_path, (np.uint16, np.uint8, np.int32), 2).astype(np.int64)
        if not color.shape[:2] == depth.shape == inst.shape:
            odd = (f"depth/depth_{i}.png" if color.shape[:2] == inst.shape else
                   f"rgb/rgb_{i}.png" if depth.shape == inst.shape else str(inst_path))  # fmt: skip
            raise InputError(self.root / odd, f"frame {i}: image sizes differ: colour "
                             f"{color.shape[:2]}, depth {depth.shape}, instances {inst.shape}")  # fmt: skip
        self._fit_camera(self.depth_path(i), depth.shape)
        cls_path = self.root / "semantic_class" / f"semantic_class_{i}.png"
        if self.background and cls_path.is_file():
            cls = _read(cls_path, (np.uint8, np.uint16, np.int32), 2)
            inst[np.isin(cls, list(self.background))] = 0
        return Frame(color.astype(np.float32) / 255.0, self._metres(depth), inst, self.K.copy(),
                     self.poses[i].copy())  # fmt: skip

    def depth_frame(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(depth (H, W) metres, K, T_world_cam) of frame i, reading only its depth image (for
        culling, :mod:`online.evaluate`)."""
        self._check(i)
        depth = _read(self.depth_path(i), (np.uint16, np.int32), 2)
        self._fit_camera(self.depth_path(i), depth.shape)
        return self._metres(depth), self.K.copy(), self.poses[i].copy()

    def depth_path(self, i: int) -> Path:
        return self.root / "depth" / f"depth_{i}.png"

    def _metres(self, depth: np.ndarray) -> np.ndarray:
        d = depth.astype(np.float32) / 1000.0
        d[(d > self.max_depth) | ~np.isfinite(d)] = 0.0
        return d


def _image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image file, from its header."""
    from PIL import Image, UnidentifiedImageError

    if not path.is_file():
        raise InputError(path, "not found")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(path) as im:
                return im.size
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as exc:
        raise InputError(path, f"refused: a decompression bomb ({exc})") from exc
    except (UnidentifiedImageError, OSError) as exc:
        raise InputError(path, f"not a readable image ({exc})") from exc


def read_trajectory(path: Path) -> np.ndarray:
    """(N, 4, 4) camera-to-world poses of a trajectory file: one row-major 4×4 per line (16
    numbers) or per 4 lines (4 numbers each, N = lines / 4); InputError naming the file."""
    import warnings

    try:
        with warnings.catch_warnings():  # numpy warns on an empty file: an error here
            warnings.simplefilter("ignore", UserWarning)
            rows = np.loadtxt(path, ndmin=2)
    except ValueError as exc:
        raise InputError(path, f"not a list of 4×4 matrices ({exc})") from exc
    if rows.size == 0:
        raise InputError(path, "holds no poses")
    if rows.shape[1] == 4 and len(rows) % 4 == 0:
        rows = rows.reshape(-1, 16)
    if rows.shape[1] != 16:
        raise InputError(path, "each line must hold 16 numbers (a 4×4 matrix) or 4 (a row of "
                         f"one; lines a multiple of 4), got {rows.shape[1]} × {len(rows)} lines")  # fmt: skip
    bad = np.flatnonzero(~np.isfinite(rows).all(1))
    if len(bad):
        raise InputError(path, f"pose {bad[0]} holds a non-finite number")
    return rows.reshape(-1, 4, 4)


def background_classes_by_name(info: Path) -> tuple[int, ...]:
    """The class ids of a Replica class table (``info_semantic.json``: ``classes[]`` with
    ``id``, ``name``) whose names are vMAP's background classes
    (:data:`VMAP_BACKGROUND_CLASS_NAMES`); Replica's ids when the file is absent."""
    if not info.is_file():
        return VMAP_BACKGROUND_CLASS_IDS
    try:
        classes = json.loads(info.read_text())["classes"]
        table = {int(c["id"]): str(c["name"]).strip().lower() for c in classes}
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError(info, f"needs 'classes' with 'id' and 'name' ({exc})") from exc
    return tuple(sorted(i for i, n in table.items() if n in VMAP_BACKGROUND_CLASS_NAMES))


def _read(path: Path, dtypes, ndim: int) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    if not path.is_file():
        raise InputError(path, "not found")
    try:
        with warnings.catch_warnings():  # PIL only warns up to 2× its limit: refuse those too
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(path) as im:
                a = np.asarray(im)
    except (
        Image.DecompressionBombError,
        Image.DecompressionBombWarning,
    ) as exc:  # more pixels than PIL's limit: never decoded
        raise InputError(path, f"refused: a decompression bomb ({exc})") from exc
    except (UnidentifiedImageError, OSError) as exc:
        raise InputError(path, f"not a readable image ({exc})") from exc
    if ndim == 3 and a.ndim == 3 and a.shape[2] == 4:
        a = a[..., :3]
    if a.ndim != ndim or a.dtype not in dtypes:
        raise InputError(path, f"expected a {ndim}-D image of {[np.dtype(d).name for d in dtypes]}, "
                         f"got shape {a.shape}, {a.dtype}")  # fmt: skip
    return a


def write_vmap_replica(root: str | Path, frames, classes=None, class_table=None) -> None:
    """Write frames ((color (H, W, 3) in [0, 1], depth (H, W) metres, instances (H, W), K (3, 3),
    T_world_cam (4, 4)) tuples or :class:`Frame`) in vMAP's Replica layout, atomically (a
    temporary folder renamed into place), with the first frame's K in ``camera.json``.
    ``classes``: optional per-frame (H, W) class-id images; ``class_table``: optional
    ``[{"id", "name"}, ...]`` written as ``info_semantic.json`` (background classes by name).
    Depth is stored in millimetres (uint16, so ≤ 65.535 m). A frame of other shapes is a
    ValueError naming it."""
    from PIL import Image

    with atomic_dir(root, "traj_w_c.txt") as tmp:
        for d in ("rgb", "depth", "semantic_instance", "semantic_class"):
            (tmp / d).mkdir()
        poses, K0 = [], None
        for i, f in enumerate(frames):
            color, depth, inst, K, T = f.astuple() if isinstance(f, Frame) else f
            _check_frame_shapes(i, color, depth, inst, K, T)
            K0 = np.asarray(K, np.float64) if K0 is None else K0
            rgb = np.clip(np.round(np.asarray(color) * 255), 0, 255).astype(np.uint8)
            Image.fromarray(rgb).save(tmp / "rgb" / f"rgb_{i}.png")
            mm = np.clip(np.round(np.asarray(depth) * 1000), 0, 65535).astype(np.uint16)
            Image.fromarray(mm).save(tmp / "depth" / f"depth_{i}.png")
            Image.fromarray(np.asarray(inst).astype(np.uint16)).save(
                tmp / "semantic_instance" / f"semantic_instance_{i}.png")  # fmt: skip
            if classes is not None:
                Image.fromarray(np.asarray(classes[i]).astype(np.uint8)).save(
                    tmp / "semantic_class" / f"semantic_class_{i}.png")  # fmt: skip
            poses.append(np.asarray(T, np.float64).reshape(-1))
        np.savetxt(tmp / "traj_w_c.txt", np.array(poses), fmt="%.9g")
        if K0 is not None:
            (tmp / "camera.json").write_text(json.dumps({"K": K0.tolist()}))
        if class_table is not None:
            table = [{"id": int(c["id"]), "name": str(c["name"])} for c in class_table]
            (tmp / "info_semantic.json").write_text(json.dumps({"classes": table}))


def _check_intrinsics(path: Path, K: np.ndarray) -> None:
    """InputError naming ``path`` unless K is finite with fx, fy > 0."""
    if not (np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0):
        raise InputError(path, f"intrinsics must be finite with fx, fy > 0, got {K.tolist()}")


def _check_frame_shapes(i: int, color, depth, inst, K, T) -> None:
    H, W = np.shape(depth) if np.ndim(depth) == 2 else (-1, -1)
    if (np.shape(color) != (H, W, 3) or np.shape(inst) != (H, W) or np.shape(K) != (3, 3)
            or np.shape(T) != (4, 4)):  # fmt: skip
        raise ValueError(f"frame {i}: need color (H, W, 3), depth (H, W), instances (H, W), K "
                         f"(3, 3), T (4, 4); got {np.shape(color)}, {np.shape(depth)}, "
                         f"{np.shape(inst)}, {np.shape(K)}, {np.shape(T)}")  # fmt: skip


def filter_object_depth(depth: np.ndarray, instances: np.ndarray, alpha: float = 1.5,
                        bins: int = 15, depth_range: tuple[float, float] = (0.0, 6.0),
                        min_share: float = 0.05, ignore_ids=(0,)) -> np.ndarray:  # fmt: skip
    """The paper's depth outlier removal for real sequences (ScanNet, §3.3), per object k:

    1. drop depths outside [m_k − α s_k, m_k + α s_k] (mean, std of the mask's depths; α = 1.5);
    2. histogram the mask's depths in ``bins`` (15) bins over ``depth_range`` ([0, 6] m) and keep
       only bins holding at least ``min_share`` (5 %) of them.

    Both statistics are taken over the object's valid (> 0) depths before filtering. Dropped
    depths become 0 (invalid). Args: depth (H, W) metres; instances (H, W). Returns a copy.
    """
    depth = np.asarray(depth, np.float32)
    instances = np.asarray(instances)
    if depth.shape != instances.shape or depth.ndim != 2:
        raise ValueError(f"depth and instances must be the same (H, W), got {depth.shape}, "
                         f"{instances.shape}")  # fmt: skip
    out = depth.copy()
    lo, hi = depth_range
    for iid in np.unique(instances):
        if iid in ignore_ids:
            continue
        sel = (instances == iid) & (depth > 0)
        d = depth[sel]
        if len(d) == 0:
            continue
        m, s = float(d.mean()), float(d.std())
        keep = (d >= m - alpha * s) & (d <= m + alpha * s)
        counts, edges = np.histogram(d, bins=bins, range=(lo, hi))
        b = np.clip(np.searchsorted(edges, d, side="right") - 1, 0, bins - 1)
        keep &= (counts[b] >= min_share * len(d)) & (d >= lo) & (d <= hi)
        vals = out[sel]
        vals[~keep] = 0.0
        out[sel] = vals
    return out


def erode_object_depth(depth: np.ndarray, instances: np.ndarray, pixels: int,
                       ignore_ids=(0,)) -> np.ndarray:  # fmt: skip
    """The paper's mask erosion for real sequences (§3.3, "erode object masks by few pixels"):
    depths of object pixels within ``pixels`` (Chebyshev distance) of a pixel of another id are
    dropped (set to 0). Ids and ignored pixels are kept, so the dropped band is neither object
    surface nor empty space for the mapper (as any depth hole in a mask). A pixel is in the
    band when the (2·pixels + 1)² window around it holds more than one id (image borders do not
    count). Args: depth (H, W) metres; instances (H, W). Returns a copy."""
    from scipy import ndimage

    depth = np.asarray(depth, np.float32)
    instances = np.asarray(instances)
    if depth.shape != instances.shape or depth.ndim != 2:
        raise ValueError(f"depth and instances must be the same (H, W), got {depth.shape}, "
                         f"{instances.shape}")  # fmt: skip
    if pixels < 0:
        raise ValueError(f"pixels must be >= 0, got {pixels}")
    out = depth.copy()
    if pixels == 0:
        return out
    size = 2 * pixels + 1
    lo = ndimage.minimum_filter(instances, size=size, mode="nearest")
    hi = ndimage.maximum_filter(instances, size=size, mode="nearest")
    band = (lo != hi) & ~np.isin(instances, list(ignore_ids))
    out[band] = 0.0
    return out


class ScanNetSequence(_Sequence):
    """A ScanNet scan exported by its SensReader (``color/{i}.jpg``, ``depth/{i}.png`` uint16 mm,
    ``pose/{i}.txt`` 4×4 camera-to-world, ``intrinsic/intrinsic_depth.txt``,
    ``instance-filt/{i}.png`` instance ids, optional ``label-filt/{i}.png`` label ids), read as
    vMAP reads it:

    * at the depth camera's resolution: colour resized (bilinear), instances and labels
      (nearest) to the depth image, K the depth intrinsics;
    * ``edge`` pixels (vMAP: 10) cropped from each side (invalid values on the colour image's
      border), K's principal point shifted by ``edge``;
    * depths beyond ``max_depth`` (vMAP and the paper: 6 m) invalid;
    * with ``label-filt/``, pixels whose label is one of ``background_labels``
      (:data:`VMAP_SCANNET_BACKGROUND_LABELS`: walls, floor, ceiling, ...) become id 0; without
      it only ``ignore_ids`` of the mapper keep them out (:attr:`has_labels` says which);
    * instance ids are ``instance-filt``'s: the scan's aggregation ``objectId + 1``, what
      ``priorlib evaluate`` uses (vMAP adds one more: its id k is this reader's k − 1).

    Frames whose pose is not finite (ScanNet marks lost tracking with −inf) are left out. With
    ``filter_depth`` (default, as the paper on ScanNet) :func:`filter_object_depth` cleans each
    frame's depth (after the background labels).
    """

    def __init__(self, root: str | Path, filter_depth: bool = True, edge: int = 10,
                 max_depth: float = 6.0,
                 background_labels=VMAP_SCANNET_BACKGROUND_LABELS):  # fmt: skip
        self.root = Path(root)
        kpath = self.root / "intrinsic" / "intrinsic_depth.txt"
        if not kpath.is_file():
            raise InputError(kpath, "not found: not an exported ScanNet scan")
        try:
            K4 = np.loadtxt(kpath).reshape(4, 4)
        except ValueError as exc:
            raise InputError(kpath, f"not a 4×4 matrix ({exc})") from exc
        if edge < 0:
            raise ValueError(f"edge must be >= 0, got {edge}")
        self.edge, self.max_depth = int(edge), float(max_depth)
        self.K = K4[:3, :3].copy()
        self.K_source = str(kpath)
        _check_intrinsics(kpath, self.K)
        self.K[0, 2] -= self.edge
        self.K[1, 2] -= self.edge
        self.has_labels = (self.root / "label-filt").is_dir()
        self.background_labels = tuple(int(v) for v in background_labels)
        names = list((self.root / "pose").glob("*.txt"))
        odd = [p for p in names if not p.stem.isdigit()]
        if odd:
            raise InputError(odd[0], "not a frame's pose: names are <frame number>.txt")
        if not names:
            raise InputError(self.root / "pose", "no pose files (<frame number>.txt)")
        names.sort(key=lambda p: int(p.stem))
        self.ids, self.poses = [], []
        for p in names:
            try:
                T = np.loadtxt(p).reshape(4, 4)
            except ValueError as exc:
                raise InputError(p, f"not a 4×4 matrix ({exc})") from exc
            if np.isfinite(T).all():
                self.ids.append(int(p.stem))
                self.poses.append(T)
        if not self.poses:
            raise InputError(self.root / "pose", f"none of its {len(names)} poses is finite "
                             "(ScanNet marks lost tracking with -inf)")  # fmt: skip
        self.filter_depth = filter_depth

    def _depth(self, n: int) -> np.ndarray:
        """Frame n's depth in metres, cropped and capped."""
        path = self.root / "depth" / f"{n}.png"
        depth = _read(path, (np.uint16, np.int32), 2)
        e = self.edge
        if min(depth.shape) <= 2 * e:
            raise InputError(path, f"{depth.shape} is too small for the {e}-pixel edge crop")
        d = depth[e : depth.shape[0] - e, e : depth.shape[1] - e].astype(np.float32) / 1000.0
        d[(d > self.max_depth) | ~np.isfinite(d)] = 0.0
        self._fit_camera(path, d.shape)  # K is shifted by the crop: it fits the cropped image
        return d

    def camera(self) -> dict:
        """As :meth:`_Sequence.camera`, for the images after the edge crop."""
        path = self.depth_path(0)
        W, H = _image_size(path)
        H, W = H - 2 * self.edge, W - 2 * self.edge
        if min(H, W) <= 0:
            raise InputError(path, f"too small for the {self.edge}-pixel edge crop")
        self._fit_camera(path, (H, W))
        return {"K": self.K.tolist(), "width": W, "height": H, "source": self.K_source}

    def _resized(self, path: Path, dtypes, ndim: int, H: int, W: int, bilinear: bool):
        """An image at the depth resolution (H, W), cropped by the edge."""
        from PIL import Image

        a = _read(path, dtypes, ndim)
        if a.shape[:2] != (H, W):
            mode = Image.Resampling.BILINEAR if bilinear else Image.Resampling.NEAREST
            a = np.asarray(Image.fromarray(a).resize((W, H), mode))
        e = self.edge
        return a[e : H - e, e : W - e]

    def __getitem__(self, i: int) -> Frame:
        self._check(i)
        n = self.ids[i]
        d = self._depth(n)
        H, W = d.shape[0] + 2 * self.edge, d.shape[1] + 2 * self.edge
        color = self._resized(self.root / "color" / f"{n}.jpg", (np.uint8,), 3, H, W, True)
        ints = (np.uint8, np.uint16, np.int32)
        inst = self._resized(self.root / "instance-filt" / f"{n}.png", ints, 2, H, W, False)
        inst = inst.astype(np.int64)
        if self.has_labels:
            lab = self._resized(self.root / "label-filt" / f"{n}.png", ints, 2, H, W, False)
            inst[np.isin(lab, self.background_labels)] = 0
        if self.filter_depth:
            d = filter_object_depth(d, inst)
        return Frame(color.astype(np.float32) / 255.0, d, inst, self.K.copy(),
                     self.poses[i].copy())  # fmt: skip

    def depth_frame(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(depth (H, W) metres, K, T_world_cam) of frame i (filtered as :meth:`__getitem__`;
        the colour image is not read)."""
        self._check(i)
        if self.filter_depth:
            f = self[i]
            return f.depth, f.K, f.T_world_cam
        return self._depth(self.ids[i]), self.K.copy(), self.poses[i].copy()

    def depth_path(self, i: int) -> Path:
        return self.root / "depth" / f"{self.ids[i]}.png"

    def number(self, i: int) -> int:
        """The file number of frame ``i`` (frames with a non-finite pose are left out)."""
        self._check(i)
        return self.ids[i]

    def index_of(self, number: int) -> int | None:
        """The frame index of file number ``number``, or None (no such frame, or its pose is
        not finite)."""
        if not hasattr(self, "_index"):
            self._index = {n: i for i, n in enumerate(self.ids)}
        return self._index.get(number)
