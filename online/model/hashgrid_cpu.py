"""Fast CPU hash encoding: a fused C++/OpenMP kernel (``csrc/hashgrid_cpu.cpp``) via ctypes.

(The same library also holds the fused volume rendering + losses of the fit,
:mod:`online.model.render_cpu`.)

Why this path (measured, see ``docs/model.md`` and ``benchmarks/fit.py``): the torch reference
materialises (N, 8) corner indices and weights per level and its backward is a scatter-add
``index_put``; the fused kernel recomputes corners on the fly, keeps each level's 16 KB table in
cache and scatters gradients into per-thread buffers (no atomics), summed at the end.
:func:`encode_pair` encodes two grids (the model's shape grid on all points, its appearance
grid on the first ``nb`` of them) in one pass: corners, weights and entries are computed once.

The library is built, cached and loaded by :mod:`online.model._backend`.
"""

from __future__ import annotations

import numpy as np
import torch

from online.model import _backend
from online.model.hashgrid import GridLayout

__all__ = ["encode", "encode_pair", "forward_raw", "backward_raw"]


class _LayoutArrays:
    """Level tables as C arrays, kept alive alongside the layout."""

    def __init__(self, layout: GridLayout):
        self.scales = np.ascontiguousarray(layout.scales, dtype=np.float32)
        self.res = np.ascontiguousarray(layout.resolutions, dtype=np.int64)
        self.sizes = np.ascontiguousarray(layout.sizes, dtype=np.int64)
        self.offsets = np.ascontiguousarray(layout.offsets, dtype=np.int64)
        self.hashed = np.ascontiguousarray(layout.hashed, dtype=np.uint8)

    def args(self):
        return [
            a.ctypes.data for a in (self.scales, self.res, self.sizes, self.offsets, self.hashed)
        ]


_arrays: dict[GridLayout, _LayoutArrays] = {}


def _layout_args(layout: GridLayout):
    arr = _arrays.get(layout)
    if arr is None:
        arr = _arrays[layout] = _LayoutArrays(layout)
    return arr.args()


def _call(name: str, x, a_in, b_in, a_out, b_out, nb: int, layout: GridLayout) -> None:
    K, N, _ = x.shape
    rc = getattr(_backend.load(), name)(
        _backend.ptr(x),
        _backend.ptr(a_in),
        _backend.ptr(b_in),
        _backend.ptr(a_out),
        _backend.ptr(b_out),
        K,
        N,
        nb,
        layout.n_levels,
        layout.n_features,
        *_layout_args(layout),
        _backend.threads(),
    )
    if rc == -1:
        raise ValueError(f"fast CPU kernel supports 1, 2, 4 or 8 features, got {layout.n_features}")
    if rc != 0:
        raise ValueError(f"nb must be in [0, N={N}], got {nb}")


def forward_raw(
    x: torch.Tensor, pa: torch.Tensor, pb: torch.Tensor | None, nb: int, layout: GridLayout
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """No-autograd kernel call: x (K, N, 3), pa, pb (K, n_params) contiguous float32 CPU →
    (K, N, L·F) features of grid a, (K, nb, L·F) of grid b on the first nb points (or None)."""
    K, N, _ = x.shape
    oa = torch.empty((K, N, layout.n_output), dtype=torch.float32)
    ob = None if pb is None else torch.empty((K, nb, layout.n_output), dtype=torch.float32)
    _call("priorlib_hg_forward2", x, pa, pb, oa, ob, nb, layout)
    return oa, ob


def backward_raw(
    x: torch.Tensor,
    ga: torch.Tensor,
    gb: torch.Tensor | None,
    nb: int,
    layout: GridLayout,
    pshape: torch.Size,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Table gradients of :func:`forward_raw` from the feature gradients ga (K, N, L·F) and
    gb (K, nb, L·F) (contiguous): (K, n_params) each (the second None when gb is None)."""
    da = torch.empty(pshape, dtype=torch.float32)
    db = None if gb is None else torch.empty(pshape, dtype=torch.float32)
    _call("priorlib_hg_backward2", x, ga, gb, da, db, nb, layout)
    return da, db


class _Encode(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor, params: torch.Tensor, layout: GridLayout):
        x = x.detach().contiguous()
        out, _ = forward_raw(x, params.detach().contiguous(), None, 0, layout)
        ctx.save_for_backward(x)
        ctx.layout = layout
        ctx.pshape = params.shape
        return out

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        (x,) = ctx.saved_tensors
        grad, _ = backward_raw(x, grad_out.contiguous(), None, 0, ctx.layout, ctx.pshape)
        return None, grad, None


class _EncodePair(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, pa, pb, nb: int, layout: GridLayout):
        x = x.detach().contiguous()
        oa, ob = forward_raw(x, pa.detach().contiguous(), pb.detach().contiguous(), nb, layout)
        ctx.save_for_backward(x)
        ctx.layout, ctx.nb, ctx.pshape = layout, nb, pa.shape
        return oa, ob

    @staticmethod
    def backward(ctx, ga, gb):
        (x,) = ctx.saved_tensors
        K, N, _ = x.shape
        nf = ctx.layout.n_output
        ga = torch.zeros((K, N, nf)) if ga is None else ga
        gb = torch.zeros((K, ctx.nb, nf)) if gb is None else gb
        da, db = backward_raw(x, ga.contiguous(), gb.contiguous(), ctx.nb, ctx.layout, ctx.pshape)
        return None, da, db, None, None


def encode(x: torch.Tensor, params: torch.Tensor, layout: GridLayout) -> torch.Tensor:
    """Fused CPU hash encoding; same contract as :func:`online.model.hashgrid.encode_reference`.

    Args: x (K, N, 3) float32 CPU in [0, 1] (clamped); params (K, n_params) float32 CPU.
    Returns: (K, N, L·F) float32. Gradients flow to ``params`` only.
    """
    _backend.check_cpu(x, params)
    return _Encode.apply(x, params, layout)


def encode_pair(
    x: torch.Tensor, pa: torch.Tensor, pb: torch.Tensor, nb: int, layout: GridLayout
) -> tuple[torch.Tensor, torch.Tensor]:
    """Two grids of the same layout in one pass: ``(encode(x, pa), encode(x[:, :nb], pb))``.

    Args: x (K, N, 3) float32 CPU in [0, 1] (clamped); pa, pb (K, n_params); 0 ≤ nb ≤ N.
    Returns: (K, N, L·F), (K, nb, L·F) float32. Gradients flow to ``pa`` and ``pb``.
    """
    _backend.check_cpu(x, pa, pb)
    if not 0 <= nb <= x.shape[1]:
        raise ValueError(f"nb must be in [0, N={x.shape[1]}], got {nb}")
    return _EncodePair.apply(x, pa, pb, nb, layout)
