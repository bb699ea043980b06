"""A PNG contact sheet of all views, for people: colour | depth | mask for each view."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from online.atomic import atomic_path
from online.views import ViewSet


def depth_to_gray(depth: np.ndarray) -> np.ndarray:
    """(H, W) z-depth → (H, W) float in [0, 1]: near = 1, far = 0.2, nothing = 0.

    ``g = 1 − 0.8 (z − z_min) / (z_max − z_min)`` over the pixels with z > 0.
    """
    valid = depth > 0
    out = np.zeros(depth.shape, np.float32)
    if valid.any():
        lo, hi = float(depth[valid].min()), float(depth[valid].max())
        out[valid] = 1.0 - 0.8 * (depth[valid] - lo) / max(hi - lo, 1e-12)
    return out


def _tile(img: np.ndarray, size: int) -> np.ndarray:
    """(H, W, 3) float [0, 1] → (size, size, 3) uint8 (box-filtered resize)."""
    from PIL import Image

    u8 = np.clip(np.round(img * 255.0), 0, 255).astype(np.uint8)
    return np.asarray(Image.fromarray(u8).resize((size, size), Image.Resampling.BOX))


def contact_sheet(views: ViewSet, tile: int = 96, per_row: int = 4, gap: int = 2) -> np.ndarray:
    """All views as a grid of (colour | depth | mask) triplets. Returns (H, W, 3) uint8."""
    if tile < 4 or per_row < 1:
        raise ValueError(f"tile must be >= 4 and per_row >= 1, got {tile}, {per_row}")
    n = views.n_views
    rows = (n + per_row - 1) // per_row
    cell_w = 3 * tile + 2 * gap
    W = per_row * cell_w + (per_row - 1) * 3 * gap
    H = rows * tile + (rows - 1) * gap
    sheet = np.full((H, W, 3), 40, np.uint8)
    step = max(1, min(views.hw) // (2 * tile))  # subsample first: the sheet is a preview
    for i in range(n):
        r, c = divmod(i, per_row)
        y, x = r * (tile + gap), c * (cell_w + 3 * gap)
        gray = depth_to_gray(views.depth[i, ::step, ::step])
        parts = (
            views.color_float(i)[::step, ::step],
            np.repeat(gray[..., None], 3, axis=2),
            np.repeat(views.mask[i, ::step, ::step, None].astype(np.float32), 3, axis=2),
        )
        for k, img in enumerate(parts):
            x0 = x + k * (tile + gap)
            sheet[y : y + tile, x0 : x0 + tile] = _tile(img, tile)
    return sheet


def write_contact_sheet(path: str | Path, views: ViewSet, tile: int = 96) -> None:
    """Write :func:`contact_sheet` as a PNG, atomically."""
    from PIL import Image

    img = Image.fromarray(contact_sheet(views, tile=tile))
    with atomic_path(path) as tmp:
        img.save(tmp, format="PNG")
