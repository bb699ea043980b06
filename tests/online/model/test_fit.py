"""Fitting: quality against the object's own mesh, batched = one by one, seeding."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from online.model.config import FitConfig, ModelConfig
from online.model.fitting import fit_object, fit_objects, split_views


@pytest.mark.slow
def test_fitted_bunny_meets_the_quality_targets(bunny_fit, bunny):
    """Issue 4: accuracy ≤ 0.5 cm, completion ≤ 0.5 cm, CR@1cm ≥ 90 % (5 mm marching cubes),
    here at reduced settings (250 steps × 2048 rays, 40 views of 96²)."""
    from online.model.extract import extract_mesh
    from pipeline.evaluation.metrics import mesh_metrics

    mesh = extract_mesh(bunny_fit.model, voxel=0.005)
    m = mesh_metrics(mesh, bunny, n_points=10000, seed=0)
    assert m["accuracy_cm"] <= 0.5, m
    assert m["completion_cm"] <= 0.5, m
    assert m["cr_1cm"] >= 90.0, m
    rep = bunny_fit.report
    held = rep["heldout"]
    assert held["views"] and held["depth_median_cm"] < 0.5 and held["mask_acc"] > 0.93, held
    curve = rep["loss_curve"]
    assert curve[-1]["total"] < 0.3 * curve[0]["total"]
    assert rep["backend"] == "cpu" and rep["steps"] == 250


def test_split_views_holds_out_evenly():
    fit, held = split_views(40, 2)
    assert held.tolist() == [13, 26] and len(fit) == 38
    assert len(split_views(3, 2)[1]) == 0


def test_batched_fit_equals_one_by_one(bunny_views):
    """K = 2 stacked objects follow the same trajectories as two separate fits."""
    vs = bunny_views
    other = type(vs)(
        vs.color[::-1].copy(),
        vs.depth[::-1].copy(),
        vs.mask[::-1].copy(),
        vs.K[::-1].copy(),
        vs.T_world_cam[::-1].copy(),
    )
    cfg = FitConfig(steps=15, rays=512, holdout_views=0, backend="cpu")
    both = fit_objects([vs, other], ModelConfig(), cfg, progress=False)
    alone = [fit_object(v, ModelConfig(), cfg, progress=False) for v in (vs, other)]
    chunked = fit_objects(  # one object per pass, gradients accumulated, one optimiser step
        [vs, other], ModelConfig(), FitConfig(**{**cfg.__dict__, "batch_chunk": 1}), progress=False
    )
    for c, a in zip(chunked, alone):
        for k, v in a.model.object_state(0).items():
            np.testing.assert_allclose(c.model.object_state(0)[k], v, rtol=1e-3, atol=2e-5)
    for b, a in zip(both, alone):
        sb, sa = b.model.object_state(0), a.model.object_state(0)
        for k in sa:
            np.testing.assert_allclose(sb[k], sa[k], rtol=1e-3, atol=2e-5, err_msg=k)
        assert b.report["batch_k"] == 2 and a.report["batch_k"] == 1
    # different data → different models (the test can fail)
    assert not np.allclose(
        both[0].model.object_state(0)["shape_grid"], both[1].model.object_state(0)["shape_grid"]
    )


def test_seeded_fits_repeat_exactly(bunny_views):
    cfg = FitConfig(steps=5, rays=256, holdout_views=0, backend="cpu", seed=3)
    a = fit_object(bunny_views, fit_cfg=cfg, progress=False).model.object_state(0)
    b = fit_object(bunny_views, fit_cfg=cfg, progress=False).model.object_state(0)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])


def test_torch_reference_and_fast_path_fit_alike(bunny_views):
    cfg = FitConfig(steps=5, rays=256, holdout_views=0, seed=1)
    ref = fit_object(
        bunny_views, fit_cfg=FitConfig(**{**cfg.__dict__, "backend": "torch"}), progress=False
    )
    fast = fit_object(
        bunny_views, fit_cfg=FitConfig(**{**cfg.__dict__, "backend": "cpu"}), progress=False
    )
    assert ref.report["backend"] == "torch" and fast.report["backend"] == "cpu"
    for k, v in ref.model.object_state(0).items():
        np.testing.assert_allclose(
            fast.model.object_state(0)[k], v, rtol=1e-3, atol=1e-5, err_msg=k
        )


def test_fit_rejects_views_without_object(bunny_views):
    vs = bunny_views
    empty = type(vs)(
        vs.color[:3],
        np.zeros_like(vs.depth[:3]),
        np.zeros_like(vs.mask[:3]),
        vs.K[:3],
        vs.T_world_cam[:3],
    )
    with pytest.raises(ValueError, match="no object pixel"):
        fit_object(empty, fit_cfg=FitConfig(steps=1, rays=16), progress=False)


def test_fit_from_initial_model_keeps_its_box(bunny_fit, bunny_views):
    init = bunny_fit.model
    res = fit_objects(
        [bunny_views],
        fit_cfg=FitConfig(steps=3, rays=256, backend="cpu"),
        init=init,
        progress=False,
    )[0]
    np.testing.assert_allclose(res.model.box_min, init.box_min, rtol=1e-6)
    assert torch.is_tensor(res.model.shape_grid)
