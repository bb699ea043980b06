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
    with pytest.raises(ValueError, match=r"\(K=2, N, 3\)"):
        m.query(torch.zeros(1, 10, 3))
    with pytest.raises(ValueError, match="empty box"):
        ObjectModel(ModelConfig(), np.zeros(3), np.zeros(3))
