"""A recorded RGB-D sequence as a library source: ingest splits it per instance.

A sequence folder (vMAP's Replica layout or a ScanNet export, read by :mod:`online.sequences`
exactly as ``priorlib-map`` reads it: same ``layout``, ``intrinsics``, ScanNet depth filter and
``erode``) becomes one raw record per instance id, ``WORKDIR/ingest/<id>.npz``
(``obj_<instance:04d>``). The sequence is read twice:

1. **the object's body** (issue 25: the clean stage's outlier removal for sequence objects):
   every frame's mask pixels with depth are back-projected and put on a voxel grid of side
   s = r / 4; voxels whose centres lie within r of each other are connected (r =
   ``outlier_distance``, or 4 pixel footprints z / fx where the object's pixels lie sparser), and the largest connected piece (most voxels: most surface) is the
   object's body — as the clean stage keeps a mesh's largest piece and every piece within
   ``outlier_distance`` of it. Mask pixels whose point falls in another piece (a scene's stray
   faces, a far mis-segmented blob) are outliers: mask 0 in the record. The body's box B is its
   voxels' box.
2. **the crops**: every frame f in which the instance has at least ``min_pixels`` body pixels
   with depth (the mapper's observation rule), cut to R_f = [x0, x1] × [y0, y1] (inclusive):
   the image rectangle of B grown by ``context`` of its half extent on each side (plus 5 cm),
   joined with the body pixels' rectangle. Every pixel of R_f keeps its measured depth, off
   the mask too: the fit's mask-0 rays are empty only in front of what the pixel saw (the
   ``to_depth`` rule), never behind an occluder; a pixel whose ray crosses the fit's box lies
   in R_f (the fit's box is the body's points with a smaller margin).

=============  ==========  =======  ================================================
array          shape       dtype    meaning
=============  ==========  =======  ================================================
``frames``     (N,)        int64    frame numbers in the sequence (reader order)
``K``          (N, 3, 3)   float64  the frame's full-image intrinsics
``T_world_cam``(N, 4, 4)   float64  camera-to-world, the sequence's world frame
``rects``      (N, 4)      int64    x0, y0, x1, y1 of R_f
``n_pixels``   (N,)        int64    body pixels with depth
``offsets``    (N + 1,)    int64    frame f's pixels are ``[offsets[f], offsets[f+1])``
``color``      (P, 3)      uint8    colour inside R_f, 0 outside the mask
``depth``      (P,)        float32  z-depth (m) inside R_f, every pixel's (0: none measured)
``mask``       (P,)        bool     the instance's body pixels inside R_f (outliers: 0)
``hw``         (2,)        int64    full image height, width
=============  ==========  =======  ================================================

The object's ingest digest is the SHA-256 of these arrays, so editing one frame changes the
digest (and refits) only the objects whose pixels, depth around them, mask or pose in that frame
changed (the colour of other pixels is not stored). The pixels of other ids are mask-0 pixels
for the fit: with ``fit.free_space: to_depth`` (the fit stage's default) empty from the box
entry to their depth + 5 cm, as vMAP's occluder rule online. With ``erode``, the depth of a
mask-0 pixel is the one measured before the erosion (the erosion drops a band of another
object's depth, which would otherwise read as no depth: empty along the whole box).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from online.camera import K_from_intrinsics, backproject_depth, box_image_rect
from online.configs import check_bounds
from online.errors import InputError
from online.sequences import LAYOUTS, detect_layout, erode_object_depth
from online.sequences import open_sequence as _open_sequence
from online.sequences.recording import RecordingOptions
from online.shapes import shape_matches
from online.views import to_uint8
from pipeline.engine.stage import ObjectInfo
from pipeline.sources.base import IngestedObject


@dataclass
class SequenceIngestConfig:
    """How a sequence source is read (the options of ``priorlib-map``)."""

    layout: str = "auto"
    """``auto`` (ScanNet when ``intrinsic/intrinsic_depth.txt`` exists, else vMAP Replica),
    ``replica`` or ``scannet``."""
    intrinsics: list[float] | None = None
    """fx, fy, cx, cy of a Replica-layout sequence (default: its ``camera.json``, else
    Replica's 600 600 599.5 339.5)."""
    erode: int = 0
    """Drop object depths within this many pixels of another id (the paper's mask erosion for
    real sequences; 0 = off), as ``priorlib-map --erode``."""
    ignore_ids: list[int] = field(default_factory=lambda: [0])
    """Instance ids that are not objects (0: none / background)."""
    min_pixels: int = 100
    """Mask pixels with depth an instance needs in a frame for the frame to be in its track
    (the mapper's observation rule, paper: 100)."""
    filter_depth: bool = True
    """ScanNet: the paper's per-object depth outlier filter (as ``priorlib-map``)."""
    outlier_distance: float = 0.05
    """Metres: mask pixels whose points lie farther than this from the object's body are
    outliers (the clean stage's ``outlier_distance``, module docstring); 0 keeps every pixel."""
    context: float = 0.5
    """Each crop covers the image of the object's box grown by this share of its half extent
    (+ 5 cm) on each side, every pixel with its depth (module docstring)."""
    associate: bool = False
    """The masks are a segmenter's, numbered anew in each frame: each frame goes through
    ``priorlib-map --associate``'s association (:mod:`online.mapping.associate`) first, so an
    object has one id over the recording; its spurious tracks (seen in fewer than
    ``min_frames`` frames) are dropped, with the reason, and a track folded into another
    gives its frames to that one (said in the manifest)."""
    segment: str | None = None
    """``"geometric"``: no masks; each frame's objects from its depth, as ``priorlib-map
    --segment geometric`` (:mod:`online.mapping.segment`), then associated."""
    recording: RecordingOptions = field(default_factory=RecordingOptions)
    """A TUM folder's or a bag's reading (``--masks``, ``--poses``, ``--odometry``, ``--max-dt``,
    ``--depth-scale``, the topics, ``--world-frame``), as ``priorlib-map`` takes them."""

    def __post_init__(self) -> None:
        if self.layout not in ("auto", *LAYOUTS):
            raise ValueError(
                f"sequence.layout must be one of {['auto', *LAYOUTS]}, got {self.layout!r}"
            )
        if self.intrinsics is not None:
            k = [float(v) for v in self.intrinsics]
            if len(k) != 4 or not np.isfinite(k).all() or k[0] <= 0 or k[1] <= 0:
                raise ValueError(
                    f"sequence.intrinsics must be fx fy cx cy (finite, fx, fy > 0), "
                    f"got {self.intrinsics}"
                )
        check_bounds("sequence", self, erode=(0, 1000), min_pixels=(1, 1 << 26))
        if self.segment not in (None, "geometric"):
            raise ValueError(f"sequence.segment must be geometric or null, got {self.segment!r}")
        for name, hi in (("outlier_distance", 10.0), ("context", 10.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= hi:
                raise ValueError(f"sequence.{name} must be in [0, {hi:g}], got {v!r}")
        if self.erode < 0 or self.min_pixels < 1:
            raise ValueError(
                f"sequence.erode must be >= 0 and min_pixels >= 1, got "
                f"{self.erode}, {self.min_pixels}"
            )


def is_sequence(src: Path, cfg: SequenceIngestConfig) -> bool:
    """A sequence folder: one in a layout :mod:`online.sequences` recognises (vMAP Replica's
    ``traj_w_c.txt``, ScanNet's ``intrinsic/intrinsic_depth.txt``, ...), or any folder when
    ``layout`` names one."""
    return cfg.layout != "auto" or detect_layout(Path(src)) is not None


def open_sequence(src: Path, cfg: SequenceIngestConfig):
    """The reader of :mod:`online.sequences` for ``src``, opened as ``priorlib-map`` opens it."""
    K = None if cfg.intrinsics is None else K_from_intrinsics(*(float(v) for v in cfg.intrinsics))
    return _open_sequence(
        src, cfg.layout, K=K, filter_depth=cfg.filter_depth, options=cfg.recording, say=False
    )


def source_files(src: Path, rec: RecordingOptions | None = None) -> list[Path]:
    """Every file of the sequence (a folder's, or a bag file), its ``--masks`` folder's and its
    ``--poses`` file (whose content the ingest cache is keyed on)."""
    src = Path(src)
    files = [src] if src.is_file() else [p for p in sorted(src.rglob("*")) if p.is_file()]
    if rec is not None and rec.masks is not None and Path(rec.masks).is_dir():
        files += [p for p in sorted(Path(rec.masks).rglob("*")) if p.is_file()]
    if rec is not None and rec.poses is not None and Path(rec.poses).is_file():
        files.append(Path(rec.poses))
    return files


CONTEXT_PAD = 0.05
"""Metres added on each side of the grown box of a crop (``SequenceIngestConfig.context``)."""


class Body:
    """An object's body on a voxel grid (module docstring, step 1): ``keys`` (M, 3) int64
    voxel indices (unique) of side ``s``; ``contains(points)`` tests points against it, and
    ``box`` is its voxels' box. ``footprint``: the metres one pixel spans on the object (the
    median of z / fx); where 4 footprints exceed ``distance`` they are the connection radius
    (and the voxels coarser), so that a far object's neighbouring pixels stay connected. With
    ``distance`` 0 every point is in (no outlier removal)."""

    def __init__(self, keys: np.ndarray, s: float, distance: float, footprint: float = 0.0):
        self.all = distance <= 0
        # sparse points (far or low-resolution views): neighbours lie a few pixels' footprint
        # apart, so the connection radius is at least 4 footprints, the voxels a quarter of it
        self.radius = max(float(distance), 4.0 * float(footprint))
        m = max(1, int(np.floor(self.radius / 4.0 / s))) if not self.all else 1
        keys = np.unique(np.floor_divide(keys, m), axis=0) if m > 1 else keys
        self.s = float(s) * m
        if not self.all and len(keys) > 1:
            keys = body_voxels(keys, self.s, self.radius)
        self.lo = keys.min(0)
        self.dims = keys.max(0) - self.lo + 1
        self.codes = np.sort(self._code(keys))
        self.box = (self.lo * self.s, (self.lo + self.dims) * self.s)
        self.n_voxels = int(len(keys))

    def _code(self, k: np.ndarray) -> np.ndarray:
        k = k - self.lo
        return (k[:, 0] * self.dims[1] + k[:, 1]) * self.dims[2] + k[:, 2]

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: the points' voxels are the body's."""
        if self.all:
            return np.ones(len(points), bool)
        k = np.floor(np.asarray(points) / self.s).astype(np.int64)
        out = np.zeros(len(k), bool)
        inside = ((k >= self.lo) & (k < self.lo + self.dims)).all(1)
        codes = self._code(k[inside])
        i = np.minimum(np.searchsorted(self.codes, codes), len(self.codes) - 1)
        out[inside] = self.codes[i] == codes
        return out

    def grown_box(self, context: float) -> tuple[np.ndarray, np.ndarray]:
        """The box grown by ``context`` of its half extent + :data:`CONTEXT_PAD` per side."""
        lo, hi = self.box
        c, h = (lo + hi) / 2.0, (hi - lo) / 2.0
        h = h * (1.0 + context) + CONTEXT_PAD
        return c - h, c + h


def body_voxels(keys: np.ndarray, s: float, distance: float) -> np.ndarray:
    """The largest piece of voxels ``keys`` (M, 3) int64 of side ``s``: voxels are connected
    when their centres lie within ``distance``; the piece with the most voxels is kept (the
    clean stage's rule on a mesh's pieces, :func:`pipeline.stages.clean.remove_outliers`:
    everything within ``distance`` of the kept body is connected to it). Returns (M', 3)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = len(keys)
    pairs = cKDTree((keys + 0.5) * s).query_pairs(distance, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs), np.int8), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    return keys[label == np.argmax(np.bincount(label))]


def voxel_size(cfg: SequenceIngestConfig) -> float:
    """Side of the body's voxels: ``outlier_distance`` / 4 (1 cm without outlier removal)."""
    return cfg.outlier_distance / 4.0 if cfg.outlier_distance > 0 else 0.01


def frame_voxels(frame, depth, iid: int, s: float) -> np.ndarray:
    """Unique voxel indices (M, 3) of instance ``iid``'s pixels with depth in a frame."""
    m = (frame.instances == iid) & (depth > 0)
    pts = backproject_depth(np.where(m, depth, 0.0), frame.K, frame.T_world_cam)
    return np.unique(np.floor(pts / s).astype(np.int64), axis=0)


def split_frame(
    frame, bodies: dict, min_pixels: int, context: float, measured=None
) -> Iterator[tuple[int, dict]]:
    """One frame's instances (module docstring, step 2): ``(instance id, crop)`` for each id of
    ``bodies`` (id → :class:`Body`) with at least ``min_pixels`` body pixels with depth; crop =
    rect (x0, y0, x1, y1), colour (h, w, 3) uint8 (zero off the body's mask), depth (h, w) —
    the object's depth on its mask, every other pixel's measured depth (``measured``, the depth
    before any erosion; default the frame's) — and the body mask (h, w) of R_f.
    ``frame.depth`` is the object depth (after erosion)."""

    inst, depth = frame.instances, frame.depth
    measured = depth if measured is None else measured
    H, W = depth.shape
    present = set(np.unique(inst).tolist())
    for iid, body in bodies.items():
        if iid not in present:
            continue
        m = inst == iid
        md = m & (depth > 0)
        ys, xs = np.nonzero(md)
        pts = backproject_depth(np.where(md, depth, 0.0), frame.K, frame.T_world_cam)
        inl = body.contains(pts)
        n = int(inl.sum())
        if n < min_pixels:
            continue
        body_mask = m.copy()
        body_mask[ys[~inl], xs[~inl]] = False
        lo, hi = body.grown_box(context)
        x0, y0, x1, y1 = box_image_rect(lo, hi, frame.K, frame.T_world_cam, W, H)
        x0, y0 = min(x0, int(xs[inl].min())), min(y0, int(ys[inl].min()))
        x1, y1 = max(x1, int(xs[inl].max())), max(y1, int(ys[inl].max()))
        mc = body_mask[y0 : y1 + 1, x0 : x1 + 1]
        color = to_uint8(frame.color[y0 : y1 + 1, x0 : x1 + 1]) * mc[..., None]
        d = np.where(
            mc, depth[y0 : y1 + 1, x0 : x1 + 1], measured[y0 : y1 + 1, x0 : x1 + 1]
        ).astype(np.float32)
        yield (
            int(iid),
            {"rect": (x0, y0, x1, y1), "color": color, "depth": d, "mask": mc, "n_pixels": n},
        )


def _labelling(sc: SequenceIngestConfig, ignore: tuple):
    """The :class:`~online.mapping.labelling.Labelling` of ``sc.segment`` / ``sc.associate``,
    set as ``priorlib-map``'s flags set them
    (:func:`online.mapping.associate.association_configs`), without mask strips."""
    from online.mapping.associate import association_configs
    from online.mapping.labelling import Labelling

    seg_cfg, assoc_cfg = association_configs(sc.segment is not None, sc.associate, ignore)
    return Labelling(seg_cfg, assoc_cfg, ignore, strips=False)


def read_sequence(src: Path, cfg):
    """Split a sequence per instance (module docstring: the body pass, then the crops).
    Yields (IngestedObject, arrays); an instance seen with depth but never with ``min_pixels``
    pixels comes as dropped (arrays None), its best frame in the reason.

    ``cfg``: the :class:`pipeline.sources.ingest.IngestConfig` (its ``sequence`` section is used)."""

    sc: SequenceIngestConfig = cfg.sequence
    seq = open_sequence(src, sc)
    ignore = tuple(sorted({0, *sc.ignore_ids}))
    s = voxel_size(sc)
    voxels: dict[int, list[np.ndarray]] = {}
    footprints: dict[int, list[float]] = {}
    best: dict[int, tuple[int, int]] = {}  # instance → (most pixels with depth, its frame)
    hw = None

    tracks = {}  # the last pass's associator (its dropped tracks)
    merged: dict[int, int] = {}  # after pass 1: folded track → the track it was folded into

    def frames():
        labels = _labelling(sc, ignore)  # anew each pass: the same ids each time
        tracks["assoc"] = labels.assoc
        for i in range(len(seq)):
            f = labels(i, seq[i])
            if merged:  # pass 2: a folded track's frames, before its fold too, are its keeper's
                inst = f.instances.copy()
                for gone, keep in merged.items():
                    inst[f.instances == gone] = keep
                f.instances = inst
            measured = f.depth
            if sc.erode:
                f.depth = erode_object_depth(f.depth, f.instances, sc.erode, ignore)
            yield i, f, measured

    for i, f, _ in frames():  # pass 1: every instance's voxels → its body
        if hw is None:
            hw = f.depth.shape
        elif not shape_matches(f.depth.shape, hw):
            raise InputError(
                src,
                f"frame {i} is {f.depth.shape[::-1]} pixels, frame 0 "
                f"{hw[::-1]}: all frames must have one size",
            )
        ids, counts = np.unique(f.instances[f.depth > 0], return_counts=True)
        frame_id = getattr(seq, "ids", range(len(seq)))[i]
        for iid, n in zip(ids.tolist(), counts.tolist()):
            if iid in ignore:
                continue
            if n > best.get(iid, (0, 0))[0]:
                best[iid] = (n, frame_id)
            if n >= sc.min_pixels:
                voxels.setdefault(iid, []).append(frame_voxels(f, f.depth, iid, s))
                z = f.depth[(f.instances == iid) & (f.depth > 0)]
                footprints.setdefault(iid, []).append(float(np.median(z)) / float(f.K[0, 0]))
    gone = tracks["assoc"].dropped() if tracks["assoc"] is not None else {}
    if tracks["assoc"] is not None:
        merged.update(tracks["assoc"].aliases())
    for iid in gone:  # spurious tracks are no objects; folded ones are their keeper's
        v, fp = voxels.pop(iid, []), footprints.pop(iid, [])
        if iid in merged and merged[iid] not in gone:
            voxels.setdefault(merged[iid], []).extend(v)
            footprints.setdefault(merged[iid], []).extend(fp)
    bodies = {
        iid: Body(
            np.unique(np.concatenate(v), axis=0),
            s,
            sc.outlier_distance,
            float(np.median(footprints[iid])),
        )
        for iid, v in sorted(voxels.items())
    }
    per: dict[int, dict[str, list]] = {}
    for i, f, measured in frames():  # pass 2: the crops
        frame_id = getattr(seq, "ids", range(len(seq)))[i]
        for iid, c in split_frame(f, bodies, sc.min_pixels, sc.context, measured):
            o = per.setdefault(
                iid, {k: [] for k in ("frames", "K", "T", "rect", "n", "color", "depth", "mask")}
            )
            o["frames"].append(frame_id)
            o["K"].append(f.K)
            o["T"].append(f.T_world_cam)
            o["rect"].append(c["rect"])
            o["n"].append(c["n_pixels"])
            o["color"].append(c["color"].reshape(-1, 3))
            o["depth"].append(c["depth"].reshape(-1))
            o["mask"].append(c["mask"].reshape(-1))
    if not per:
        raise InputError(
            src,
            f"no instance (ids other than {list(ignore)}) has >= "
            f"{sc.min_pixels} pixels with depth in any of its {len(seq)} frames",
        )
    for iid in sorted(per):
        o = per[iid]
        sizes = np.array([len(m) for m in o["mask"]], np.int64)
        arrays = {
            "frames": np.asarray(o["frames"], np.int64),
            "K": np.asarray(o["K"], np.float64),
            "T_world_cam": np.asarray(o["T"], np.float64),
            "rects": np.asarray(o["rect"], np.int64),
            "n_pixels": np.asarray(o["n"], np.int64),
            "offsets": np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
            "color": np.concatenate(o["color"]).astype(np.uint8),
            "depth": np.concatenate(o["depth"]).astype(np.float32),
            "mask": np.concatenate(o["mask"]).astype(bool),
            "hw": np.asarray(hw, np.int64),
        }
        yield IngestedObject(_info(src, iid, len(arrays["frames"])), True), arrays
    for iid, why in sorted(gone.items()):
        yield IngestedObject(_info(src, iid, 0), False, f"--associate: {why}"), None
    for iid in sorted(set(best) - set(per) - set(gone)):
        n, frame_id = best[iid]
        reason = (
            f"too small: never {sc.min_pixels} pixels with depth "
            f"(at most {n}, frame {frame_id}; ingest.sequence.min_pixels)"
            if n < sc.min_pixels
            else f"too small: never {sc.min_pixels} pixels with depth on its body (the "
            f"largest piece; the rest are outliers, ingest.sequence.outlier_distance)"
        )
        yield IngestedObject(_info(src, iid, 0), False, reason), None


def _info(src: Path, iid: int, n_frames: int) -> ObjectInfo:
    """The library object of instance ``iid`` of sequence ``src``."""
    return ObjectInfo(
        id=f"obj_{iid:04d}",
        class_name="unknown",
        source=f"{src}#{iid}",
        instance_id=iid,
        extra={"kind": "sequence", "frames": int(n_frames)},
    )


SEQUENCE_ARRAYS = (
    "frames",
    "K",
    "T_world_cam",
    "rects",
    "n_pixels",
    "offsets",
    "color",
    "depth",
    "mask",
    "hw",
)
"""Names of the arrays of a sequence object's raw record, in digest order."""


def load_track(path: str | Path) -> dict:
    """The arrays of one ingested sequence object (module docstring)."""
    try:
        with np.load(path) as z:
            return {k: z[k] for k in SEQUENCE_ARRAYS}
    except (OSError, KeyError, ValueError) as exc:
        raise InputError(
            path, f"not an ingested sequence object ({exc}); run the build again"
        ) from exc


def frame_crop(
    track: dict, j: int
) -> tuple[tuple[int, int, int, int], np.ndarray, np.ndarray, np.ndarray]:
    """Frame j of a track: (rect, colour (h, w, 3) uint8, depth (h, w), mask (h, w))."""
    x0, y0, x1, y1 = (int(v) for v in track["rects"][j])
    h, w = y1 - y0 + 1, x1 - x0 + 1
    a, b = int(track["offsets"][j]), int(track["offsets"][j + 1])
    return (
        (x0, y0, x1, y1),
        track["color"][a:b].reshape(h, w, 3),
        track["depth"][a:b].reshape(h, w),
        track["mask"][a:b].reshape(h, w),
    )
