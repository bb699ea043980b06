"""Fitting losses — equations (4)–(6) of the paper, per ray u of object k with mask M(u):

    (4)  L_col   = M(u) · ‖C(u) − Ĉ(u)‖₁                       (sum over the 3 channels)
    (5)  L_depth = M(u) · |D(u) − D̂(u)| / (sqrt(V̂(u)) + ε)     (V̂ detached, as in vMAP)
    (6)  L_mask  = |M(u) − M̂(u)|

and the step loss ``w_col · mean(L_col) + w_depth · mean(L_depth) + w_mask · mean(L_mask)``
over the rays of each object, summed over the K objects of a batch (so each object's gradient is
exactly what it would be alone). The means are over all of the object's rays, or — for L_col
and L_depth, with ``masked`` counts — over its mask-1 rays only, as vMAP's
``reduce_batch_loss`` (``FitConfig.loss_mean``).
"""

from __future__ import annotations

import torch

from online.shapes import check_shape

__all__ = ["ray_losses", "total_loss"]


def ray_losses(
    rendered: dict[str, torch.Tensor],
    color: torch.Tensor,
    depth: torch.Tensor,
    mask: torch.Tensor,
    var_eps: float = 1e-4,
) -> dict[str, torch.Tensor]:
    """Per-ray losses (4)–(6).

    Args:
        rendered: output of :func:`online.model.render.composite` for (..., R) rays.
        color: (..., R, 3) target colour; depth: (..., R) target z-depth; mask: (..., R) {0, 1}.
    Returns: dict color, depth, mask — each (..., R).
    """
    check_shape(depth, tuple(rendered["depth"].shape), "depth")
    check_shape(mask, tuple(rendered["depth"].shape), "mask")
    check_shape(color, tuple(rendered["color"].shape), "color")
    m = mask.to(rendered["depth"].dtype)
    l_col = m * (color - rendered["color"]).abs().sum(-1)
    std = rendered["var"].detach().clamp_min(0.0).sqrt() + var_eps
    l_depth = m * (depth - rendered["depth"]).abs() / std
    l_mask = (m - rendered["mask"]).abs()
    return {"color": l_col, "depth": l_depth, "mask": l_mask}


def total_loss(
    parts: list[dict[str, torch.Tensor]],
    w_color: float = 5.0,
    w_depth: float = 1.0,
    w_mask: float = 10.0,
    masked: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Weighted step loss over groups of rays (e.g. object rays and mask-0 rays).

    Args: parts: per-ray loss dicts of :func:`ray_losses`, each (K, R_g); masked: (K,) the
    number of mask-1 rays of each object, to average colour and depth over those only (None:
    over all rays).
    Returns: scalar loss (sum over objects of each object's means), and the per-object means
    (K,) of each term (detached).
    """
    terms = {}
    for name in ("color", "depth", "mask"):
        cat = torch.cat([p[name] for p in parts], dim=-1)  # (K, R)
        if masked is not None and name != "mask":
            terms[name] = cat.sum(-1) / masked.to(cat.dtype).clamp_min(1.0)
        else:
            terms[name] = cat.mean(-1)  # (K,)
    per_obj = w_color * terms["color"] + w_depth * terms["depth"] + w_mask * terms["mask"]
    logs = {k: v.detach() for k, v in terms.items()}
    logs["total"] = per_obj.detach()
    return per_obj.sum(), logs
