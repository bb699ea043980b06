"""Volume rendering of occupancies along rays — equations (1)–(3) of the paper.

For a ray with samples at increasing t_1 < … < t_N and occupancies ô_i ∈ [0, 1]:

    (1)  w_i = ô_i · Π_{j<i} (1 − ô_j)
    (2)  Ĉ = Σ_i w_i ĉ_i,      D̂ = Σ_i w_i t_i
    (3)  M̂ = Σ_i w_i,          V̂ = Σ_i w_i (t_i − D̂)²

With ray directions whose camera-frame z is 1 (:mod:`online.camera`), t is z-depth, so D̂
compares directly with a depth image.

D̂ is the depth of the first sample past the surface, on average half a sample spacing behind
it (24 samples over a 0.7 m box segment: 1.5 cm). :func:`surface_bracket` and
:func:`surface_depth` give the depth where the occupancy first crosses ½ instead, the surface
of an occupancy field as UNISURF (Oechsle et al., 2021) finds it: the bracketing samples, then
regula falsi steps on the field.
"""

from __future__ import annotations

import torch

from online.shapes import check_shape

__all__ = ["termination_weights", "composite", "surface_bracket", "surface_depth"]


def termination_weights(occ: torch.Tensor) -> torch.Tensor:
    """Eq. (1): occ (..., N) in [0, 1] → w (..., N), via an exclusive cumulative product."""
    check_shape(occ, ("...", "N"), "occ")
    free = torch.cat([torch.ones_like(occ[..., :1]), 1.0 - occ[..., :-1]], dim=-1)
    return occ * torch.cumprod(free, dim=-1)


def composite(
    occ: torch.Tensor, t: torch.Tensor, color: torch.Tensor | None = None
) -> dict[str, torch.Tensor]:
    """Eqs. (1)–(3).

    Args:
        occ: (..., N) occupancies along each ray, samples sorted by t.
        t: (..., N) sample depths.
        color: (..., N, 3) sample colours, or None.
    Returns: dict weights (..., N), depth (...), mask (...), var (...), color (..., 3) (zeros
    when ``color`` is None).
    """
    check_shape(t, tuple(occ.shape), "t")
    if color is not None:
        check_shape(color, (*occ.shape, 3), "color")
    w = termination_weights(occ)
    depth = (w * t).sum(-1)
    mask = w.sum(-1)
    var = (w * (t - depth.unsqueeze(-1)) ** 2).sum(-1)
    if color is None:
        rgb = torch.zeros((*depth.shape, 3), dtype=occ.dtype, device=occ.device)
    else:
        rgb = (w.unsqueeze(-1) * color).sum(-2)
    return {"weights": w, "depth": depth, "mask": mask, "var": var, "color": rgb}


def surface_bracket(
    occ: torch.Tensor, t: torch.Tensor, level: float = 0.5
) -> tuple[torch.Tensor, ...]:
    """The first crossing of ``level`` along each ray: (has (...) bool, t_a, o_a, t_b, o_b),
    the last sample below ``level`` and the first at or above it (occ, t (..., N), sorted by t).
    A ray whose first sample is already at ``level`` brackets [t_1, t_1]."""
    check_shape(t, tuple(occ.shape), "t")
    above = occ >= level
    has = above.any(-1)
    b = above.to(torch.int64).argmax(-1, keepdim=True)
    a = (b - 1).clamp_min(0)

    def at(x, i):
        return x.gather(-1, i)[..., 0]

    return has, at(t, a), at(occ, a), at(t, b), at(occ, b)


def surface_depth(
    field,
    origins: torch.Tensor,
    dirs: torch.Tensor,
    occ: torch.Tensor,
    t: torch.Tensor,
    fallback: torch.Tensor,
    steps: int = 3,
    level: float = 0.5,
) -> torch.Tensor:
    """Depth (K, R) where the occupancy first crosses ``level`` on each ray: the bracket of
    :func:`surface_bracket`, narrowed by ``steps`` of regula falsi (the Illinois variant, which
    halves a kept end's value when the same end is kept twice, so a curved occupancy does not
    stall it), each one query of ``field(points (K, R, 3)) → occupancy (K, R)``; ``fallback``
    (K, R) (e.g. D̂ / M̂) on rays that never reach ``level``. origins, dirs (K, R, 3); occ, t
    (K, R, N)."""
    has, ta, oa, tb, ob = surface_bracket(occ, t, level)
    fa, fb = oa - level, ob - level  # fa < 0 <= fb
    kept_a = kept_b = torch.zeros_like(has)

    def secant():
        gap = (fb - fa).clamp_min(1e-9)
        return torch.where(tb > ta, ta - fa / gap * (tb - ta), tb)

    for _ in range(steps):
        tm = secant()
        fm = field(origins + dirs * tm[..., None]) - level
        up = fm >= 0  # the crossing lies in [a, m]: m is the new b, a is kept
        fa = torch.where(up & kept_a, 0.5 * fa, torch.where(up, fa, fm))
        fb = torch.where(~up & kept_b, 0.5 * fb, torch.where(up, fm, fb))
        ta, tb = torch.where(up, ta, tm), torch.where(up, tm, tb)
        kept_a, kept_b = up, ~up
    return torch.where(has, secant(), fallback)
