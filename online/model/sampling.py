"""Ray and point sampling for fitting and rendering (paper §3.1–3.2).

* Object rays (mask 1, depth D(u)): ``n_surface`` points t ~ N(D(u), σ) (3σ = 5 cm) and
  ``n_near`` points uniform in [t_near, max(t_near, D(u) − 3σ)] (closer to the camera), sorted.
* Mask-0 rays and synthesized views (no depth): ``n`` points stratified uniformly in the ray's
  box segment [t_near, t_far]: ``t_i = t_near + (i + u_i) / n · (t_far − t_near)``; with
  vMAP's occluder rule a mask-0 ray with measured depth D only up to min(t_far, D + margin)
  (:func:`free_segment`).

:class:`RayPool` holds the candidate pixels of a :class:`online.views.ViewSet` for one object
(object pixels, and mask-0 pixels whose ray crosses the box) and draws rays from all views.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from online.camera import box_image_rect
from online.shapes import check_shape
from online.views import ViewSet

__all__ = ["ray_box", "ray_box_np", "uniform_t", "surface_t", "free_segment", "RayBatch", "RayPool"]


def ray_box(
    origins: torch.Tensor, dirs: torch.Tensor, box_min: torch.Tensor, box_max: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Slab test of rays against per-object boxes.

    Args: origins, dirs (K, R, 3); box_min, box_max (K, 3).
    Returns: t_near (K, R) ≥ 0, t_far (K, R), hit (K, R) bool (t_far > t_near).
    """
    K = len(check_shape(origins, ("K", "R", 3), "origins"))
    check_shape(dirs, tuple(origins.shape), "dirs")
    check_shape(box_min, (K, 3), "box_min")
    check_shape(box_max, (K, 3), "box_max")
    d = torch.where(dirs.abs() < 1e-12, torch.full_like(dirs, 1e-12), dirs)
    inv = 1.0 / d
    ta = (box_min[:, None, :] - origins) * inv
    tb = (box_max[:, None, :] - origins) * inv
    t0 = torch.minimum(ta, tb).amax(-1).clamp_min(0.0)
    t1 = torch.maximum(ta, tb).amin(-1)
    return t0, t1, t1 > t0


def ray_box_np(origins: np.ndarray, dirs: np.ndarray, box_min: np.ndarray, box_max: np.ndarray):
    """NumPy :func:`ray_box` for one box: origins, dirs (R, 3), box_min, box_max (3,) →
    t_near, t_far, hit (R,)."""
    check_shape(dirs, ("R", 3), "dirs")
    check_shape(origins, dirs.shape, "origins")
    check_shape(np.asarray(box_min), (3,), "box_min")
    check_shape(np.asarray(box_max), (3,), "box_max")
    t0 = np.zeros(len(dirs))
    t1 = np.full(len(dirs), np.inf)
    for a in range(3):  # per axis: NumPy reduces a length-3 last axis slowly
        d = dirs[:, a]
        inv = 1.0 / np.where(np.abs(d) < 1e-12, 1e-12, d)
        ta = (box_min[a] - origins[:, a]) * inv
        tb = (box_max[a] - origins[:, a]) * inv
        np.maximum(t0, np.minimum(ta, tb), out=t0)
        np.minimum(t1, np.maximum(ta, tb), out=t1)
    return t0, t1, t1 > t0


def free_segment(t_near, t_far, depth, margin: float | None):
    """The empty part of mask-0 rays: [t_near, t_far] (``margin`` None: the whole box segment),
    else vMAP's occluder rule, [t_near, max(t_near, min(t_far, D + margin))] where the measured
    depth D > 0 (nothing is known behind what the pixel sees) and [t_near, t_far] where D = 0.
    Tensors or arrays of one shape. Returns (t_near, t_end)."""
    if margin is None:
        return t_near, t_far
    lib = torch if isinstance(depth, torch.Tensor) else np
    end = lib.where(depth > 0, lib.minimum(t_far, depth + margin), t_far)
    return t_near, lib.maximum(end, t_near)


