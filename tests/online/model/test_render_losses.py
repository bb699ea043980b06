"""Equations (1)–(6) on hand-computed rays."""

from __future__ import annotations

import pytest
import torch

from online.model.losses import ray_losses, total_loss
from online.model.render import composite, surface_bracket, surface_depth, termination_weights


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


def test_surface_depth_by_hand():
    """One ray along +z, samples at t = 0, 1, 2, 3; the field's occupancy ramps from 0 at
    t = 1.2 to 1 at 1.8 (crossing ½ at 1.5), so the samples read 0, 0, 1, 1. Eq. 2 puts the
    depth at the first sample inside, 2 (half a spacing behind). The bracket is [1, 2]; the
    first regula-falsi point, 1.5, reads exactly ½, so the depth is 1.5. A second ray never
    reaches ½ (0.2 everywhere) and keeps its fallback."""

    def ramp(p):
        return ((p[..., 2] - 1.2) / 0.6).clamp(0.0, 1.0)

    t = torch.tensor([[[0.0, 1.0, 2.0, 3.0], [0.0, 1.0, 2.0, 3.0]]])
    occ = torch.tensor([[[0.0, 0.0, 1.0, 1.0], [0.2, 0.2, 0.2, 0.2]]])
    assert float(composite(occ[:, :1], t[:, :1])["depth"]) == 2.0
    has, ta, oa, tb, ob = surface_bracket(occ, t)
    assert has.tolist() == [[True, False]]
    assert (float(ta[0, 0]), float(oa[0, 0]), float(tb[0, 0]), float(ob[0, 0])) == (1, 0, 2, 1)
    o = torch.zeros(1, 2, 3)
    d = torch.tensor([[[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]])
    fallback = torch.tensor([[7.0, 7.0]])
    for steps in (0, 1, 3):
        z = surface_depth(ramp, o, d, occ, t, fallback, steps=steps)
        assert torch.allclose(z, torch.tensor([[1.5, 7.0]])), (steps, z)

    # a curved ramp (occupancy (t − 1)², crossing ½ at 1 + √½): linear interpolation alone
    # says 1.5, three regula-falsi steps come within 1 mm of 1.7071
    def curved(p):
        return ((p[..., 2] - 1.0).clamp(0.0, 1.0)) ** 2

    occ2 = curved(o[:, :1, None, :] + d[:, :1, None, :] * t[:, :1, :, None])
    z0 = surface_depth(curved, o[:, :1], d[:, :1], occ2, t[:, :1], fallback[:, :1], steps=0)
    z3 = surface_depth(curved, o[:, :1], d[:, :1], occ2, t[:, :1], fallback[:, :1], steps=3)
    assert abs(float(z0) - 1.5) < 1e-6 and abs(float(z3) - (1 + 0.5**0.5)) < 1e-3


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
    # vMAP's reduction (FitConfig.loss_mean = "masked"): colour and depth over the one mask-1
    # ray, the mask loss still over both: 5 · 0.75 + 1 · 0.5 / 0.5001 + 10 · 0.325
    total, _ = total_loss([{k: v[None] for k, v in L.items()}], 5.0, 1.0, 10.0, torch.tensor([1]))
    assert total.item() == pytest.approx(5 * 0.75 + 0.5 / 0.5001 + 10 * 0.325, rel=1e-5)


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
    with pytest.raises(ValueError, match=r"t must be \(4, 3\), got \(4, 2\)"):
        composite(torch.zeros(4, 3), torch.zeros(4, 2))
    with pytest.raises(ValueError, match=r"color must be \(4, 3, 3\), got \(4, 3\)"):
        composite(torch.zeros(4, 3), torch.zeros(4, 3), torch.zeros(4, 3))


def _rays(K, R, S, seed, saturate=False):
    g = torch.Generator().manual_seed(seed)
    occ = torch.rand(K, R, S, generator=g) * 0.8
    if saturate:  # o = 1 and o = 0 exactly, where the cumprod gradient needs care
        occ[:, :5, 2] = 1.0
        occ[:, 5:10] = 0.0
    t = (torch.rand(K, R, S, generator=g) + 0.5).sort(-1).values
    col = torch.rand(K, R, S, 3, generator=g)
    C = torch.rand(K, R, 3, generator=g)
    D = torch.rand(K, R, generator=g) + 0.7
    M = (torch.rand(K, R, generator=g) > 0.3).float()
    return occ, t, col, C, D, M


@pytest.mark.parametrize("with_color, saturate", [(True, False), (False, False), (True, True)])
def test_fused_cpu_render_losses_match_reference(with_color, saturate):
    """The fused per-ray kernel (fast CPU fit path) = eqs. (1)–(6) of the reference, outputs and
    gradients w.r.t. occupancy and colour."""
    from online.model.render_cpu import ray_losses_fused

    occ, t, col, C, D, M = _rays(
        2, 700, 14, seed=int(with_color) + 2 * int(saturate), saturate=saturate
    )
    col = col if with_color else None
    g = torch.Generator().manual_seed(9)
    up = {k: torch.randn(2, 700, generator=g) for k in ("color", "depth", "mask")}
    res = []
    for fused in (False, True):
        o = occ.clone().requires_grad_()
        c = col.clone().requires_grad_() if col is not None else None
        if fused:
            L = ray_losses_fused(o, t, c, C, D, M, 1e-4)
        else:
            L = ray_losses(composite(o, t, c), C, D, M)
        loss = sum((L[k] * up[k]).sum() for k in up)
        grads = torch.autograd.grad(loss, [o] + ([c] if c is not None else []))
        res.append(({k: v.detach() for k, v in L.items()}, grads))
    (ref, g_ref), (fast, g_fast) = res
    for k in ref:
        torch.testing.assert_close(fast[k], ref[k], msg=k)
    for a, b in zip(g_fast, g_ref):
        assert torch.isfinite(a).all()
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    assert g_ref[0].abs().sum() > 0
