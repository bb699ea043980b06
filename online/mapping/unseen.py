"""What an object's views saw: the rule behind ``MapperConfig.unseen_inside``.

For a point and a view — a frame's observation of the object, or a prior's synthesized view
— that projects it onto a pixel with a measured depth D, the point is

* **seen empty** if it lies more than ``tolerance`` in front of D: the camera looked through
  it (at this object or at anything else);
* **behind the object** if it lies beyond that and the pixel is the object's (its mask);
* **behind something else** otherwise (the floor, another object).

A pixel without depth says nothing. Space no view saw empty was never fitted: rays stop at
the surface, and surface samples reach only ~3σ behind it, so a hash grid leaves there what
its coarse levels carry over from the surface, which marching cubes meshes as stray inner
sheets (vMAP's MLP fills it smoothly). With ``unseen_inside`` such space is the object's
inside where more views saw it behind the object itself (the inside of a closed object, its
far side) than behind something else, and empty otherwise (under the floor it stands on: no
view said the object is there). Space seen empty, and space no view covered, keep the
model's occupancy
(:func:`online.model.extract.extract_mesh`'s ``known``).

Each track keeps a :class:`SeenEmpty` grid (about 1 cm cells over its model's box) that every
observation adds to — a prior's synthesized views too — so what frames between keyframes
looked through is known; it follows the model when its box grows or a prior moves its frame.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from online.camera import project
from online.views import ViewSet

__all__ = ["SeenEmpty", "classify"]


def classify(
    views: Sequence[ViewSet], points: np.ndarray, tolerance: float = 0.005, reach: float = 0.0
):
    """Which ``points`` (N, 3), in the views' frame, some view saw empty, saw behind the
    object (its mask), saw behind something else (module docstring; the pixel is the nearest
    to the projection). ``reach``: a point up to this far beyond ``D − tolerance`` still
    counts as seen (a cell of that half diagonal, some part of which was seen). Returns
    three (N,) bool arrays: seen, behind_object, behind_other."""
    pts = np.asarray(points, np.float64)
    seen, own, other = (np.zeros(len(pts), bool) for _ in range(3))
    for vs in views:
        _, H, W = vs.depth.shape
        for i in range(vs.n_views):
            uv, z = project(pts, vs.K[i], vs.T_world_cam[i])
            ok = z > 0
            u = np.round(np.where(ok, uv[:, 0], -1.0)).astype(np.int64)
            v = np.round(np.where(ok, uv[:, 1], -1.0)).astype(np.int64)
            ok &= (u >= 0) & (u < W) & (v >= 0) & (v < H)
            d, m = np.zeros(len(pts)), np.zeros(len(pts), bool)
            d[ok], m[ok] = vs.depth[i][v[ok], u[ok]], vs.mask[i][v[ok], u[ok]]
            ok &= d > 0
            front = z < d - tolerance + reach
            seen |= ok & front
            own |= ok & ~front & m
            other |= ok & ~front & ~m
    return seen, own, other


class SeenEmpty:
    """A track's record of what its views saw, over a box of its model's frame in cells of
    about ``cell`` metres (at most ``max_cells`` per axis): whether a cell was seen empty
    (some part of it: its centre up to half its diagonal beyond ``tolerance``), and how many
    views saw it behind the object, and behind something else (by its centre; counts stop
    at 255). Three bytes a cell: at most 2.7 MB an object.

    Every observation adds to it (:meth:`add`), not only the keyframes. Calling it on points
    (M, 3) of the model's frame gives (M,) int8: −1 the model decides (seen empty, covered by
    no view, or outside its box), 1 inside, 0 empty (module docstring).
    """

    def __init__(self, lo, hi, cell: float = 0.01, max_cells: int = 96, tolerance=0.005):
        self.lo = np.asarray(lo, np.float64).reshape(3)
        hi = np.asarray(hi, np.float64).reshape(3)
        self.n = np.clip(np.ceil((hi - self.lo) / cell).astype(int), 1, max_cells)
        self.spacing = (hi - self.lo) / self.n
        self.cell, self.max_cells, self.tolerance = cell, max_cells, tolerance
        self.seen = np.zeros(tuple(self.n), bool)
        self.own, self.other = (np.zeros(tuple(self.n), np.uint8) for _ in range(2))

    def centres(self, flat: np.ndarray) -> np.ndarray:
        """(M, 3) centres of the cells of flat indices ``flat`` (M,)."""
        ijk = np.stack(np.unravel_index(flat, tuple(self.n)), -1)
        return self.lo + (ijk + 0.5) * self.spacing

    def add(self, views: ViewSet) -> None:
        """Record what ``views`` (the model's frame) saw."""
        idx = np.flatnonzero(~self.seen)
        reach = 0.5 * float(np.linalg.norm(self.spacing))
        seen, own, other = classify([views], self.centres(idx), self.tolerance, reach)
        self.seen.flat[idx[seen]] = True
        for votes, hit in ((self.own, idx[own & ~seen]), (self.other, idx[other & ~seen])):
            votes.flat[hit] = np.minimum(votes.flat[hit].astype(np.uint16) + 1, 255)

    def _cells(self, points: np.ndarray):
        ijk = np.floor((np.asarray(points, np.float64) - self.lo) / self.spacing).astype(int)
        inside = np.all((ijk >= 0) & (ijk < self.n), axis=1)
        return tuple(ijk[inside].T), inside

    def __call__(self, points: np.ndarray) -> np.ndarray:
        cells, inside = self._cells(points)
        out = np.full(len(inside), -1, np.int8)
        s, o, x = self.seen[cells], self.own[cells], self.other[cells]
        out[inside] = np.where(s | ((o == 0) & (x == 0)), -1, np.where(o > x, 1, 0))
        return out

    def moved(self, M: np.ndarray, lo, hi, views: list[ViewSet]) -> SeenEmpty:
        """The record over a new box [lo, hi] of a new model frame (M (4, 4): old frame → new):
        what the old one knew (nothing where it had no cell), and ``views`` (the keyframes,
        in the new frame) again: their votes count once more where the old record had them."""
        new = SeenEmpty(lo, hi, self.cell, self.max_cells, self.tolerance)
        back = np.linalg.inv(np.asarray(M, np.float64))
        c = new.centres(np.arange(new.seen.size))
        cells, inside = self._cells(c @ back[:3, :3].T + back[:3, 3])
        for name in ("seen", "own", "other"):
            getattr(new, name).flat[np.flatnonzero(inside)] = getattr(self, name)[cells]
        for v in views:
            new.add(v)
        return new
