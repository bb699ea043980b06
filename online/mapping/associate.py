"""Persistent object ids from a segmenter's per-frame masks (``priorlib-map --associate``).

A segmenter (Mask R-CNN, SAM, Detic ...) numbers its masks anew in every frame, misses some,
adds spurious blobs and gets the borders a pixel wrong. The mapper needs one id per object over
the whole run, as a ground-truth instance image gives it. :class:`Associator` turns the first
into the second, online, frame by frame, before the mapper sees the frame:

1. each mask's pixels with depth become world points (the frame's pose), then cells of a
   ``voxel`` grid;
2. every mask is scored against every track: the share of the mask's cells the track has seen
   (a partial view of an object scores high, a neighbour scores low); with per-frame classes
   (:attr:`online.sequences.Frame.classes`, a segmenter's ``<stem>.json``) a mask never matches
   a track of another class (a track's class: the one most of its masks had);
3. a mask whose cells lie at least ``split`` in each of two or more tracks that were seen in
   one frame as masks of their own (so two objects: a segmenter's one mask over touching
   objects) is split by them: each of its pixels goes to the track holding its cell, the
   pixels in none are left out (0) for this frame — neither track takes the other's surface,
   and they are not folded into one for it (tracks never seen together may be one object seen
   piece by piece: those are matched and folded as below);
   the other masks and the tracks are matched one to one (Hungarian,
   ``scipy.optimize.linear_sum_assignment``) where the share is at least ``min_score``; a mask
   left over joins the track holding at least ``inside`` of its cells (a second piece of one
   object), else starts a new track;
4. a track takes the cells of its masks; two tracks whose smaller cell set lies ``merge`` or
   more inside the other are one object: the younger is folded into the older — its masks,
   this frame's too, get the older id, and :meth:`Associator.take_merges` tells the caller,
   which merges the two objects' maps (``ObjectMapper.merge``, ``ObjectTSDF.merge``);
5. a track is *confirmed* once seen in ``min_frames`` frames (:meth:`Associator.confirmed`:
   priors are tried for confirmed tracks only); at the end a track seen in fewer (a spurious
   blob) is dropped from the map and a folded one is said merged (:meth:`Associator.dropped`,
   with the reason).

Before all this, the frame's large planes are taken off the masks (``planes``) and the masks
are fitted to the depth edges within ``refine`` pixels
(:func:`online.mapping.segment.refine_masks`). Masks with fewer than ``min_pixels`` pixels with depth are left unlabelled (id 0). The frame's
own id 0 is "no object"; ``ignore_ids`` pass through unchanged (e.g. a segmenter's "stuff").
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from online.camera import backproject_depth
from online.ids import object_name
from online.sequences.frame import Frame


@dataclass
class AssociateConfig:
    """How per-frame masks become tracks (module docstring)."""

    voxel: float = 0.02
    """Edge of the cells (metres) that a track's seen surface is kept in."""
    min_score: float = 0.3
    """A mask is a track's when at least this share of its cells is in the track (0..1)."""
    min_frames: int = 3
    """A track seen in fewer frames is dropped at the end (spurious blobs)."""
    min_pixels: int = 100
    """Masks with fewer pixels with depth are left out (id 0)."""
    inside: float = 0.7
    """A mask left over by the one-to-one match joins the track holding this share of its
    cells (a segmenter's second piece of the same object) instead of starting a track."""
    merge: float = 0.5
    """Two tracks are one object when the smaller's cells lie this much inside the other."""
    split: float = 0.25
    """A mask with at least this share of its cells in each of two or more tracks is split
    between them by cell (module docstring); 1: never split."""
    max_points: int = 20000
    """Pixels of a mask back-projected at most (evenly subsampled; cost bound)."""
    refine: int = 2
    """Masks are fitted to depth edges first, within this many pixels
    (:func:`online.mapping.segment.refine_masks`; 0: the masks as given)."""
    jump: float = 0.06
    """A depth step of more than this × depth is an edge (for ``refine``)."""
    planes: bool = True
    """Take the frame's large planes (floor, walls, table tops:
    :func:`online.mapping.segment.plane_pixels`) off the masks first: a border a segmenter bled
    onto the surface an object stands on has no depth edge to stop it (False: keep them)."""
    plane_margin: float = 0.005
    """With ``planes``: a mask's pixels within this distance (metres) of a plane are taken
    off (the plane found by RANSAC at 1 cm, refitted to its inliers): an object's lowest
    ``plane_margin`` goes with the floor it stands on."""
    ignore_ids: tuple = ()
    """Ids of the masks that pass through unchanged (not objects)."""

    def __post_init__(self) -> None:
        if not self.voxel > 0:
            raise ValueError(f"associate.voxel must be > 0, got {self.voxel}")
        for name in ("min_score", "merge", "inside", "split"):
            v = getattr(self, name)
            if not 0.0 < v <= 1.0:
                raise ValueError(f"associate.{name} must be in (0, 1], got {v}")
        if not 0 < self.plane_margin <= 0.1:
            raise ValueError(f"associate.plane_margin must be in (0, 0.1], got {self.plane_margin}")
        for name in ("min_frames", "min_pixels", "max_points"):
            if getattr(self, name) < 1:
                raise ValueError(f"associate.{name} must be >= 1, got {getattr(self, name)}")
        self.ignore_ids = tuple(int(i) for i in self.ignore_ids if int(i) != 0)  # 0: none


