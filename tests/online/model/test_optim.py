"""StackedAdamW: torch's AdamW per object, with per-object step counts across stack / split."""

from __future__ import annotations

import numpy as np
import torch

from online.model.config import ModelConfig
from online.model.field import ObjectModel
from online.model.optim import ObjectOptState, StackedAdamW

LR = dict(lr_grid=5e-3, lr_mlp=3.5e-4, weight_decay=0.1)


def _model(seed: int, K: int = 1) -> ObjectModel:
    cfg = ModelConfig(log2_table_size=8, n_levels=4)
    lo = np.tile([[0.0, 0.0, 0.0]], (K, 1))
    m = ObjectModel(cfg, lo, lo + 1.0, backend="torch", seed=seed)
    with torch.no_grad():  # non-trivial grids, so weight decay and moments matter
        g = torch.Generator().manual_seed(seed)
        for p in (m.shape_grid, m.app_grid):
            p.copy_(torch.randn(p.shape, generator=g) * 0.1)
    return m


def _grads(model, step: int, obj_seed: int) -> None:
    g = torch.Generator().manual_seed(1000 * obj_seed + step)
    for _, p in model.named_parameters():
        p.grad = torch.randn(p.shape, generator=g)


def test_one_object_matches_torch_adamw():
    a, b = _model(0), _model(0)
    ref = torch.optim.AdamW(a.param_groups(**LR), betas=(0.9, 0.999), eps=1e-8)
    opt = StackedAdamW(b, [ObjectOptState()], **LR)
    for s in range(6):
        _grads(a, s, 0)
        _grads(b, s, 0)
        ref.step()
        opt.step()
    for (n, p), (_, q) in zip(a.named_parameters(), b.named_parameters()):
        torch.testing.assert_close(q, p, rtol=1e-6, atol=1e-7, msg=n)
    assert opt.states()[0].step == 6


def test_objects_joining_later_step_as_if_alone():
    """Object A steps 4 times alone; then B (new) joins the stack for 3 steps. Each ends as its
    own torch AdamW would: A after 7 steps, B after 3 — per-object bias corrections."""
    A, B = _model(1), _model(2)
    refA, refB = _model(1), _model(2)
    optA = torch.optim.AdamW(refA.param_groups(**LR))
    optB = torch.optim.AdamW(refB.param_groups(**LR))
    solo = StackedAdamW(A, [ObjectOptState()], **LR)
    for s in range(4):
        _grads(A, s, 1)
        solo.step()
        _grads(refA, s, 1)
        optA.step()
    stack = ObjectModel.stack([A, B])
    opt = StackedAdamW(stack, solo.states() + [ObjectOptState()], **LR)
    for s in range(3):
        ga, gb = _model(1), _model(2)
        _grads(ga, 4 + s, 1)
        _grads(gb, s, 2)
        for (_, p), (_, pa), (_, pb) in zip(
            stack.named_parameters(), ga.named_parameters(), gb.named_parameters()
        ):
            p.grad = torch.cat([pa.grad, pb.grad])
        opt.step()
        _grads(refA, 4 + s, 1)
        optA.step()
        _grads(refB, s, 2)
        optB.step()
    outA, outB = stack.split()
    for ref, out in ((refA, outA), (refB, outB)):
        for (n, p), (_, q) in zip(ref.named_parameters(), out.named_parameters()):
            torch.testing.assert_close(q, p, rtol=1e-6, atol=1e-7, msg=n)
    assert [s.step for s in opt.states()] == [7, 3]
