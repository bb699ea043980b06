"""online.model.background_mlp: vMAP's background model (its encoding, network, bins, loss)
and a short fit of it to a room ray cast by Open3D (a 3 × 3 × 2.5 m box seen from inside, a
0.5 m cube on its floor as instance 1)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from online.camera import camera_rays, intrinsics_from_fov, look_at
from online.model.background_mlp import (
    BackgroundMLP,
    VmapBackgroundConfig,
    count_parameters,
    unidirections,
    vmap_bins,
    vmap_loss,
)
from online.raycast.meshes import SceneRenderer
from online.views import ViewSet, to_uint8

PHI = (1 + math.sqrt(5)) / 2


def test_the_directions_are_the_21_icosahedral_axes():
    """vMAP's B_layer rows: unit vectors, no two on one axis, among them (by hand from φ)
    (1, 0, 0), (0, 1, φ)/√(1 + φ²) = (0, 0.5257311, 0.8506508) and (φ/2, 1/2, 1/(2φ)) =
    (0.809017, 0.5, 0.309017) — each up to its sign."""
    D = unidirections()
    assert D.shape == (21, 3)
    np.testing.assert_allclose(np.linalg.norm(D, axis=1), 1.0, atol=1e-12)
    cos = np.abs(D @ D.T)[~np.eye(21, dtype=bool)]
    assert cos.max() < 0.851  # the closest two axes: cos = φ/√(1 + φ²) = 0.8506508
    for v in ((1, 0, 0), (0, 0.5257311, 0.8506508), (0.809017, 0.5, 0.309017)):
        assert np.abs(D @ np.asarray(v)).max() == pytest.approx(1.0, abs=1e-6), v


def test_the_encoding_is_sines_of_the_projections_at_powers_of_two():
    """p = (1, 0, 0) at scale s = 2: x = (0.5, 0, 0); band k of direction j is
    sin(π 2^k · 0.5 · D_j,x). Direction (1, 0, 0): sin(π/2), sin(π), sin(2π) … = 1, 0, 0 …;
    direction ±(φ/2, 1/2, 1/(2φ)): ±sin(π φ/4 · 2^k) = ±(0.955338, 0.564635, −0.932032,
    −0.67549, 0.996171, 0.174182); the (0, ±1, φ) axes: 0."""
    m = BackgroundMLP(VmapBackgroundConfig(scale=2.0), np.zeros(3), np.ones(3))
    D = unidirections()
    with torch.no_grad():
        e = m.encode(torch.tensor([[1.0, 0.0, 0.0]]))[0].numpy()
    assert e.shape == (3 + 21 * 6,)
    np.testing.assert_allclose(e[:3], [0.5, 0.0, 0.0])
    bands = e[3:].reshape(6, 21)  # band-major: 21 sines per frequency
    ix = int(np.argmax(D[:, 0] > 0.999))
    np.testing.assert_allclose(bands[:, ix], [1, 0, 0, 0, 0, 0], atol=1e-5)
    jx = int(np.flatnonzero(np.isclose(np.abs(D @ [PHI / 2, 0.5, 1 / (2 * PHI)]), 1.0))[0])
    sign = np.sign(D[jx, 0])
    np.testing.assert_allclose(
        bands[:, jx] * sign,
        [0.955338, 0.564635, -0.932032, -0.67549, 0.996171, 0.174182],
        atol=2e-5,
    )
    on_yz = np.flatnonzero(np.abs(D[:, 0]) < 1e-12)  # (0, ±1, φ), (0, 1, 0), (0, 0, 1) axes
    np.testing.assert_allclose(bands[:, on_yz], 0.0, atol=1e-7)
    # the trunk sees bands 2^0 … 2^3: 3 + 4 · 21 = 87 values, the colour head the other 42
    assert m.n_geometry == 87 and m.fc1.in_features == 87 and m.col1.in_features == 128 + 42


def test_the_parameter_count_is_the_hand_count_of_vmaps_widths():
    """h = 128 (vMAP's background): 87·128+128 = 11,264; 128·128+128 = 16,512 (twice);
    215·128+128 = 27,648; 129; 170·128+128 = 21,888; 387; directions 63 → 94,403.
    h = 32 (vMAP's objects): 2,816 + 1,056·2 + 3,840 + 33 + 2,400 + 99 + 63 = 11,363."""
    for h, hand in (
        (128, 11264 + 2 * 16512 + 27648 + 129 + 21888 + 387 + 63),
        (32, 2816 + 2 * 1056 + 3840 + 33 + 2400 + 99 + 63),
    ):
        cfg = VmapBackgroundConfig(hidden=h)
        m = BackgroundMLP(cfg, np.zeros(3), np.ones(3))
        assert sum(p.numel() for p in m.parameters()) == hand == count_parameters(cfg)
    assert hand == 11363


def test_the_seed_alone_sets_the_initialisation():
    """Same seed, same parameters; another seed, others; the global torch RNG is untouched
    (a background made mid-run changes no object's draw)."""
    cfg = VmapBackgroundConfig(hidden=32)
    torch.manual_seed(1)
    before = torch.rand(3)
    torch.manual_seed(1)
    a, b, c = (BackgroundMLP(cfg, np.zeros(3), np.ones(3), seed=s) for s in (7, 7, 8))
    assert torch.equal(torch.rand(3), before)
    assert all(torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters()))
    assert not torch.equal(a.fc1.weight, c.fc1.weight)
    # xavier-normal weights: std √(2 / (fan_in + fan_out)) = √(2 / (119 + 32)) for fc3 (h = 32)
    assert float(a.fc3.weight.detach().std()) == pytest.approx(math.sqrt(2 / 151), rel=0.05)


def test_bins_as_vmap_samples_them():
    """depth 2 m: a background pixel, an object pixel; and a pixel without depth. ε = 0.1,
    ε_o = 0.05: 5 stratified in [0, 1.9] (bin k: [0.38 k, 0.38 (k+1)]); then the background's
    9 sorted in [1.9, 2.1], the object's 9 stratified in [1.9, 2.05] (bins of 0.15/9); the
    depthless one 14 stratified in [0, 2] (the draw's largest depth; bins of 2/14)."""
    cfg = VmapBackgroundConfig()
    gen = torch.Generator().manual_seed(3)
    depth = torch.tensor([2.0, 2.0, 0.0]).repeat(200)
    bg = torch.tensor([True, False, True]).repeat(200)
    z = vmap_bins(depth, bg, cfg, gen).numpy().reshape(200, 3, 14)
    k5, k9, k14 = np.arange(5), np.arange(9), np.arange(14)
    for r in (0, 1):
        assert np.all((z[:, r, :5] >= 0.38 * k5) & (z[:, r, :5] <= 0.38 * (k5 + 1)))
    s = z[:, 0, 5:]
    assert np.all((s >= 1.9 - 1e-6) & (s <= 2.1 + 1e-6)) and np.all(np.diff(s, axis=1) >= 0)
    assert abs(s.mean() - 2.0) < 0.005 and 0.025 < s.std() < 0.04  # ~N(2, (0.1/3)²), clipped
    lo = 1.9 + 0.15 / 9 * k9
    assert np.all((z[:, 1, 5:] >= lo - 1e-6) & (z[:, 1, 5:] <= lo + 0.15 / 9 + 1e-6))
    assert np.all((z[:, 2] >= 2 / 14 * k14 - 1e-6) & (z[:, 2] <= 2 / 14 * (k14 + 1) + 1e-6))


def test_the_loss_on_hand_worked_rays():
    """Ray A, background, depth 1, colour (1, 0, 0): z = (0.5, 1), o = (0.5, 0.5), red at
    both → w = (0.5, 0.25), D = 0.5, V = 0.25 · 0.5² = 0.0625, C = (0.75, 0, 0), O = 0.75.
    Ray B, an object pixel, depth 2: z = (1.5, 2), o = (0.2, 0) → O = 0.2.
    L = |0.5 − 1| / (0.25 + 1e-4) + 5 · 0.25 + 10 · (|0.75 − 1| + |0.2 − 0|) / 2
      = 1.9992003 + 1.25 + 2.25 = 5.4992003."""
    occ = torch.tensor([[0.5, 0.5], [0.2, 0.0]])
    rgb = torch.tensor([[1.0, 0.0, 0.0]]).expand(2, 2, 3)
    z = torch.tensor([[0.5, 1.0], [1.5, 2.0]])
    loss = vmap_loss(
        occ,
        rgb,
        z,
        torch.tensor([1.0, 2.0]),
        torch.tensor([[1.0, 0, 0], [0, 1, 0]]),
        torch.tensor([True, False]),
        VmapBackgroundConfig(),
    )
    assert float(loss) == pytest.approx(0.5 / 0.2501 + 1.25 + 2.25, rel=1e-6)
    # no background ray: depth and colour terms are 0, the opacity one remains
    only_b = vmap_loss(
        occ[1:],
        rgb[1:],
        z[1:],
        torch.tensor([2.0]),
        torch.zeros(1, 3),
        torch.tensor([False]),
        VmapBackgroundConfig(),
    )
    assert float(only_b) == pytest.approx(10 * 0.2, rel=1e-6)


def _room(n: int, W: int = 80, H: int = 60):
    """n views from (0, 0, 1.2) turning about z, 27° down, of the room with the cube at
    x ∈ [0.75, 1.25] (instance 1; the room instance 0), by the one caster (the room's faces
    turned inward)."""
    import trimesh

    room = trimesh.creation.box(extents=(3, 3, 2.5))
    room.apply_translation((0, 0, 1.25))
    cube = trimesh.creation.box(extents=(0.5, 0.5, 0.5))
    cube.apply_translation((1.0, 0, 0.25))
    inside = room.copy()
    inside.invert()  # the walls face the room, as Replica's: one-sided from within
    scene = SceneRenderer([inside, cube])  # instance 1: the room, 2: the cube
    K = intrinsics_from_fov(W, H, 70.0)
    frames = []
    for i in range(n):
        a = 2 * np.pi * i / n
        eye = np.array([0.0, 0.0, 1.2])
        T = look_at(eye, eye + np.array([np.cos(a), np.sin(a), -0.5]))
        f = scene.frame(K, T, W, H)
        o, d = camera_rays(K, T, W, H)
        p = o + d * f.depth.reshape(-1)[:, None]
        color = np.clip(0.5 + 0.4 * np.sin(3 * p), 0, 1).astype(np.float32).reshape(H, W, 3)
        inst = (f.instances == 2).astype(np.int64)
        frames.append((color, f.depth, inst, K, T))
    return room, frames


@pytest.mark.slow
def test_a_short_fit_learns_the_room_and_leaves_the_cube_empty():
    """vMAP's network (h = 32 here, 240 rays, 10 iterations per frame: a short CPU fit) on 8
    views for 20 frames: the loss falls (last frame's mean below 0.4 × the first's; measured
    0.19 – 0.25 over seeds 0 – 3), the mesh over the room's box lies on the room's walls, floor and
    ceiling (median distance < 3 cm; measured 1.6 – 2.3), and the cube's front face, seen in front of the wall by
    object pixels only, is empty for the background (occupancy < 0.5)."""
    import trimesh

    from online.model.extract import extract_mesh

    room, frames = _room(8)
    views = [
        ViewSet(
            color=to_uint8(c)[None],
            depth=d[None],
            mask=(i == 0)[None],
            K=K[None],
            T_world_cam=T[None],
        )
        for c, d, i, K, T in frames
    ]
    cfg = VmapBackgroundConfig(hidden=32, rays=240, iters_per_frame=10)
    m = BackgroundMLP(cfg, (-1.5, -1.5, 0.0), (1.5, 1.5, 2.5), seed=0)
    gen = torch.Generator().manual_seed(0)
    hist = [loss for _ in range(20) for loss in m.fit_frame(views, gen)]
    assert np.mean(hist[-10:]) < 0.4 * np.mean(hist[:10]), (hist[:10], hist[-10:])
    mesh = extract_mesh(m, voxel=0.05, fill_cavities=False)
    assert len(mesh.faces) > 1000
    v = mesh.vertices[:: max(1, len(mesh.vertices) // 2000)]
    dist = trimesh.proximity.closest_point(room, v)[1]
    assert np.median(dist) < 0.03, np.percentile(dist, [25, 50, 75])
    face = np.array(
        [[0.75, y, z] for y in np.linspace(-0.2, 0.2, 5) for z in np.linspace(0.1, 0.45, 5)]
    )
    with torch.no_grad():
        occ = m.occupancy(torch.tensor(face, dtype=torch.float32)[None])[0].numpy()
    assert occ.max() < 0.5, occ
