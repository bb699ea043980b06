"""Ray-box intersection, point sampling, and the ray pool of a ViewSet."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from online.camera import backproject_depth
from online.model.sampling import RayPool, ray_box, surface_t, uniform_t


def test_ray_box_known_rays():
    o = torch.tensor([[[0.0, 0.0, -2.0], [0.0, 0.0, 0.0], [5.0, 5.0, -2.0]]])
    d = torch.tensor([[[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]])
    lo, hi = -torch.ones(1, 3), torch.ones(1, 3)
    t0, t1, hit = ray_box(o, d, lo, hi)
    torch.testing.assert_close(t0[0, :2], torch.tensor([1.0, 0.0]))  # inside: clamped to 0
    torch.testing.assert_close(t1[0, :2], torch.tensor([3.0, 1.0]))
    assert hit[0].tolist() == [True, True, False]


def test_surface_samples_follow_the_paper():
    g = torch.Generator().manual_seed(0)
    depth = torch.full((20000,), 1.0)
    t_near = torch.full((20000,), 0.5)
    sigma = 0.05 / 3
    t = surface_t(depth, t_near, 13, 1, sigma, g)
    assert t.shape == (20000, 14)
    assert (t[:, 1:] >= t[:, :-1]).all()  # sorted
    near = t[:, 0]  # the near sample is the smallest (it lies before D − 3σ)
    assert (near >= 0.5).all() and (near <= 1.0 - 3 * sigma + 1e-6).all()
    surf = t[:, 1:]
    assert surf.mean().item() == pytest.approx(1.0, abs=1e-3)
    assert surf.std().item() == pytest.approx(sigma, rel=0.05)


def test_uniform_samples_are_stratified_in_segment():
    g = torch.Generator().manual_seed(0)
    t0, t1 = torch.tensor([1.0, 2.0]), torch.tensor([2.0, 2.5])
    t = uniform_t(t0, t1, 24, g)
    assert t.shape == (2, 24)
    assert (t >= t0[:, None]).all() and (t <= t1[:, None]).all()
    bins = ((t - t0[:, None]) / (t1 - t0)[:, None] * 24).floor()
    assert (bins == torch.arange(24)).all()


def test_ray_pool_rays_hit_the_observed_surface(bunny_views, bunny):
    from online.model.config import ModelConfig
    from online.model.fit import object_box

    vs = bunny_views
    lo, hi = object_box(vs, np.arange(vs.n_views), ModelConfig())
    pool = RayPool(vs, lo, hi, indices=[0, 3, 7])
    assert pool.n_object == int(vs.mask[[0, 3, 7]].sum())
    assert pool.n_free > 0
    obj, free = pool.draw(np.random.default_rng(0), 500, 300)
    p = (obj.origins + obj.dirs * obj.depth[:, None]).numpy()
    _, dist, _ = __import__("trimesh").proximity.closest_point(bunny, p)
    assert dist.max() < 1e-4  # z-depth convention: origin + t·d lands on the mesh
    all_pts = np.concatenate(
        [backproject_depth(vs.depth[i], vs.K[i], vs.T_world_cam[i]) for i in [0]]
    )
    assert len(all_pts) == int(vs.mask[0].sum())
    assert free.mask.sum() == 0 and obj.mask.min() == 1
    _, _, hit = ray_box(
        free.origins[None],
        free.dirs[None],
        torch.tensor(lo)[None].float(),
        torch.tensor(hi)[None].float(),
    )
    assert hit.all()
