"""Volume rendering of occupancies along rays — equations (1)–(3) of the paper.

For a ray with samples at increasing t_1 < … < t_N and occupancies ô_i ∈ [0, 1]:

    (1)  w_i = ô_i · Π_{j<i} (1 − ô_j)
    (2)  Ĉ = Σ_i w_i ĉ_i,      D̂ = Σ_i w_i t_i
    (3)  M̂ = Σ_i w_i,          V̂ = Σ_i w_i (t_i − D̂)²

With ray directions whose camera-frame z is 1 (:mod:`online.camera`), t is z-depth, so D̂
compares directly with a depth image.
"""

from __future__ import annotations

import torch

from online.shapes import check_shape

__all__ = ["termination_weights", "composite"]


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
