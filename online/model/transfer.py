"""Carrying a model over into a larger box, so that a box update does not start from scratch.

The paper grows an object's box as its parts are discovered and updates the model "without any
reinitialization" through an interpolation it does not detail. A hash grid's features are tied
to box coordinates u = (x − box_min) / (box_max − box_min), and its levels' cells to the box
size, so the old parameters cannot be reused as they are. Here the new model (fresh, in the new
box) is distilled from the old one where the old one holds information:

    x ~ ½ near the observed surface (observed points + N(0, σ²) per axis, σ = the fit's)
        ½ uniform in the old box                          (points outside the old box dropped)
    L = mean_x |o′(x) − o(x)| + mean_{x : o(x) > ½} |c′(x) − c(x)|₁ / 3

o, c: occupancy and colour of the old model (no gradient), o′, c′: the new model's; ``steps``
AdamW steps at the fit's learning rates. The targets are the old model's own outputs, so the
new model starts where the old one was (measured in the tests: mean |o′ − o| and the extracted
surfaces' distance) and then goes on with the observations.
"""

from __future__ import annotations

import numpy as np
import torch

from online.model.field import ObjectModel
from online.shapes import check_shape

__all__ = ["transfer_model"]


def _points(old: ObjectModel, surface: np.ndarray, n: int, sigma: float, gen: torch.Generator):
    """(1, M, 3) float32 training points (module docstring), M ≤ n, inside the old box."""
    lo = torch.as_tensor(old.box_min, dtype=torch.float32)
    hi = torch.as_tensor(old.box_max, dtype=torch.float32)
    s = torch.as_tensor(np.asarray(surface, np.float32).reshape(-1, 3))
    near = s[torch.randint(len(s), (n // 2,), generator=gen)] if len(s) else s
    near = near + sigma * torch.randn(near.shape, generator=gen)
    uni = lo + (hi - lo) * torch.rand((n - len(near), 3), generator=gen)
    pts = torch.cat([near, uni])
    pts = pts[((pts >= lo) & (pts <= hi)).all(1)]
    return pts[None].to(old.device)


def transfer_model(
    old: ObjectModel,
    new: ObjectModel,
    surface: np.ndarray,
    steps: int = 100,
    n_points: int = 8192,
    sigma: float = 0.05 / 3,
    lr_grid: float = 5e-3,
    lr_mlp: float = 3.5e-4,
    weight_decay: float = 0.1,
    seed: int = 0,
) -> float:
    """Distil single-object model ``old`` into ``new`` (module docstring), in place.

    Args: surface (S, 3) observed surface points (world); the learning rates and weight decay
    are the fit's (paper). Returns the last step's loss.
    """
    surface = np.asarray(surface, np.float32)
    check_shape(surface, ("S", 3), "surface")
    if old.K != 1 or new.K != 1:
        raise ValueError(f"single-object models needed, got K = {old.K} and {new.K}")
    if steps < 0 or n_points < 2:
        raise ValueError(f"steps must be >= 0 and n_points >= 2, got {steps}, {n_points}")
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.AdamW(new.param_groups(lr_grid, lr_mlp, weight_decay))
    loss = torch.zeros(())
    for _ in range(steps):
        x = _points(old, surface, n_points, sigma, gen)
        with torch.no_grad():
            o, c = old.query(x)
        o2, c2 = new.query(x)
        solid = o[0] > 0.5
        loss = (o2 - o).abs().mean()
        if solid.any():
            loss = loss + (c2[0, solid] - c[0, solid]).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return float(loss.detach())
