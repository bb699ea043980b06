"""How the mapper draws its rays: an observation's crop (:func:`crop_view`), the pools of a
track's step (:func:`pools`) and one stacked batch over several objects (:func:`draw`)."""

from __future__ import annotations

import numpy as np
import torch

from online.camera import box_image_rect
from online.model.field import ObjectModel
from online.model.sampling import RayBatch, RayPool
from online.views import ViewSet, to_uint8


def pools(track, current: RayPool | None, n: int) -> list[RayPool]:
    """n views of a track (an :class:`online.mapping.mapper.Track`): the current observation, the newest keyframe (vMAP always samples
    the two newest) and random older keyframes; a keyframe that is the current observation
    counts once."""
    kf = [p for _, p in track.keyframes if p is not current]
    out = [current] if current is not None else []
    if kf and len(out) < n:
        out.append(kf.pop())
    k = min(n - len(out), len(kf))
    pick = track.rng.choice(len(kf), size=k, replace=False) if k > 0 else []
    return out + [kf[i] for i in sorted(pick)]


def crop_view(color, depth, mask, K, T_world_cam, model: ObjectModel) -> ViewSet:
    """One observation as a single-view ViewSet cropped to the image of the model's box (the
    pixels whose rays can cross it) and the instance mask's bounding rectangle, so that a
    keyframe keeps all its object pixels when a later restart grows the box; K's principal
    point shifted by the crop's corner.

    ``mask`` is the instance's whole mask: its pixels without depth (holes, filtered outliers)
    are then neither object rays (no depth) nor mask-0 rays (they are the object's). The depth
    outside the mask is kept: a mask-0 ray's measured depth bounds its empty segment under
    vMAP's occluder rule (``FitConfig.free_space``)."""
    H, W = depth.shape
    x0, y0, x1, y1 = box_image_rect(model.box_min, model.box_max, K, T_world_cam, W, H)
    if x1 < x0 or y1 < y0:  # the box is off the image (cannot hold the observed mask)
        x0, y0, x1, y1 = 0, 0, W - 1, H - 1
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    if len(rows):
        x0, x1 = min(x0, int(cols[0])), max(x1, int(cols[-1]))
        y0, y1 = min(y0, int(rows[0])), max(y1, int(rows[-1]))
    ys, xs = slice(y0, y1 + 1), slice(x0, x1 + 1)
    Kc = np.array(K, dtype=np.float64)
    Kc[0, 2] -= x0
    Kc[1, 2] -= y0
    return ViewSet(
        color=to_uint8(np.asarray(color)[ys, xs])[None],  # bytes: what the ray pool keeps
        depth=np.asarray(depth, np.float32)[None, ys, xs],
        mask=np.asarray(mask, bool)[None, ys, xs],
        K=Kc[None],
        T_world_cam=np.asarray(T_world_cam, np.float64)[None],
    )


def draw(pools: list[RayPool], rng, n_obj: int, n_free: int, device):
    """n_obj object rays and n_free mask-0 rays spread evenly over the pools that have such
    pixels. Returns (object RayBatch, free RayBatch or None)."""
    with_obj = [p for p in pools if p.n_object]
    with_free = [p for p in pools if p.n_free]
    objs = [
        p.draw(rng, n, 0, device)[0] for p, n in zip(with_obj, split_counts(n_obj, len(with_obj)))
    ]
    frees = [
        p.draw_free(rng, n, device)
        for p, n in zip(with_free, split_counts(n_free, len(with_free)))
        if n
    ]
    return cat_batches(objs), (cat_batches(frees) if frees else None)


def split_counts(n: int, parts: int) -> list[int]:
    """n as ``parts`` near-equal non-negative integers."""
    if parts == 0:
        return []
    base, extra = divmod(n, parts)
    return [base + (i < extra) for i in range(parts)]


def cat_batches(batches: list[RayBatch]) -> RayBatch:
    return RayBatch(
        *(
            torch.cat([getattr(b, f) for b in batches])
            for f in ("origins", "dirs", "color", "depth", "mask")
        )
    )


def keep_real_surfaces(syn: ViewSet, points: np.ndarray, tolerance: float = 0.03) -> int:
    """Real observations outrank a prior's synthesized views (issue 25 §1): a synthesized
    pixel whose ray would carve free space through a surface the camera saw — an observed
    point (``points`` (N, 3), the same frame as ``syn``) projecting onto it more than
    ``tolerance`` in front of its synthesized depth, or onto a pixel the prior leaves empty —
    is set to unknown (mask 1, depth 0: neither an object ray nor a mask-0 ray), in place.
    Returns how many pixels were set so."""
    from online.camera import project

    pts = np.asarray(points, np.float64)
    n = 0
    if not len(pts):
        return 0
    _, H, W = syn.depth.shape
    for i in range(len(syn.K)):
        uv, z = project(pts, syn.K[i], syn.T_world_cam[i])
        u, v = np.round(uv[:, 0]).astype(np.int64), np.round(uv[:, 1]).astype(np.int64)
        ok = (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        u, v, z = u[ok], v[ok], z[ok]
        m, d = syn.mask[i], syn.depth[i]
        hit = ~m[v, u] | ((d[v, u] > 0) & (z < d[v, u] - tolerance))
        bad = np.zeros((H, W), bool)
        bad[v[hit], u[hit]] = True
        bad &= ~(m & (d == 0))  # already unknown
        n += int(bad.sum())
        m[bad], d[bad] = True, 0.0
    return n
