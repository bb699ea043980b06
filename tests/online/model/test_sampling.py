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
    from online.model.fitting import object_box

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


def test_ray_box_np_matches_the_torch_slab_test():
    from online.model.sampling import ray_box_np

    rng = np.random.default_rng(3)
    o = rng.normal(size=(5000, 3)) * 2
    d = rng.uniform(-0.8, 0.8, size=(5000, 3)) - o  # toward points around the box
    d[:100, 0] = 0.0  # axis-parallel rays
    lo, hi = np.array([-0.5, -0.3, -0.2]), np.array([0.4, 0.6, 0.3])
    t0, t1, hit = ray_box_np(o, d, lo, hi)
    r0, r1, rh = ray_box(
        *(torch.from_numpy(a)[None] for a in (o, d)),
        torch.from_numpy(lo)[None],
        torch.from_numpy(hi)[None],
    )
    assert np.array_equal(hit, rh[0].numpy()) and 500 < hit.sum() < 4500
    np.testing.assert_allclose(t0[hit], r0[0].numpy()[hit], rtol=1e-12)
    np.testing.assert_allclose(t1[hit], r1[0].numpy()[hit], rtol=1e-12)


@pytest.mark.parametrize("inside", [False, True])
def test_free_pixels_are_those_of_testing_every_pixel(bunny_views, inside):
    """The free candidates (mask 0, ray crosses the box) found inside the box corners' image
    rectangle are exactly those of a ray-box test of every pixel, also for a camera whose box
    corners are not all in front (a camera inside the box: every pixel is tested)."""
    from dataclasses import replace

    from online.camera import camera_rays
    from online.model.config import ModelConfig
    from online.model.fitting import object_box
    from online.model.sampling import ray_box_np

    lo, hi = object_box(bunny_views, np.arange(bunny_views.n_views), ModelConfig())
    vs = replace(bunny_views, T_world_cam=bunny_views.T_world_cam.copy())
    if inside:
        vs.T_world_cam[5, :3, 3] = 0.5 * (lo + hi)  # camera 5 inside the box
    pool = RayPool(vs, lo, hi)
    H, W = vs.hw
    for j in (0, 5, 11):
        o, d = camera_rays(vs.K[j], vs.T_world_cam[j], W, H)
        _, _, hit = ray_box_np(o, d, lo, hi)
        want = np.flatnonzero(hit & ~vs.mask[j].reshape(-1))
        got = pool.free_pix[pool.free_view == j]
        assert np.array_equal(got, want) and len(want) > 0
    if inside:
        assert (pool.free_view == 5).sum() == H * W - vs.mask[5].sum()  # every ray is in the box


def test_backproject_depth_matches_the_camera_rays():
    from online.camera import camera_rays, intrinsics_from_fov, look_at

    K = intrinsics_from_fov(40, 30, 50.0)
    T = look_at(np.array([0.3, -1.0, 0.5]), np.zeros(3))
    rng = np.random.default_rng(0)
    depth = np.where(rng.random((30, 40)) < 0.3, rng.uniform(0.5, 2.0, (30, 40)), 0.0)
    o, d = camera_rays(K, T, 40, 30)
    z = depth.reshape(-1)
    want = (o + d * z[:, None])[z > 0]
    np.testing.assert_allclose(backproject_depth(depth, K, T), want, rtol=0, atol=1e-12)


def test_ray_box_refuses_boxes_of_another_stack():
    """Rays of K = 1 object against boxes of K = 3 once broadcast to (3, R): now refused."""
    import numpy as np
    import pytest
    import torch

    from online.model.sampling import ray_box, ray_box_np

    o = torch.zeros(1, 5, 3)
    with pytest.raises(ValueError, match=r"box_min must be \(1, 3\), got \(3, 3\)"):
        ray_box(o, o + 1, torch.zeros(3, 3), torch.ones(3, 3))
    with pytest.raises(ValueError, match=r"origins must be \(K, R, 3\), got \(1, 5, 2\)"):
        ray_box(o[..., :2], o[..., :2], torch.zeros(1, 3), torch.ones(1, 3))
    with pytest.raises(ValueError, match=r"box_min must be \(3,\), got \(2,\)"):
        ray_box_np(np.zeros((5, 3)), np.ones((5, 3)), np.zeros(2), np.ones(3))
