"""Object masks from depth alone (``priorlib-map --segment geometric``), for recordings with
no segmenter: what stands apart from the room's large planes is an object.

Per frame:

1. the pixels with depth become camera-frame points; the largest planes (floor, walls, table
   tops: Open3D's RANSAC ``segment_plane``, inliers within ``plane_dist``) are taken off while a
   plane holds at least ``plane_share`` of the points, at most ``max_planes`` of them;
2. the pixels left are split where depth jumps: 4-neighbours are one piece when their depths
   differ by less than ``jump`` × depth (``scipy.ndimage.label`` on the image; the pixel before
   a jump is left out, a one-pixel seam);
3. pieces with at least ``min_pixels`` pixels are masks (ids 1, 2, ... in this frame only);
   the seams and crumbs left join the nearest mask within ``fill`` pixels at their depth.

The masks' ids are per frame, as a segmenter's: :mod:`online.mapping.associate` gives them ids
over the run. A piece touching the image border is kept (objects are often cut by the view).
This is a stand-in for a learned segmenter, good for objects standing apart on planes (a
table, the floor); objects touching each other at the same depth come out as one.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from online.sequences.frame import Frame


@dataclass
class SegmentConfig:
    """How depth becomes per-frame object masks (module docstring)."""

    plane_dist: float = 0.01
    """A point within this distance (metres) of a plane is the plane's."""
    plane_share: float = 0.15
    """A plane is taken off while it holds at least this share of the frame's points."""
    max_planes: int = 4
    """Planes taken off per frame at most."""
    jump: float = 0.06
    """Neighbouring pixels whose depths differ by more than this × depth are cut apart."""
    min_pixels: int = 100
    """Pieces with fewer pixels are not masks."""
    fill: float = 3.0
    """Off-plane pixels in no piece (seams at jumps, small crumbs) join the nearest piece
    within this many pixels when their depth is its to within ``jump``."""
    seed: int = 0
    """RANSAC's seed (Open3D's own random engine)."""
    ransac_points: int = 4000
    """RANSAC fits each plane on about this many of the frame's points (evenly taken); its
    inliers are then all points within ``plane_dist``."""

    def __post_init__(self) -> None:
        if not self.plane_dist > 0 or not self.jump > 0:
            raise ValueError("segment.plane_dist and segment.jump must be > 0")
        if not 0 < self.plane_share <= 1:
            raise ValueError(f"segment.plane_share must be in (0, 1], got {self.plane_share}")
        if self.max_planes < 0 or self.min_pixels < 1 or self.ransac_points < 3:
            raise ValueError("segment.max_planes must be >= 0 and segment.min_pixels >= 1")


