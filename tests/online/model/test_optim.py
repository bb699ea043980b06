"""StackedAdamW: torch's AdamW per object, with per-object step counts across stack / split."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from online.model.config import ModelConfig
from online.model.field import ObjectModel
from online.model.optim import LrDecay, ObjectOptState, StackedAdamW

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


def test_lr_decay_hand_worked():
    """a = 2, b = 0.5, H = 100, T = 1000: f = 2 up to 100, 2^{0.75} 0.5^{0.25} = √2 at 350,
    2^{0.5} 0.5^{0.5} = 1 at 600, 0.5 from 1100 on; T = 0: a up to H, b after."""
    s = torch.tensor([0.0, 100, 350, 600, 1100, 5000], dtype=torch.float64)
    f = LrDecay(2.0, 0.5, 1000, 100).factor(s)
    torch.testing.assert_close(f, torch.tensor([2, 2, 2**0.5, 1, 0.5, 0.5], dtype=torch.float64))
    step = LrDecay(3.0, 0.5, 0, 10).factor(torch.tensor([10.0, 11.0], dtype=torch.float64))
    assert step.tolist() == [3.0, 0.5]
    assert LrDecay().constant and LrDecay(2.0, 1.0, 0, 0).constant
    assert not LrDecay(2.0, 1.0, 0, 5).constant and not LrDecay(1.0, 0.5, 10).constant
    for bad in ((0.0, 1.0, 1), (1.0, -1.0, 1), (1.0, 1.0, -1), (1.0, 1.0, 1, -2)):
        with pytest.raises(ValueError, match="LrDecay"):
            LrDecay(*bad)


def test_decay_matches_torch_adamw_with_its_rate_set_per_step():
    """Two stacked objects, A 3 steps older than B, decay (3, 0.5, T = 4, H = 2): each ends as
    torch's AdamW whose learning rates are set to η₀ f(s) before its step s (1-based, its own
    count); a third object with ``decayed`` False ends as the constant-rate AdamW."""
    decay = LrDecay(3.0, 0.5, 4, 2)
    A, B, C = _model(1), _model(2), _model(3)
    refs = [_model(1), _model(2), _model(3)]
    opts = [torch.optim.AdamW(r.param_groups(**LR)) for r in refs]
    base = [[g["lr"] for g in o.param_groups] for o in opts]
    solo = StackedAdamW(A, [ObjectOptState()], **LR, decay=decay)
    for s in range(3):
        _grads(A, s, 1)
        solo.step()
    stack = ObjectModel.stack([A, B, C])
    states = solo.states() + [ObjectOptState(), ObjectOptState()]
    opt = StackedAdamW(stack, states, **LR, decay=decay, decayed=[True, True, False])
    for s in range(7):
        gs = [_model(k) for k in (1, 2, 3)]
        _grads(gs[0], 3 + s, 1)
        _grads(gs[1], s, 2)
        _grads(gs[2], s, 3)
        for p, *q in zip(stack.parameters(), *(g.parameters() for g in gs)):
            p.grad = torch.cat([x.grad for x in q])
        opt.step()
    for k, (ref, o, lr0) in enumerate(zip(refs, opts, base)):
        n = 10 if k == 0 else 7
        for s in range(n):
            f = 1.0 if k == 2 else float(decay.factor(torch.tensor(s + 1.0)))
            for g, lr in zip(o.param_groups, lr0):
                g["lr"] = lr * f
            _grads(ref, s, k + 1)
            o.step()
    for ref, out in zip(refs, stack.split()):
        for (n, p), (_, q) in zip(ref.named_parameters(), out.named_parameters()):
            torch.testing.assert_close(q, p, rtol=1e-6, atol=1e-7, msg=n)


def test_lr_decay_of_a_command_line_or_json_record():
    assert LrDecay.of(["3", "0.5", "800", "400"]) == LrDecay(3.0, 0.5, 800, 400)
    assert LrDecay.of([2.0, 1.0, 10.0]) == LrDecay(2.0, 1.0, 10, 0)
    with pytest.raises(ValueError, match="a, b, T"):
        LrDecay.of([1.0, 1.0])
