"""AdamW over stacked object models with one step count per object (for online mapping).

The library fit steps all K objects together from step 0, so ``torch.optim.AdamW`` serves it.
Online, objects appear at different frames and are stacked and split again as they come and
go: each object carries its own moments and step count, and a step of the stack must update
every object as its own AdamW would. For a parameter row p of object k with gradient g
(torch's AdamW, decoupled weight decay λ, learning rate η):

    p ← p (1 − η λ)
    m ← β₁ m + (1 − β₁) g,   v ← β₂ v + (1 − β₂) g²,   s_k ← s_k + 1
    p ← p − η / (1 − β₁^{s_k}) · m / (√v / √(1 − β₂^{s_k}) + ε)

with, optionally, a learning rate that decays with the object's own step count
(:class:`LrDecay`; the log-linear decay of nerfstudio's ``ExponentialDecayScheduler`` after a
hold instead of its warm-up): η = η₀ · f(s_k), f(s) = a^{1 − t} · b^{t},
t = clip((s − H) / T, 0, 1), taken at the step being made (s_k after the + 1).

:class:`ObjectOptState` is one object's moments and step; :class:`StackedAdamW` steps a stacked
:class:`~online.model.field.ObjectModel` built from such states and splits them back.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

__all__ = ["LrDecay", "ObjectOptState", "StackedAdamW"]

GRIDS = ("shape_grid", "app_grid")
"""Parameters at the grid learning rate; every other parameter is an MLP's."""


@dataclass(frozen=True)
class LrDecay:
    """f(s) = a^{1 − t} · b^{t}, t = clip((s − H) / T, 0, 1): the learning rate's factor at an
    object's step s — ``start`` (a) up to step ``hold`` (H), then log-linear to ``end`` (b) over
    ``steps`` (T) steps, then ``end``. ``steps`` = 0: a up to H, b after. The default is the
    constant learning rate.

    Hand-worked: a = 2, b = 0.5, H = 100, T = 1000: f(0) = f(100) = 2,
    f(600) = 2^{0.5} · 0.5^{0.5} = 1, f(350) = 2^{0.75} · 0.5^{0.25} = 2^{0.5} ≈ 1.414,
    f(s ≥ 1100) = 0.5."""

    start: float = 1.0
    """a: the factor at step 0."""
    end: float = 1.0
    """b: the factor from step H + T on."""
    steps: int = 0
    """T: steps from a to b."""
    hold: int = 0
    """H: steps at a before the decay starts."""

    @classmethod
    def of(cls, values) -> LrDecay:
        """From (a, b, T) or (a, b, T, H) as written on a command line or in a JSON record."""
        v = list(values)
        if len(v) not in (3, 4):
            raise ValueError(f"LrDecay needs a, b, T[, H]: got {v}")
        return cls(float(v[0]), float(v[1]), *(int(x) for x in v[2:]))

    def __post_init__(self):
        if self.start <= 0 or self.end <= 0 or self.steps < 0 or self.hold < 0:
            raise ValueError(f"LrDecay needs start, end > 0 and steps, hold ≥ 0: got {self}")

    @property
    def constant(self) -> bool:
        """f = 1 at every step (torch's AdamW)."""
        return self.end == 1.0 and (self.start == 1.0 or (self.steps == 0 and self.hold == 0))

    def factor(self, steps: torch.Tensor) -> torch.Tensor:
        """f at each object's step count (any shape, float)."""
        if self.steps == 0:
            return torch.where(steps <= self.hold, self.start, self.end).to(steps.dtype)
        t = ((steps - self.hold) / self.steps).clamp(0.0, 1.0)
        return self.start ** (1.0 - t) * self.end**t


@dataclass
class ObjectOptState:
    """One object's AdamW state: step count and, per parameter name, (m, v) without the K dim."""

    step: int = 0
    moments: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)


