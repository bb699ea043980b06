"""Equations (1)–(6) on hand-computed rays."""

from __future__ import annotations

import pytest
import torch

from online.model.losses import ray_losses, total_loss
from online.model.render import composite, termination_weights


def test_termination_weights_eq1():
    occ = torch.tensor([[0.5, 0.5, 1.0, 0.3]])
    w = termination_weights(occ)
    torch.testing.assert_close(w, torch.tensor([[0.5, 0.25, 0.25, 0.0]]))


def test_composite_eq2_eq3():
    occ = torch.tensor([0.5, 0.5])
    t = torch.tensor([1.0, 2.0])
    c = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    out = composite(occ, t, c)
    # w = [0.5, 0.25]; D = 0.5 + 0.5 = 1.0; M = 0.75; V = 0.5·0 + 0.25·1 = 0.25
    assert out["depth"].item() == pytest.approx(1.0)
    assert out["mask"].item() == pytest.approx(0.75)
    assert out["var"].item() == pytest.approx(0.25)
    torch.testing.assert_close(out["color"], torch.tensor([0.5, 0.25, 0.0]))


def test_losses_eq4_to_eq6():
    rend = {
        "color": torch.tensor([[0.5, 0.25, 0.0], [0.2, 0.2, 0.2]]),
        "depth": torch.tensor([1.0, 0.3]),
        "mask": torch.tensor([0.75, 0.4]),
        "var": torch.tensor([0.25, 0.01]),
    }
    color = torch.tensor([[1.0, 0.0, 0.0], [0.9, 0.9, 0.9]])
    depth = torch.tensor([1.5, 0.0])
    mask = torch.tensor([1.0, 0.0])
    L = ray_losses(rend, color, depth, mask, var_eps=1e-4)
    torch.testing.assert_close(L["color"], torch.tensor([0.5 + 0.25 + 0.0, 0.0]))
    torch.testing.assert_close(L["depth"], torch.tensor([0.5 / (0.5 + 1e-4), 0.0]))
    torch.testing.assert_close(L["mask"], torch.tensor([0.25, 0.4]))
    total, logs = total_loss([{k: v[None] for k, v in L.items()}], 5.0, 1.0, 10.0)
    expect = 5 * 0.375 + 1 * (0.5 / 0.5001) / 2 + 10 * 0.325
    assert total.item() == pytest.approx(expect, rel=1e-5)
    assert logs["total"].shape == (1,)


def test_depth_loss_does_not_backprop_through_variance():
    occ = torch.tensor([0.3, 0.6, 0.9], requires_grad=True)
    t = torch.tensor([1.0, 1.1, 1.2])
    out = composite(occ, t, None)
    L = ray_losses(out, torch.zeros(3), torch.tensor(1.15), torch.tensor(1.0))
    (g,) = torch.autograd.grad(L["depth"], occ)
    # the same gradient with the variance replaced by its (constant) value
    occ2 = occ.detach().clone().requires_grad_()
    out2 = composite(occ2, t, None)
    std = out["var"].detach().sqrt() + 1e-4
    (g2,) = torch.autograd.grad((1.15 - out2["depth"]).abs() / std, occ2)
    torch.testing.assert_close(g, g2)


def test_saturated_occupancy_has_finite_gradients():
    occ = torch.tensor([[1.0, 1.0, 0.2]], requires_grad=True)
    out = composite(occ, torch.tensor([[1.0, 2.0, 3.0]]), torch.rand(1, 3, 3))
    (out["depth"] + out["mask"] + out["color"].sum()).sum().backward()
    assert torch.isfinite(occ.grad).all()


def test_shape_errors():
    with pytest.raises(ValueError, match="same shape"):
        composite(torch.zeros(4, 3), torch.zeros(4, 2))
    with pytest.raises(ValueError, match="color must be"):
        composite(torch.zeros(4, 3), torch.zeros(4, 3), torch.zeros(4, 3))
