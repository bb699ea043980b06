"""Fast CPU path of the fit's rendering and losses: eqs. (1)–(6) fused per ray in the C++
library (:mod:`online.model._backend`) (one pass forward, one pass backward, instead of
~60 small torch ops and their autograd nodes per step).

Same formulas as :func:`online.model.render.composite` + :func:`online.model.losses.ray_losses`
(the reference): ``w_i = o_i T_i``, ``T_i = Π_{j<i}(1 − o_j)``; Ĉ, D̂, M̂, V̂ as eqs. (2)–(3);
per-ray ``L_col = M Σ|C − Ĉ|``, ``L_depth = M |D − D̂| / (sqrt(V̂) + ε)`` (V̂ detached),
``L_mask = |M − M̂|``. The backward uses ``∂L/∂o_i = T_i (∂L/∂w_i − U_i)`` with
``U_i = Σ_{k>i} ∂L/∂w_k · o_k Π_{i<j<k}(1 − o_j)`` (a backward recursion, stable when o → 1).
Equal to the reference up to float rounding (tests/online/model/test_render_losses.py).
"""

from __future__ import annotations

import torch

from online.model import _backend
from online.shapes import check_shape

__all__ = ["ray_losses_fused", "MAX_SAMPLES"]

MAX_SAMPLES = 256
"""Samples per ray the kernel supports."""


def _p(t: torch.Tensor | None) -> int | None:
    return None if t is None else t.data_ptr()


class _RenderLoss(torch.autograd.Function):
    @staticmethod
    def forward(ctx, occ, t, col, C, D, M, eps: float):
        K, R, S = occ.shape
        ins = [v.detach().contiguous() if v is not None else None for v in (occ, t, col, C, D, M)]
        outs = [torch.empty((K, R)) for _ in range(3)]
        rc = _backend.load().priorlib_render_loss_forward(
            *map(_p, ins), K * R, S, eps, *map(_p, outs), _backend.threads()
        )
        if rc != 0:
            raise ValueError(f"at most {MAX_SAMPLES} samples per ray, got {S}")
        ctx.save_for_backward(*[v for v in ins if v is not None])
        ctx.has_col, ctx.eps = col is not None, eps
        return tuple(outs)

    @staticmethod
    def backward(ctx, g_col, g_depth, g_mask):
        saved = list(ctx.saved_tensors)
        occ, t = saved[0], saved[1]
        col = saved[2] if ctx.has_col else None
        C, D, M = saved[-3:]
        K, R, S = occ.shape
        gs = [
            torch.zeros((K, R)) if g is None else g.contiguous() for g in (g_col, g_depth, g_mask)
        ]
        d_occ = torch.empty_like(occ)
        d_col = torch.empty_like(col) if col is not None else None
        _backend.load().priorlib_render_loss_backward(
            *map(_p, (occ, t, col, C, D, M)),
            K * R,
            S,
            ctx.eps,
            *map(_p, gs),
            _p(d_occ),
            _p(d_col),
            _backend.threads(),
        )
        return d_occ, None, d_col, None, None, None, None


def ray_losses_fused(
    occ: torch.Tensor,
    t: torch.Tensor,
    color: torch.Tensor | None,
    target_color: torch.Tensor,
    target_depth: torch.Tensor,
    target_mask: torch.Tensor,
    var_eps: float = 1e-4,
) -> dict[str, torch.Tensor]:
    """Per-ray losses (4)–(6) of the rendering (1)–(3) of rays, fused (see the module).

    Args:
        occ, t: (K, R, S) occupancies and sample depths, sorted along each ray (S ≤ 256).
        color: (K, R, S, 3) sample colours, or None (Ĉ = 0).
        target_color (K, R, 3), target_depth (K, R), target_mask (K, R) in {0, 1}.
    Returns: dict color, depth, mask — each (K, R); differentiable in ``occ`` and ``color``.
    """
    K, R, S = check_shape(occ, ("K", "R", "S"), "occ").shape
    check_shape(t, (K, R, S), "t")
    if color is not None:
        check_shape(color, (K, R, S, 3), "color")
    check_shape(target_color, (K, R, 3), "target_color")
    check_shape(target_depth, (K, R), "target_depth")
    check_shape(target_mask, (K, R), "target_mask")
    _backend.check_cpu(occ, t, *(v for v in (color,) if v is not None))
    m = target_mask.to(torch.float32)
    l_col, l_depth, l_mask = _RenderLoss.apply(
        occ, t, color, target_color.float(), target_depth.float(), m, float(var_eps)
    )
    return {"color": l_col, "depth": l_depth, "mask": l_mask}