def _rect_hits(origin: np.ndarray, M: np.ndarray, rect, box_min, box_max):
    """Which pixels (x, y) of an inclusive rectangle (x0, y0, x1, y1) see the box: their rays
    o + t·d, d = M [x, y, 1]ᵀ, cross it (slab test of :func:`ray_box_np`). The direction is
    separable over the grid, d_a = M[a, 0]·x + M[a, 1]·y + M[a, 2], so no (N, 3) array of
    pixels is formed. Returns (hit, t_near), each (y1 − y0 + 1, x1 − x0 + 1)."""
    x0, y0, x1, y1 = rect
    xs = np.arange(x0, x1 + 1, dtype=np.float64)[None, :]
    ys = np.arange(y0, y1 + 1, dtype=np.float64)[:, None]
    t0 = np.zeros((len(ys), xs.shape[1]))
    t1 = np.full(t0.shape, np.inf)
    for a in range(3):
        d = M[a, 0] * xs + (M[a, 1] * ys + M[a, 2])
        inv = 1.0 / np.where(np.abs(d) < 1e-12, 1e-12, d)
        ta = (box_min[a] - origin[a]) * inv
        tb = (box_max[a] - origin[a]) * inv
        np.maximum(t0, np.minimum(ta, tb), out=t0)
        np.minimum(t1, np.maximum(ta, tb), out=t1)
    return t1 > t0, t0