class StackedAdamW:
    """AdamW for a stacked model whose objects have their own step counts (module docstring).

    Args:
        model: a stacked ObjectModel (every parameter has the object as its first dimension).
        states: one :class:`ObjectOptState` per object (empty ones for new objects).
        lr_grid, lr_mlp, weight_decay, betas, eps: as ``torch.optim.AdamW`` (paper: 5e-3,
            3.5e-4, 0.1).
        decay: the learning rates' factor by each object's step count (:class:`LrDecay`;
            default: constant, torch's AdamW).
        decayed: per object, whether ``decay`` applies to it (the others keep factor 1);
            None: to all.
    """

    def __init__(
        self,
        model,
        states: list[ObjectOptState],
        lr_grid: float,
        lr_mlp: float,
        weight_decay: float,
        betas=(0.9, 0.999),
        eps: float = 1e-8,
        decay: LrDecay = LrDecay(),
        decayed: list[bool] | None = None,
    ):
        if len(states) != model.K:
            raise ValueError(f"need one state per object: K = {model.K}, got {len(states)}")
        self.model, self.wd, self.betas, self.eps = model, weight_decay, betas, eps
        self.decay = decay
        if decayed is not None and len(decayed) != model.K:
            raise ValueError(f"need one decayed flag per object: K = {model.K}, got {decayed}")
        self.params = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
        self.lr = {n: (lr_grid if n in GRIDS else lr_mlp) for n, _ in self.params}
        dev = next(model.parameters()).device
        self.steps = torch.tensor([s.step for s in states], dtype=torch.float64, device=dev)
        self.decayed = (
            None
            if decay.constant or decayed is None or all(decayed)
            else torch.tensor(decayed, dtype=torch.bool, device=dev)
        )
        self.m, self.v = {}, {}
        for n, p in self.params:
            rows_m, rows_v = [], []
            for s in states:
                m, v = s.moments.get(n, (None, None))
                z = torch.zeros(p.shape[1:], dtype=p.dtype, device=dev)
                rows_m.append(z if m is None else torch.as_tensor(m, device=dev))
                rows_v.append(z if v is None else torch.as_tensor(v, device=dev))
            self.m[n], self.v[n] = torch.stack(rows_m), torch.stack(rows_v)

    def zero_grad(self) -> None:
        for _, p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        """One AdamW step of every object (parameters without a gradient are left alone)."""
        b1, b2 = self.betas
        self.steps += 1
        bc1 = 1.0 - b1**self.steps  # (K,) float64
        bc2_sqrt = torch.sqrt(1.0 - b2**self.steps)
        f = None if self.decay.constant else self.decay.factor(self.steps)  # (K,) float64
        if f is not None and self.decayed is not None:
            f = torch.where(self.decayed, f, torch.ones_like(f))
        if f is not None and f.numel() == 1 and f.device.type == "cpu":
            f = float(f)  # one object on the CPU (its solo step): a number, as the constant rate
        for n, p in self.params:
            if p.grad is None:
                continue
            g, m, v, lr = p.grad, self.m[n], self.v[n], self.lr[n]
            shape = (-1,) + (1,) * (p.dim() - 1)
            if isinstance(f, torch.Tensor):
                lr = lr * f  # (K,)
                p.mul_((1.0 - lr * self.wd).to(p.dtype).view(shape))
            else:
                lr = lr if f is None else lr * f
                p.mul_(1.0 - lr * self.wd)
            m.lerp_(g, 1.0 - b1)
            v.mul_(b2).addcmul_(g, g, value=1.0 - b2)
            step_size = (lr / bc1).to(p.dtype).view(shape)
            denom = (v.sqrt() / bc2_sqrt.to(p.dtype).view(shape)).add_(self.eps)
            p.sub_(step_size * m / denom)

    def states(self) -> list[ObjectOptState]:
        """Each object's state, to keep while the stack is split (numpy copies)."""
        out = []
        for k in range(len(self.steps)):
            mom = {
                n: (self.m[n][k].cpu().numpy().copy(), self.v[n][k].cpu().numpy().copy())
                for n, _ in self.params
            }
            out.append(ObjectOptState(int(self.steps[k]), mom))
        return out
