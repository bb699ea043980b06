"""Multiresolution hash encoding (Instant-NGP / tiny-cuda-nn layout), pure-torch reference.

Level l (0 ≤ l < L) of a grid with base resolution N_min and per-level scale b has

    scale_l = 2^(l · log2 b) · N_min − 1          (float32, as tiny-cuda-nn)
    res_l   = ceil(scale_l) + 1
    T_l     = min(next_multiple(res_l³, 8), T)     entries (T = 2^log2_table_size)

and a table of T_l × F features. An input x ∈ [0, 1]³ maps to ``pos = x · scale_l + 0.5``;
``g = floor(pos)`` and ``f = pos − g`` give the 8 corners c = g + δ (δ ∈ {0, 1}³) and the
trilinear weights ``w_c = Π_d (δ_d ? f_d : 1 − f_d)``. The corner's entry is

    dense  (res_l³ ≤ T_l):  (c_x + c_y · res_l + c_z · res_l²) mod T_l
    hashed (res_l³ > T_l):  (c_x · 1 ⊕ c_y · 2654435761 ⊕ c_z · 805459861 mod 2³²) mod T_l

and the level's output is ``Σ_c w_c · table_l[entry_c]`` (F features). The encoding is the
concatenation of the L levels, level-major: ``out[..., l · F + f]``. Parameters of all levels
are one flat vector (level-major, then entry, then feature), exactly tiny-cuda-nn's layout, so
tables can be moved between the implementations.

This module is the ground truth the fast paths (:mod:`online.model.hashgrid_cpu`,
:mod:`online.model.hashgrid_cuda`) are tested against; the model picks one (:func:`online.model.field.resolve_backend`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from online.model.config import ModelConfig
from online.shapes import check_shape

__all__ = ["GridLayout", "encode_reference", "init_params", "level_table", "check_inputs"]

PRIMES = (1, 2654435761, 805459861)


@dataclass(frozen=True)
class GridLayout:
    """Level geometry of one hash grid (shared by all implementations)."""

    n_levels: int
    """L."""
    n_features: int
    """F."""
    log2_table_size: int
    """log2 T."""
    base_resolution: int
    """N_min."""
    per_level_scale: float
    """b."""

    @classmethod
    def from_config(cls, cfg: ModelConfig) -> GridLayout:
        return cls(
            cfg.n_levels,
            cfg.n_features,
            cfg.log2_table_size,
            cfg.base_resolution,
            float(cfg.per_level_scale),
        )

    @property
    def scales(self) -> np.ndarray:
        """(L,) float32 ``2^(l · log2 b) · N_min − 1``."""
        log2b = np.float32(np.log2(np.float32(self.per_level_scale)))
        lv = np.arange(self.n_levels, dtype=np.float32)
        return (np.exp2(lv * log2b) * np.float32(self.base_resolution) - np.float32(1.0)).astype(
            np.float32
        )

    @property
    def resolutions(self) -> np.ndarray:
        """(L,) int64 ``ceil(scale) + 1``."""
        return np.ceil(self.scales).astype(np.int64) + 1

    @property
    def sizes(self) -> np.ndarray:
        """(L,) int64 entries per level ``min(next_multiple(res³, 8), T)``."""
        t = 1 << self.log2_table_size
        dense = self.resolutions.astype(np.float64) ** 3
        dense = np.minimum(dense, 2.0**40)
        dense = (np.ceil(dense / 8.0) * 8.0).astype(np.int64)
        return np.minimum(dense, t)

    @property
    def hashed(self) -> np.ndarray:
        """(L,) bool: level uses the hash (its dense grid does not fit its table)."""
        return self.resolutions.astype(np.float64) ** 3 > self.sizes

    @property
    def offsets(self) -> np.ndarray:
        """(L + 1,) int64 first entry of each level in the flat table (in entries, not floats)."""
        return np.concatenate([[0], np.cumsum(self.sizes)]).astype(np.int64)

    @property
    def n_params(self) -> int:
        """Parameters of one grid: Σ T_l · F."""
        return int(self.offsets[-1]) * self.n_features

    @property
    def n_output(self) -> int:
        """L · F."""
        return self.n_levels * self.n_features


def check_inputs(x: torch.Tensor, params: torch.Tensor, layout: GridLayout) -> None:
    check_shape(x, ("K", "N", 3), "x")
    check_shape(params, (x.shape[0], layout.n_params), "params")


def _corner_index(c: torch.Tensor, res: int, size: int, hashed: bool) -> torch.Tensor:
    """Entries of integer corners ``c`` (..., 3) int64 in one level. Returns (...,) int64."""
    if hashed:
        h = (c[..., 0] * PRIMES[0]) ^ (c[..., 1] * PRIMES[1]) ^ (c[..., 2] * PRIMES[2])
        h = h & 0xFFFFFFFF
    else:
        h = c[..., 0] + c[..., 1] * res + c[..., 2] * (res * res)
    return h % size


def encode_reference(x: torch.Tensor, params: torch.Tensor, layout: GridLayout) -> torch.Tensor:
    """Pure-torch hash encoding of K grids (differentiable in ``params``; not in ``x``).

    Args:
        x: (K, N, 3) float32 in [0, 1] (clamped).
        params: (K, n_params) float32 flat tables.
    Returns: (K, N, L·F) float32.
    """
    check_inputs(x, params, layout)
    K, N, _ = x.shape
    F = layout.n_features
    x = x.detach().clamp(0.0, 1.0)
    E = int(layout.offsets[-1])
    table = params.reshape(K * E, F)
    obj_base = (torch.arange(K, device=x.device) * E).view(K, 1, 1)
    bits = torch.tensor(
        [[(c >> d) & 1 for d in range(3)] for c in range(8)], device=x.device, dtype=torch.int64
    )  # (8, 3)
    outs = []
    for lv in range(layout.n_levels):
        scale = float(layout.scales[lv])
        pos = x * scale + 0.5
        g = torch.floor(pos)
        f = pos - g  # (K, N, 3)
        corners = g.to(torch.int64).unsqueeze(2) + bits  # (K, N, 8, 3)
        idx = _corner_index(
            corners, int(layout.resolutions[lv]), int(layout.sizes[lv]), bool(layout.hashed[lv])
        )
        idx = idx + int(layout.offsets[lv]) + obj_base  # (K, N, 8)
        fw = torch.where(bits.bool(), f.unsqueeze(2), 1.0 - f.unsqueeze(2))  # (K, N, 8, 3)
        w = fw[..., 0] * fw[..., 1] * fw[..., 2]  # (K, N, 8)
        feats = table[idx.reshape(-1)].reshape(K, N, 8, F)
        outs.append((w.unsqueeze(-1) * feats).sum(dim=2))
    return torch.cat(outs, dim=-1)


def init_params(
    K: int, layout: GridLayout, scale: float, generator: torch.Generator | None = None
) -> torch.Tensor:
    """(K, n_params) float32 uniform in ±scale (tiny-cuda-nn's initialisation)."""
    u = torch.rand((K, layout.n_params), generator=generator, dtype=torch.float32)
    return (u * 2.0 - 1.0) * scale


def level_table(params: torch.Tensor, layout: GridLayout, level: int) -> torch.Tensor:
    """View of one level's table: (K, T_l, F)."""
    K = params.shape[0]
    F = layout.n_features
    a, b = int(layout.offsets[level]), int(layout.offsets[level + 1])
    return params.reshape(K, -1, F)[:, a:b]