def uniform_t(
    t_near: torch.Tensor, t_far: torch.Tensor, n: int, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Stratified uniform samples on [t_near, t_far]: (...,) → (..., n), sorted."""
    u = torch.rand((*t_near.shape, n), generator=generator, device=t_near.device)
    i = torch.arange(n, device=t_near.device, dtype=t_near.dtype)
    return t_near[..., None] + (i + u) / n * (t_far - t_near)[..., None]


def surface_t(
    depth: torch.Tensor,
    t_near: torch.Tensor,
    n_surface: int,
    n_near: int,
    sigma: float,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Samples of object rays: (...,) depth → (..., n_near + n_surface) sorted t (see module)."""
    dev = depth.device
    surf = depth[..., None] + sigma * torch.randn(
        (*depth.shape, n_surface), generator=generator, device=dev
    )
    if n_near == 0:
        return surf.sort(dim=-1).values
    hi = torch.maximum(depth - 3.0 * sigma, t_near)
    near = uniform_t(t_near, hi, n_near, generator)
    return torch.cat([near, surf], dim=-1).sort(dim=-1).values


@dataclass
class RayBatch:
    """Rays of one object with their targets (torch tensors)."""

    origins: torch.Tensor
    """(R, 3) world."""
    dirs: torch.Tensor
    """(R, 3) world, camera-frame z = 1."""
    color: torch.Tensor
    """(R, 3) in [0, 1]."""
    depth: torch.Tensor
    """(R,) z-depth: an object ray's target; of a mask-0 ray the depth its pixel measured (what
    occludes the object, 0: none), which bounds its empty segment (:func:`free_segment`)."""
    mask: torch.Tensor
    """(R,) float {0, 1}."""


class RayPool:
    """Candidate pixels of some views of one object, to draw training rays from.

    Object candidates: pixels with mask 1 and depth > 0. Free candidates: mask-0 pixels whose
    ray crosses the box, with their measured depth (0: none); with ``free_margin`` (vMAP's
    occluder rule, :func:`free_segment`) not those whose depth + margin ends before the box.
    Memory: ~11 bytes per object pixel, 10 per free pixel.

    Args: views; box_min, box_max (3,) world; indices: views to use (None: all); free_margin
    (metres) or None.
    """

    def __init__(
        self,
        views: ViewSet,
        box_min: np.ndarray,
        box_max: np.ndarray,
        indices=None,
        free_margin: float | None = None,
    ):
        idx = np.arange(views.n_views) if indices is None else np.asarray(indices, dtype=np.int64)
        H, W = views.hw
        self.H, self.W = H, W
        self.views = idx
        self.R = views.T_world_cam[idx, :3, :3].astype(np.float64)  # (V, 3, 3)
        self.t = views.T_world_cam[idx, :3, 3].astype(np.float64)  # (V, 3)
        self.Kinv = np.linalg.inv(views.K[idx].astype(np.float64))  # (V, 3, 3)
        self.free_margin = free_margin
        ov, op, oc, od, fv, fp, fd = [], [], [], [], [], [], []
        for j, v in enumerate(idx):
            m = views.mask[v].reshape(-1) & (views.depth[v].reshape(-1) > 0)
            obj = np.flatnonzero(m)
            ov.append(np.full(len(obj), j, np.int32))
            op.append(obj.astype(np.int32))
            c = views.color[v].reshape(-1, 3)[obj]
            oc.append(
                c if c.dtype == np.uint8 else np.clip(np.round(c * 255), 0, 255).astype(np.uint8)
            )
            od.append(views.depth[v].reshape(-1)[obj].astype(np.float32))
            free, t0 = self._free_pixels(j, views.K[v], views.mask[v], box_min, box_max)
            d = views.depth[v].reshape(-1)[free].astype(np.float32)
            if free_margin is not None:  # an occluder wholly in front of the box: no information
                keep = ~((d > 0) & (d + free_margin <= t0))
                free, d = free[keep], d[keep]
            fv.append(np.full(len(free), j, np.int32))
            fp.append(free.astype(np.int32))
            fd.append(d)
        self.obj_view, self.obj_pix = np.concatenate(ov), np.concatenate(op)
        self.obj_color, self.obj_depth = np.concatenate(oc), np.concatenate(od)
        self.free_view, self.free_pix = np.concatenate(fv), np.concatenate(fp)
        self.free_depth = np.concatenate(fd)

    def _free_pixels(self, j: int, K: np.ndarray, mask: np.ndarray, box_min, box_max):
        """Flat indices (row-major) of the mask-0 pixels of view j whose ray crosses the box,
        and the rays' box entries t_near.

        Only the pixels of :func:`online.camera.box_image_rect` are tested: no pixel outside it
        can see the box, so the set is the same as testing every pixel.
        """

        H, W = self.H, self.W
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R[j], self.t[j]
        x0, y0, x1, y1 = box_image_rect(box_min, box_max, K, T, W, H)
        if x1 < x0 or y1 < y0:
            return np.zeros(0, np.int64), np.zeros(0)
        hit, t0 = _rect_hits(
            self.t[j], self.R[j] @ self.Kinv[j], (x0, y0, x1, y1), box_min, box_max
        )
        yy, xx = np.nonzero(hit & ~mask[y0 : y1 + 1, x0 : x1 + 1])
        return (yy + y0).astype(np.int64) * W + (xx + x0), t0[yy, xx]

    @property
    def n_object(self) -> int:
        return int(len(self.obj_pix))

    @property
    def n_free(self) -> int:
        return int(len(self.free_pix))

    def _rays(self, view: np.ndarray, pix: np.ndarray):
        u = (pix % self.W).astype(np.float64)
        v = (pix // self.W).astype(np.float64)
        p = np.stack([u, v, np.ones_like(u)], -1)
        M = self.R[view] @ self.Kinv[view]  # (R, 3, 3)
        d = np.einsum("rij,rj->ri", M, p)
        return self.t[view], d

    def draw(self, rng: np.random.Generator, n_object: int, n_free: int, device="cpu"):
        """``n_object`` object rays and ``n_free`` mask-0 rays, uniformly with replacement.

        Returns: (object RayBatch, free RayBatch or None).
        """
        if self.n_object == 0:
            raise ValueError("no object pixel to draw from")
        i = rng.integers(0, self.n_object, n_object)
        o, d = self._rays(self.obj_view[i], self.obj_pix[i])
        f32 = dict(dtype=torch.float32, device=device)
        obj = RayBatch(
            torch.as_tensor(o, **f32),
            torch.as_tensor(d, **f32),
            torch.as_tensor(self.obj_color[i], device=device).float() / 255.0,
            torch.as_tensor(self.obj_depth[i], **f32),
            torch.ones(n_object, **f32),
        )
        if n_free == 0 or self.n_free == 0:
            return obj, None
        return obj, self.draw_free(rng, n_free, device)

    def draw_free(self, rng: np.random.Generator, n: int, device="cpu") -> RayBatch:
        """``n`` mask-0 rays (colour and mask targets 0, ``depth`` their pixels' measured
        depth), uniformly with replacement."""
        if self.n_free == 0:
            raise ValueError("no mask-0 pixel to draw from")
        f32 = dict(dtype=torch.float32, device=device)
        j = rng.integers(0, self.n_free, n)
        o, d = self._rays(self.free_view[j], self.free_pix[j])
        return RayBatch(
            torch.as_tensor(o, **f32),
            torch.as_tensor(d, **f32),
            torch.zeros((n, 3), **f32),
            torch.as_tensor(self.free_depth[j], **f32),
            torch.zeros(n, **f32),
        )
