"""CUDA hash encoding: tiny-cuda-nn when installed, else the torch reference on the GPU.

tiny-cuda-nn's ``HashGrid`` encoding has exactly the layout of :mod:`online.model.hashgrid`
(same level scales, table sizes, hash, parameter order), so our flat (K, n_params) tables are
passed to its kernels directly, one object at a time (tcnn has no batched-table encoding; the
K launches are small next to the MLP work). Inputs are padded to tcnn's batch granularity (128).

Not exercised on this project's CI machines (no GPU); ``tests/online/model/test_hashgrid_cuda.py``
(marked ``cuda``) checks it against the reference where a GPU exists.
"""

from __future__ import annotations

import warnings
from functools import cache, lru_cache

import torch

from online.model.hashgrid import GridLayout, encode_reference

__all__ = ["tcnn_available", "encode"]

_GRANULARITY = 128


@lru_cache(maxsize=1)
def _tcnn():
    try:
        import tinycudann as tcnn  # noqa: F401
    except ImportError:
        return None
    return tcnn


def tcnn_available() -> bool:
    """True when the ``tinycudann`` package imports."""
    return _tcnn() is not None


@cache
def _native(layout: GridLayout, device_index: int):
    tcnn = _tcnn()
    cfg = {
        "otype": "HashGrid",
        "n_levels": layout.n_levels,
        "n_features_per_level": layout.n_features,
        "log2_hashmap_size": layout.log2_table_size,
        "base_resolution": layout.base_resolution,
        "per_level_scale": layout.per_level_scale,
        "interpolation": "Linear",
    }
    with torch.cuda.device(device_index):
        enc = tcnn.Encoding(3, cfg, dtype=torch.float32)
    n = int(enc.params.numel())
    if n != layout.n_params:
        raise RuntimeError(f"tiny-cuda-nn grid has {n} parameters, expected {layout.n_params}")
    return enc


def _encode_tcnn(x: torch.Tensor, params: torch.Tensor, layout: GridLayout) -> torch.Tensor:
    from tinycudann.modules import _module_function

    enc = _native(layout, x.device.index or 0)
    K, N, _ = x.shape
    pad = (-N) % _GRANULARITY
    outs = []
    for k in range(K):
        xk = x[k].detach().clamp(0.0, 1.0).float()
        if pad:
            xk = torch.nn.functional.pad(xk, (0, 0, 0, pad))
        out = _module_function.apply(
            enc.native_tcnn_module, xk.contiguous(), params[k].contiguous(), enc.loss_scale
        )
        outs.append(out[:N, : layout.n_output].float())
    return torch.stack(outs)


def encode(x: torch.Tensor, params: torch.Tensor, layout: GridLayout) -> torch.Tensor:
    """Hash encoding on a CUDA device; same contract as
    :func:`online.model.hashgrid.encode_reference` (x (K, N, 3), params (K, n_params))."""
    if x.device.type != "cuda" or params.device.type != "cuda":
        raise ValueError(f"CUDA hash grid needs CUDA tensors, got {x.device} / {params.device}")
    if tcnn_available():
        try:
            return _encode_tcnn(x, params, layout)
        except RuntimeError as exc:  # pragma: no cover - depends on the tcnn build
            _warn(f"tiny-cuda-nn failed ({exc}); using the torch hash grid on the GPU")
    else:
        _warn("tiny-cuda-nn is not installed; using the torch hash grid on the GPU")
    return encode_reference(x, params, layout)


@cache
def _warn(msg: str) -> None:
    warnings.warn(msg, RuntimeWarning, stacklevel=3)