def plane_pixels(
    depth: np.ndarray,
    K: np.ndarray,
    cfg: SegmentConfig,
    masks: np.ndarray | None = None,
    within: float | None = None,
) -> np.ndarray:
    """(H, W) bool: the pixels on the frame's large planes (step 1). With ``masks`` (H, W)
    ids, a plane whose points lie mostly (> 50 %) in one mask is that object's face, not a
    surface it stands on, and is not returned (it is still taken off before the next plane
    is searched). ``within`` (metres, default ``cfg.plane_dist``): how close to a plane a
    returned pixel is — the plane refitted (least squares) to its RANSAC inliers first."""
    import open3d as o3d

    o3d.utility.random.seed(cfg.seed)
    ys, xs = np.nonzero(depth > 0)
    z = depth[ys, xs].astype(np.float64)
    pts = np.stack([(xs - K[0, 2]) * z / K[0, 0], (ys - K[1, 2]) * z / K[1, 1], z], axis=1)
    on = np.zeros(len(pts), bool)
    left = np.arange(len(pts))
    for _ in range(cfg.max_planes):
        if len(left) < max(3, cfg.min_pixels):
            break
        sub = left[:: max(1, len(left) // cfg.ransac_points)]  # RANSAC on a sample
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[sub]))
        plane, _ = pcd.segment_plane(cfg.plane_dist, 3, 200)
        a, b, c, d = plane  # unit normal (a, b, c): the inliers among all points left
        inl = np.flatnonzero(np.abs(pts[left] @ np.array([a, b, c]) + d) < cfg.plane_dist)
        if len(inl) < cfg.plane_share * len(pts):
            break
        face = False
        if masks is not None:
            ids = masks[ys[left[inl]], xs[left[inl]]]
            ids = ids[ids > 0]
            face = len(ids) > 0 and np.bincount(ids).max() > 0.5 * len(inl)
        if not face:
            take = inl
            if within is not None and within != cfg.plane_dist:
                q = pts[left[inl[:: max(1, len(inl) // cfg.ransac_points)]]]  # a sample
                c = q.mean(0)
                n = np.linalg.svd(q - c, full_matrices=False)[2][-1]  # least-squares normal
                take = np.flatnonzero(np.abs((pts[left] - c) @ n) < within)
            on[left[take]] = True
        left = np.delete(left, inl)
    out = np.zeros(depth.shape, bool)
    out[ys[on], xs[on]] = True
    return out


def segment_depth(depth: np.ndarray, K: np.ndarray, cfg: SegmentConfig | None = None):
    """(H, W) int64 per-frame object ids of ``depth`` (metres, 0 = none) with camera ``K``
    (module docstring), 0 = no object."""
    from scipy import ndimage

    cfg = cfg or SegmentConfig()
    depth = np.asarray(depth, np.float64)
    keep = (depth > 0) & ~plane_pixels(depth, K, cfg)
    # cut the image where depth jumps: a pixel is cut from its right / lower neighbour
    cut_x = np.abs(np.diff(depth, axis=1)) > cfg.jump * np.maximum(depth[:, 1:], depth[:, :-1])
    cut_y = np.abs(np.diff(depth, axis=0)) > cfg.jump * np.maximum(depth[1:], depth[:-1])
    edge = np.zeros(depth.shape, bool)
    edge[:, :-1] |= cut_x
    edge[:-1] |= cut_y
    labels, n = ndimage.label(keep & ~edge)
    if n == 0:
        return np.zeros(depth.shape, np.int64)
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    big = np.nonzero(sizes >= cfg.min_pixels)[0]
    big = big[big > 0]
    remap = np.zeros(n + 1, np.int64)
    remap[big] = np.arange(1, len(big) + 1)
    out = remap[labels]
    # seams and crumbs (off-plane pixels in no mask) join the nearest mask within ``fill`` px
    # when their depth is that mask pixel's to within ``jump``
    free = keep & (out == 0)
    if free.any() and len(big):
        dist, (iy, ix) = ndimage.distance_transform_edt(out == 0, return_indices=True)
        near = free & (dist <= cfg.fill)
        near &= np.abs(depth - depth[iy, ix]) <= cfg.jump * depth
        out[near] = out[iy[near], ix[near]]
    return out


class GeometricSegmenter:
    """Frames → the same frames with :func:`segment_depth`'s masks as their instances."""

    def __init__(self, cfg: SegmentConfig | None = None) -> None:
        self.cfg = cfg or SegmentConfig()

    def __call__(self, frame: Frame) -> Frame:
        return replace(frame, instances=segment_depth(frame.depth, frame.K, self.cfg))


def refine_masks(
    inst: np.ndarray, depth: np.ndarray, pixels: int = 2, jump: float = 0.06, blocked=None
):
    """A segmenter's masks fitted to depth edges (``--associate``'s ``refine``): a mask pixel
    whose depth jumps (more than ``jump`` × depth) from the mask's nearest interior pixel (its
    3×3 window all the mask's, with no depth edge) within ``pixels`` + 2 is taken off (a
    border bled onto what lies behind); a pixel with depth in no mask joins the nearest mask pixel within ``pixels`` at
    its depth (a border eroded). Pixels with no interior near keep their label (thin parts).
    ``blocked`` (H, W) bool: pixels taken off every mask and never grown onto (e.g. the
    frame's large planes: :func:`plane_pixels`). Returns the (H, W) int64 ids."""
    from scipy import ndimage

    inst = np.asarray(inst, np.int64).copy()
    depth = np.asarray(depth, np.float64)
    if blocked is not None:
        inst[blocked] = 0
    if pixels <= 0 or not inst.any():
        return inst
    lo = ndimage.minimum_filter(inst, size=3, mode="nearest")
    hi = ndimage.maximum_filter(inst, size=3, mode="nearest")
    d_lo = ndimage.minimum_filter(depth, size=3, mode="nearest")
    d_hi = ndimage.maximum_filter(depth, size=3, mode="nearest")
    flat = (d_lo > 0) & (d_hi - d_lo <= jump * depth)  # no depth edge in the 3×3 window
    interior = (inst > 0) & (lo == inst) & (hi == inst) & flat
    if interior.any():
        dist, (iy, ix) = ndimage.distance_transform_edt(~interior, return_indices=True)
        ring = (inst > 0) & ~interior & (dist <= pixels + 2)
        bled = ring & (
            (depth <= 0) | (np.abs(depth - depth[iy, ix]) > jump * np.maximum(depth, 1e-6))
        )
        bled &= inst == inst[iy, ix]
        inst[bled] = 0
    free = (inst == 0) & (depth > 0)
    if blocked is not None:
        free &= ~blocked
    if free.any() and inst.any():
        dist, (iy, ix) = ndimage.distance_transform_edt(inst == 0, return_indices=True)
        grow = free & (dist <= pixels) & (np.abs(depth - depth[iy, ix]) <= jump * depth)
        inst[grow] = inst[iy[grow], ix[grow]]
    return inst