@dataclass
class _Track:
    cells: np.ndarray  # (M,) int64, sorted unique cell keys
    frames: list = field(default_factory=list)
    segments: list = field(default_factory=list)  # (frame, the segment's id in that frame)
    into: int | None = None  # the track it was folded into
    classes: dict = field(default_factory=dict)  # class name → segments of it (per-frame classes)

    @property
    def label(self) -> str | None:
        """The class most of its segments had (None: no class given)."""
        return max(self.classes, key=self.classes.get) if self.classes else None


def point_keys(points: np.ndarray, voxel: float) -> np.ndarray:
    """(N,) int64 key of the ``voxel`` cell holding each of ``points`` (N, 3) metres (21 bits
    per axis: ±10 km at 1 cm)."""
    ijk = np.floor(np.asarray(points, np.float64) / voxel).astype(np.int64) + (1 << 20)
    ijk = np.clip(ijk, 0, (1 << 21) - 1)
    return (ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2]


def cell_keys(points: np.ndarray, voxel: float) -> np.ndarray:
    """Sorted unique keys of the cells holding ``points`` (:func:`point_keys`)."""
    return np.unique(point_keys(points, voxel))


class Associator:
    """Relabels frames' masks with persistent track ids (module docstring); call it on each
    frame in order."""

    def __init__(self, cfg: AssociateConfig | None = None) -> None:
        self.cfg = cfg or AssociateConfig()
        self.tracks: dict[int, _Track] = {}
        self._next = 1
        self.n_frames = 0
        self.n_masks = 0
        self.small = 0
        self.n_split = 0  # masks split between tracks
        self._merges: list[tuple[int, int]] = []  # (kept, folded) since the last take_merges

    def _alias(self, tid: int) -> int:
        while self.tracks[tid].into is not None:
            tid = self.tracks[tid].into
        return tid

    def _mask_cells(self, frame: Frame, m: np.ndarray) -> np.ndarray | None:
        depth = np.where(m, frame.depth, 0.0).astype(np.float32)
        n = int((depth > 0).sum())
        if n < self.cfg.min_pixels:
            return None
        pts = backproject_depth(depth, frame.K, frame.T_world_cam)
        if len(pts) > self.cfg.max_points:
            pts = pts[:: int(np.ceil(len(pts) / self.cfg.max_points))]
        return cell_keys(pts, self.cfg.voxel)

    def __call__(self, frame: Frame) -> Frame:
        """The frame with its masks' ids replaced by track ids (0 for masks left out)."""
        from scipy.optimize import linear_sum_assignment

        inst = np.asarray(frame.instances)
        if self.cfg.refine > 0 or self.cfg.planes:
            from online.mapping.segment import SegmentConfig, plane_pixels, refine_masks

            keep = np.isin(inst, self.cfg.ignore_ids)
            blocked = None
            if self.cfg.planes and (inst > 0).any():
                blocked = plane_pixels(
                    np.asarray(frame.depth), frame.K, SegmentConfig(), inst, self.cfg.plane_margin
                )
            masks = np.where(keep, 0, inst)
            masks = refine_masks(masks, frame.depth, self.cfg.refine, self.cfg.jump, blocked)
            inst = np.where(keep, inst, masks)
        out = np.zeros(inst.shape, np.int64)
        ids = [int(i) for i in np.unique(inst) if i != 0]
        masks, cells, seg_ids = [], [], []
        named = frame.classes or {}
        for i in ids:
            m = inst == i
            if i in self.cfg.ignore_ids:
                out[m] = i
                continue
            self.n_masks += 1
            c = self._mask_cells(frame, m)
            if c is None:
                self.small += 1
                continue
            masks.append(m)
            cells.append(c)
            seg_ids.append(i)
        live = [t for t, tr in self.tracks.items() if tr.into is None]
        score = np.zeros((len(cells), len(live)))
        for a, c in enumerate(cells):
            for b, t in enumerate(live):
                label = self.tracks[t].label
                if label is not None and named.get(seg_ids[a], label) != label:
                    continue  # another class: never the same object
                score[a, b] = np.isin(c, self.tracks[t].cells, assume_unique=True).mean()
        owner = [None] * len(cells)
        for a in range(len(cells)):  # one mask over two tracked objects: split by their cells
            over = [live[b] for b in np.argsort(-score[a]) if score[a, b] >= self.cfg.split]
            if len(over) >= 2 and self._apart(over):
                self._split(frame, masks[a], seg_ids[a], over, out)
                score[a] = -1.0  # out of the one-to-one match
                owner[a] = -1
        if score.size:
            rows, cols = linear_sum_assignment(-score)
            for a, b in zip(rows, cols):
                if score[a, b] >= self.cfg.min_score:
                    owner[a] = live[b]
        for a in range(len(cells)):  # a second piece of a track's object (over-segmented)
            if owner[a] is None and score.shape[1] and score[a].max() >= self.cfg.inside:
                owner[a] = live[int(score[a].argmax())]
        for a, (m, c) in enumerate(zip(masks, cells)):
            t = owner[a]
            if t == -1:  # split above
                continue
            if t is None:
                t = self._next
                self._next += 1
                self.tracks[t] = _Track(cells=c)
            else:
                tr = self.tracks[t]
                tr.cells = np.union1d(tr.cells, c)
            self.tracks[t].frames.append(self.n_frames)
            self.tracks[t].segments.append((self.n_frames, seg_ids[a]))
            if seg_ids[a] in named:
                cl = self.tracks[t].classes
                cl[named[seg_ids[a]]] = cl.get(named[seg_ids[a]], 0) + 1
            out[m] = t
        folds = len(self._merges)
        for t in sorted({o for o in owner if o is not None and o != -1}):
            self._fold(t)
        if len(self._merges) > folds:  # this frame's masks of a folded track are the older's
            ids = np.unique(out)
            alias = {int(t): self._alias(int(t)) for t in ids if int(t) in self.tracks}
            for t, a in alias.items():
                if a != t:
                    out[out == t] = a
        self.n_frames += 1
        labels = {int(t): self.tracks[t].label for t in np.unique(out) if t in self.tracks}
        labels = {t: n for t, n in labels.items() if n is not None}
        return replace(frame, instances=out, classes=labels or None)

    def _apart(self, tracks: list) -> bool:
        """Whether two of ``tracks`` were seen in one frame as masks of their own (then they are
        two objects; tracks never seen together may be one object seen piece by piece)."""
        seen = [set(self.tracks[t].frames) for t in tracks]
        return any(seen[i] & seen[j] for i in range(len(seen)) for j in range(i + 1, len(seen)))

    def _split(self, frame: Frame, m: np.ndarray, seg_id: int, tracks: list, out: np.ndarray):
        """Mask ``m`` (segment ``seg_id``) split between ``tracks`` (best share first): each
        pixel with depth to the first of them holding its cell, into ``out``; the rest 0."""
        depth = np.where(m, frame.depth, 0.0).astype(np.float32)
        ys, xs = np.nonzero(depth > 0)
        pts = backproject_depth(depth, frame.K, frame.T_world_cam)
        keys = point_keys(pts, self.cfg.voxel)
        free = np.ones(len(keys), bool)
        for t in tracks:
            tr = self.tracks[t]
            mine = free & np.isin(keys, tr.cells)
            if not mine.any():
                continue
            out[ys[mine], xs[mine]] = t
            free &= ~mine
            tr.frames.append(self.n_frames)
            tr.segments.append((self.n_frames, seg_id))
        self.n_split += 1

    def _fold(self, t: int) -> None:
        """Fold track ``t`` and any live track that is mostly the same surface into the older."""
        tr = self.tracks[t]
        for o, other in list(self.tracks.items()):
            if o == t or other.into is not None or tr.into is not None:
                continue
            if None not in (tr.label, other.label) and tr.label != other.label:
                continue  # two classes are two objects, however they overlap
            small, big = (tr, other) if len(tr.cells) <= len(other.cells) else (other, tr)
            share = np.isin(small.cells, big.cells, assume_unique=True).mean()
            if share >= self.cfg.merge:
                keep, gone = (o, t) if o < t else (t, o)
                k, g = self.tracks[keep], self.tracks[gone]
                k.cells = np.union1d(k.cells, g.cells)
                k.frames = sorted(set(k.frames) | set(g.frames))
                k.segments = sorted(k.segments + g.segments)
                for name, n in g.classes.items():
                    k.classes[name] = k.classes.get(name, 0) + n
                g.into = keep
                self._merges.append((keep, gone))
                tr = self.tracks[keep] if keep == t else tr
                if gone == t:
                    return

    def take_merges(self) -> list[tuple[int, int]]:
        """The (kept, folded) track pairs since the last call, in the order they were folded:
        the caller merges the folded track's map into the kept one's."""
        out, self._merges = self._merges, []
        return out

    def confirmed(self, t: int) -> bool:
        """Whether track ``t`` is a live track seen in at least ``min_frames`` frames."""
        tr = self.tracks.get(t)
        return tr is not None and tr.into is None and len(set(tr.frames)) >= self.cfg.min_frames

    def aliases(self) -> dict[int, int]:
        """Folded track id → the live track it was folded into."""
        return {t: self._alias(t) for t, tr in self.tracks.items() if tr.into is not None}

    def dropped(self) -> dict[int, str]:
        """Track id → why it is not an object of the map on its own (merged into another, or
        seen in too few frames)."""
        out = {}
        for t, tr in self.tracks.items():
            if tr.into is not None:
                out[t] = f"merged into {object_name(self._alias(t))} (the same surface)"
            elif len(set(tr.frames)) < self.cfg.min_frames:
                n = len(set(tr.frames))
                out[t] = (
                    f"seen in {n} frame{'s' * (n != 1)} < associate.min_frames {self.cfg.min_frames}"
                )
        return out

    def summary(self, frame_numbers=None) -> dict:
        """report.json's ``association``: frames, masks, masks too small, tracks, kept and
        dropped (why), folds, per kept track the (frame, segment id) pairs it took
        (``frame_numbers``: the frames' file numbers, default their order) and, with per-frame
        classes, its class (the one most of its segments had)."""
        drop = self.dropped()
        num = (lambda k: k) if frame_numbers is None else (lambda k: int(frame_numbers[k]))
        return {
            "frames": self.n_frames,
            "masks": self.n_masks,
            "masks_too_small": self.small,
            "masks_split": self.n_split,
            "tracks": len(self.tracks),
            "kept": sorted(t for t in self.tracks if t not in drop),
            "dropped": {str(t): why for t, why in sorted(drop.items())},
            "folded": {str(t): tr.into for t, tr in sorted(self.tracks.items()) if tr.into},
            "segments": {
                object_name(t): [[num(f), int(i)] for f, i in tr.segments]
                for t, tr in sorted(self.tracks.items())
                if t not in drop
            },
            "classes": {
                object_name(t): tr.label
                for t, tr in sorted(self.tracks.items())
                if t not in drop and tr.label is not None
            },
        }


def association_configs(segment: bool, associate: bool, ignore_ids=()):
    """(SegmentConfig or None, AssociateConfig or None) of ``--segment geometric`` /
    ``--associate``, for ``priorlib-map`` and ``priorlib build REC`` alike. Masks from the
    geometric segmenter already follow the depth edges and leave the planes out: they are
    associated as they are (no ``planes``, no ``refine``)."""
    if segment:
        from online.mapping.segment import SegmentConfig

        cfg = AssociateConfig(ignore_ids=tuple(ignore_ids), planes=False, refine=0)
        return SegmentConfig(), cfg
    if associate:
        return None, AssociateConfig(ignore_ids=tuple(ignore_ids))
    return None, None
