"""The object model: boxes, stacking, queries, rendering of views."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from online.model.config import ModelConfig
from online.model.field import ObjectModel, box_from_points


def test_box_margin_and_min_pad():
    cfg = ModelConfig()
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 0.0]])
    lo, hi = box_from_points(pts, cfg)
    np.testing.assert_allclose(lo, [-0.05, -0.1, -0.01])
    np.testing.assert_allclose(hi, [1.05, 2.1, 0.01])  # flat in z: 1 cm pad


def _model(K=2, seed=0):
    lo = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])[:K]
    return ObjectModel(ModelConfig(), lo, lo + 0.5, backend="cpu", seed=seed)


def test_stack_split_roundtrip_and_batched_query_equals_single():
    m = _model()
    with torch.no_grad():
        for p in m.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    a, b = m.split()
    assert a.K == 1 and np.allclose(b.box_min, [1, 1, 1]) and np.allclose(b.box_max, [1.5] * 3)
    pts = torch.rand(2, 300, 3) * 0.5 + torch.tensor([[[0.0] * 3], [[1.0] * 3]])
    occ, col = m.query(pts)
    o_a, c_a = a.query(pts[:1])
    o_b, c_b = b.query(pts[1:])
    torch.testing.assert_close(occ, torch.cat([o_a, o_b]))
    torch.testing.assert_close(col, torch.cat([c_a, c_b]))
    again = ObjectModel.stack([a, b])
    torch.testing.assert_close(again.query(pts)[0], occ)
    with pytest.raises(ValueError, match="for one object"):
        _ = m.box_min


def _perturbed(cfg, K, seed=1):
    lo = np.arange(3 * K, dtype=np.float64).reshape(K, 3) * 0.1
    m = ObjectModel(cfg, lo, lo + np.array([0.3, 0.4, 0.5]), backend="torch", seed=seed)
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in m.parameters():
            p.add_(torch.randn(p.shape, generator=g) * 0.2)
    pts = (
        torch.rand(K, 3000, 3, generator=g) * 0.7
        - 0.1
        + torch.tensor(lo, dtype=torch.float32)[:, None]
    )
    return m, pts


@pytest.mark.parametrize(
    "cfg, K, n_color, objs",
    [
        (ModelConfig(), 1, 1800, slice(None)),
        (ModelConfig(), 3, None, slice(None)),
        (ModelConfig(), 3, 1800, slice(1, 3)),  # a chunk of a stack, as batched CPU fitting
        (ModelConfig(color_uses_shape=False, occ_layers=2, hidden=16), 2, 1000, slice(None)),
        (ModelConfig(color_layers=0, n_features=4, n_levels=6), 1, 3000, slice(None)),
    ],
)
def test_fast_cpu_query_matches_reference_outputs_and_gradients(cfg, K, n_color, objs):
    """The fused CPU path (both grids in one pass, both heads in one node with a hand-written
    backward) gives the reference's occupancy, colour and gradients of every parameter."""
    m, pts = _perturbed(cfg, K)
    pts = pts[objs]
    g = torch.Generator().manual_seed(7)
    w_occ = torch.randn(pts.shape[:2], generator=g)
    n = pts.shape[1] if n_color is None else n_color
    w_col = torch.randn((pts.shape[0], n, 3), generator=g)
    res = {}
    for be in ("torch", "cpu"):
        m.backend = be
        m.zero_grad()
        occ, col = m.query(pts, n_color=n_color, objs=objs)
        ((occ * w_occ).sum() + (col * w_col).sum()).backward()
        res[be] = occ.detach(), col.detach(), {k: p.grad.clone() for k, p in m.named_parameters()}
    assert m.backend == "cpu"
    torch.testing.assert_close(res["cpu"][0], res["torch"][0])
    torch.testing.assert_close(res["cpu"][1], res["torch"][1])
    for k, ref in res["torch"][2].items():
        torch.testing.assert_close(res["cpu"][2][k], ref, rtol=1e-4, atol=1e-5, msg=k)
        assert ref.abs().sum() > 0 or k.startswith(("shape_grid", "app_grid")), k
    grads = res["torch"][2]
    assert grads["app_grid"].abs().sum() > 0 and grads["shape_grid"].abs().sum() > 0


def test_fast_cpu_occupancy_only_matches_reference():
    m, pts = _perturbed(ModelConfig(), 2)
    ref = m.occupancy(pts)
    (g_ref,) = torch.autograd.grad(ref.sum(), m.shape_grid)
    m.backend = "cpu"
    fast = m.occupancy(pts)
    (g_fast,) = torch.autograd.grad(fast.sum(), m.shape_grid)
    torch.testing.assert_close(fast, ref)
    torch.testing.assert_close(g_fast, g_ref, rtol=1e-4, atol=1e-6)


def test_occupancy_zero_outside_box_and_initially_low():
    m = _model(1)
    inside = torch.rand(1, 1000, 3) * 0.5
    outside = inside + 0.6
    assert m.occupancy(outside).abs().max() == 0
    o = m.occupancy(inside)
    assert 0.02 < o.mean() < 0.1  # sigmoid(−3) at init: transmittance not saturated


def test_same_seed_same_init_for_every_stacked_object():
    m = _model(2, seed=5)
    torch.testing.assert_close(m.shape_grid[0], m.shape_grid[1])
    assert not torch.equal(_model(1, seed=6).shape_grid[0], m.shape_grid[0])


def test_render_view_shapes_and_empty_outside(bunny_fit, bunny_views):
    m = bunny_fit.model
    K, T = bunny_views.K[5], bunny_views.T_world_cam[5]
    out = m.render_view(K, T, 96, 96, n_samples=64)
    assert out["color"].shape == (96, 96, 3) and out["depth"].shape == (96, 96)
    gt = bunny_views.mask[5]
    assert ((out["mask"] > 0.5) == gt).mean() > 0.95
    err = np.abs(out["depth"] - bunny_views.depth[5])[gt & (out["mask"] > 0.5)]
    assert np.median(err) < 0.005


def test_bad_shapes():
    m = _model(2)
    with pytest.raises(ValueError, match=r"points must be \(2, N, 3\), got \(1, 10, 3\)"):
        m.query(torch.zeros(1, 10, 3))
    with pytest.raises(ValueError, match="empty box"):
        ObjectModel(ModelConfig(), np.zeros(3), np.zeros(3))
