"""Fast CPU path of :meth:`online.model.field.ObjectModel.query`: grids and MLP heads in one
autograd node with a hand-written backward.

Same formulas as the reference path (``field.py``, backend ``torch``); what differs is only
how they are evaluated:

* both hash grids in one kernel pass (:func:`online.model.hashgrid_cpu.encode_pair`): the
  shape grid on all N points, the appearance grid on the first n (the object-ray points);
* the colour head's first layer split by input, ``[h_a, h_s] W_0 = h_a W_0[:LF] + h_s W_0[LF:]``,
  so the (n, 2·LF) concatenation is never built;
* the backward writes the shape-feature gradient of both heads into one (N, LF) buffer
  (``g_hs = g_occ W_occ,0ᵀ``, then ``g_hs[:n] += g_col W_0[LF:]ᵀ`` in place) instead of autograd's
  zero-padded slice gradient and sum, and applies ReLU masks in place.

Outputs and gradients equal the reference up to float rounding (tests/online/model/test_field.py).
"""

from __future__ import annotations

import torch

from online.model import _backend, hashgrid_cpu
from online.model.hashgrid import GridLayout

__all__ = ["mlp_heads"]


def _mlp_forward(first: list[torch.Tensor], ws, bs) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """ReLU MLP whose first layer is Σ_j first[j] @ ws[0][j] (input split by columns).
    Returns the output (no activation) and the hidden activations (ReLU outputs)."""
    z = torch.baddbmm(bs[0], first[0], ws[0][0])
    for h, w in zip(first[1:], ws[0][1:]):
        z.baddbmm_(h, w)
    acts = []
    for w, b in zip(ws[1:], bs[1:]):
        z.relu_()
        acts.append(z)
        z = torch.baddbmm(b, z, w)
    return z, acts


def _mlp_backward(g: torch.Tensor, first, ws, acts) -> tuple[list, list, torch.Tensor]:
    """Backward of :func:`_mlp_forward` from the output gradient g. Returns the weight
    gradients (the first layer's as one (K, Σ d_j, out) tensor), bias gradients, and the
    gradient of the first layer's pre-activation (to be multiplied by ws[0][j]ᵀ by the caller)."""
    gws, gbs = [], []
    for i in range(len(ws) - 1, 0, -1):
        a = acts[i - 1]
        gws.append(torch.bmm(a.transpose(1, 2), g))
        gbs.append(g.sum(1, keepdim=True))
        g = torch.bmm(g, ws[i].transpose(1, 2))
        g = torch.ops.aten.threshold_backward(g, a, 0.0)  # ReLU: g where the output is > 0
    gws.append(torch.cat([torch.bmm(h.transpose(1, 2), g) for h in first], dim=1))
    gbs.append(g.sum(1, keepdim=True))
    return gws[::-1], gbs[::-1], g


class _Heads(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, n, layout, n_occ, split, ps, pa, *mlp):
        ow, ob = mlp[:n_occ], mlp[n_occ : 2 * n_occ]
        cw, cb = mlp[2 * n_occ : (len(mlp) + 2 * n_occ) // 2], mlp[(len(mlp) + 2 * n_occ) // 2 :]
        x = x.detach().contiguous()
        nf = layout.n_output
        if n > 0:
            hs, ha = hashgrid_cpu.forward_raw(
                x, ps.detach().contiguous(), pa.detach().contiguous(), n, layout
            )
        else:
            hs, ha = hashgrid_cpu.forward_raw(x, ps.detach().contiguous(), None, 0, layout)
        ow0 = [ow[0]]
        logit, occ_acts = _mlp_forward([hs], [ow0, *ow[1:]], ob)
        ctx.n, ctx.layout, ctx.n_occ, ctx.split = n, layout, n_occ, split
        ctx.pshape = ps.shape
        ctx.occ = (hs, occ_acts)
        ctx.mlp = mlp
        ctx.save_for_backward(x)
        if n == 0:
            ctx.col = None
            return logit, torch.zeros((x.shape[0], 0, cb[-1].shape[-1]))
        first = [ha, hs[:, :n]] if split else [ha]
        cw0 = [cw[0][:, :nf], cw[0][:, nf:]] if split else [cw[0]]
        raw, col_acts = _mlp_forward(first, [cw0, *cw[1:]], cb)
        ctx.col = (first, cw0, col_acts)
        return logit, raw

    @staticmethod
    def backward(ctx, g_logit, g_raw):
        (x,) = ctx.saved_tensors
        mlp, n_occ, n = ctx.mlp, ctx.n_occ, ctx.n
        ow = mlp[:n_occ]
        cw = mlp[2 * n_occ : (len(mlp) + 2 * n_occ) // 2]
        hs, occ_acts = ctx.occ
        K, N, nf = hs.shape
        if g_logit is None:
            g_logit = torch.zeros((K, N, 1))
        gow, gob, g = _mlp_backward(g_logit.contiguous(), [hs], ow, occ_acts)
        g_hs = torch.bmm(g, ow[0].transpose(1, 2))
        gcw, gcb, g_ha = [None] * len(cw), [None] * len(cw), None
        if ctx.col is not None:
            first, cw0, col_acts = ctx.col
            if g_raw is None:
                g_raw = torch.zeros((K, n, cw[-1].shape[-1]))
            gcw, gcb, g = _mlp_backward(g_raw.contiguous(), first, [cw0[0], *cw[1:]], col_acts)
            g_ha = torch.bmm(g, cw0[0].transpose(1, 2))
            if ctx.split:
                g_hs[:, :n].baddbmm_(g, cw0[1].transpose(1, 2))
        gps, gpa = hashgrid_cpu.backward_raw(
            x, g_hs, g_ha.contiguous() if g_ha is not None else None, n, ctx.layout, ctx.pshape
        )
        if gpa is None:
            gpa = torch.zeros(ctx.pshape)
        return (None, None, None, None, None, gps, gpa, *gow, *gob, *gcw, *gcb)


def mlp_heads(
    x: torch.Tensor,
    n: int,
    layout: GridLayout,
    shape_grid: torch.Tensor,
    app_grid: torch.Tensor,
    occ: tuple[list[torch.Tensor], list[torch.Tensor]],
    col: tuple[list[torch.Tensor], list[torch.Tensor]],
    split: bool,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Occupancy logits and raw colours of box points (before the output activations).

    Args:
        x: (K, N, 3) box coordinates in [0, 1] (clamped), float32 CPU.
        n: colour for the first n points of each object (0 ≤ n ≤ N).
        shape_grid, app_grid: (K, n_params) tables.
        occ, col: (weights, biases) of the two heads, W_i (K, d_i, d_{i+1}), b_i (K, 1, d_{i+1}).
        split: the colour head's input is [h_a, h_s] (else h_a alone).
    Returns: logits (K, N, 1) = MLP_occ(h_s), raw colour (K, n, 3) = MLP_col([h_a, h_s]).
    """
    _backend.check_cpu(x, shape_grid, app_grid)
    if not 0 <= n <= x.shape[1]:
        raise ValueError(f"n must be in [0, N={x.shape[1]}], got {n}")
    (ow, ob), (cw, cb) = occ, col
    return _Heads.apply(x, n, layout, len(ow), split, shape_grid, app_grid, *ow, *ob, *cw, *cb)
