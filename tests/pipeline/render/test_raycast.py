"""The ray-cast backend against analytic truth: one-sided hemisphere, pixel centres, z-depth."""

from __future__ import annotations

import numpy as np
import pytest

from online.camera import backproject_depth, intrinsics_from_fov
from pipeline.render import raycast_backend as raycast
from pipeline.render.mesh import mesh_from_arrays
from tests.pipeline.render.conftest import mask_iou, small_cfg
from tests.pipeline.render.onesided_helpers import bowl_cameras, bowl_reference

N = 96


def test_bowl_matches_the_analytic_one_sided_render(bowl):
    K, T = bowl_cameras(N)
    views = raycast.render_views(bowl, K, T, N, N, small_cfg())
    for i in range(len(K)):
        one, two = bowl_reference(K[i], T[i], N, 0.5)
        assert mask_iou(views.mask[i], one > 0) > 0.98
        both = views.mask[i] & (one > 0)
        assert np.median(np.abs(views.depth[i][both] - one[both])) < 5e-4  # facets vs sphere
        # the test can fail: a plain first-hit render differs (outside of the near wall)
        assert (np.abs(two - one) > 0.05).sum() > 0.02 * (one > 0).sum()
        assert np.abs(views.depth[i][both] - two[both]).max() > 0.05


def test_max_passes_one_turns_back_face_hits_into_misses(bowl):
    K, T = bowl_cameras(N)
    full = raycast.render_views(bowl, K, T, N, N, small_cfg())
    single = raycast.render_views(bowl, K, T, N, N, small_cfg(max_passes=1))
    assert single.mask[2].sum() == 0  # from below every first hit is the outside: a back face
    assert full.mask[2].sum() > 100
    assert (single.mask <= full.mask).all()


def _plane(u_edge: float, v_edge: float, K, z: float = 1.0, color=(0.2, 0.4, 0.6)):
    """A camera-facing plane at depth z covering pixels u <= u_edge and v <= v_edge."""
    x1 = (u_edge - K[0, 2]) / K[0, 0] * z
    y1 = (v_edge - K[1, 2]) / K[1, 1] * z
    V = np.array([[-5, -5, z], [x1, -5, z], [x1, y1, z], [-5, y1, z]], float)
    F = np.array([[0, 2, 1], [0, 3, 2]])  # normal −z: toward the camera at the origin
    return mesh_from_arrays(V, F, np.tile(color, (4, 1)))


def test_pixel_centres_are_at_integer_coordinates():
    K = intrinsics_from_fov(32, 24, 60.0)
    m = _plane(10.25, 7.4, K)
    v = raycast.render_views(m, K[None], np.eye(4)[None], 32, 24, small_cfg())
    assert v.mask[0, :8, :11].all() and not v.mask[0, :, 11:].any() and not v.mask[0, 8:].any()
    assert np.allclose(v.depth[0][v.mask[0]], 1.0, atol=1e-6)  # z-depth, not ray length
    assert np.allclose(v.color[0][v.mask[0]], [0.2, 0.4, 0.6], atol=1e-6)


def test_plane_seen_from_behind_is_invisible():
    K = intrinsics_from_fov(16, 16, 60.0)
    m = _plane(100, 100, K)
    behind = np.diag([-1.0, 1.0, -1.0, 1.0])  # rotated 180° about y, at z = 2: sees the back
    behind[2, 3] = 2.0
    v = raycast.render_views(m, K[None], behind[None], 16, 16, small_cfg())
    assert not v.mask.any()


def test_depth_backprojects_onto_the_surface(airplane_open):
    import open3d as o3d

    cfg = small_cfg(views=3)
    from pipeline.render.cameras import cameras_for

    K, T = cameras_for(airplane_open, cfg)
    views = raycast.render_views(airplane_open, K, T, 80, 80, cfg)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(airplane_open.vertices.astype(np.float32)),
        o3d.core.Tensor(airplane_open.faces.astype(np.uint32)),
    )
    for i in range(3):
        pts = backproject_depth(views.depth[i], K[i], T[i])
        assert len(pts) > 100
        dist = scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
        assert np.percentile(dist, 99) < 1e-4 * airplane_open.radius + 1e-6


@pytest.mark.parametrize("ambient", [0.0, 0.3])
def test_headlight_shading_formula(ambient):
    K = intrinsics_from_fov(16, 16, 60.0)
    m = _plane(100, 100, K, color=(0.5, 0.8, 1.0))
    cfg = small_cfg(shading="headlight", ambient=ambient)
    v = raycast.render_views(m, K[None], np.eye(4)[None], 16, 16, cfg)
    # normal faces the camera exactly: a + (1 − a)·1 = 1, so colour = albedo
    assert np.allclose(v.color[0][v.mask[0]], [0.5, 0.8, 1.0], atol=1e-5)
    tilted = np.eye(4)
    c, s = np.cos(np.deg2rad(60)), np.sin(np.deg2rad(60))
    tilted[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]  # camera turned by 60° about y
    tilted[:3, 3] = [-np.tan(np.deg2rad(60)), 0, 0]  # ... still looking at the plane
    v = raycast.render_views(m, K[None], tilted[None], 16, 16, cfg)
    expect = np.array([0.5, 0.8, 1.0]) * (ambient + (1 - ambient) * 0.5)
    assert np.allclose(v.color[0][v.mask[0]], expect, atol=1e-4)


@pytest.mark.parametrize("shading", ["unlit", "headlight"])
def test_numba_and_numpy_paths_agree(airplane_open, shading):
    from pipeline.render import kernels
    from pipeline.render.cameras import cameras_for
    from pipeline.render.common import ViewBuffer

    if not kernels.AVAILABLE:
        pytest.skip("numba not installed: only the numpy path exists")
    cfg = small_cfg(views=4, shading=shading)
    K, T = cameras_for(airplane_open, cfg)
    out = []
    for fast in (True, False):
        r = raycast.RaycastRenderer(airplane_open, cfg)
        r.fast = fast
        buf = ViewBuffer(4, 80, 80)
        for i in range(4):
            r.render_view(K[i], T[i], 80, 80, (buf.color[i], buf.depth[i], buf.mask[i]))
        out.append(buf)
    assert out[0].mask.sum() > 500
    assert np.array_equal(out[0].mask, out[1].mask)
    assert np.allclose(out[0].depth, out[1].depth, atol=1e-6)
    assert np.allclose(out[0].color, out[1].color, atol=1e-4)  # float32 vs float64 sums


def test_spans_cover_every_pixel_centre_inside_the_polygon():
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(4)
    for _ in range(5):
        pts = rng.uniform(-20, 90, size=(12, 2))  # partly outside a 64×48 image
        spans = raycast.Spans.of_polygon(pts, 64, 48)
        ys, xs = spans.pixels()
        got = np.zeros((48, 64), bool)
        got[ys, xs] = True
        u, v = np.meshgrid(np.arange(64), np.arange(48))
        inside = Delaunay(pts).find_simplex(np.stack([u.ravel(), v.ravel()], 1)) >= 0
        inside = inside.reshape(48, 64)
        assert (got >= inside).all()  # conservative
        assert got.sum() <= inside.sum() + 2 * 3 * (48 + 64)  # ... by about a pixel per side


@pytest.mark.parametrize("inside", [False, True])
def test_front_face_footprint_keeps_every_front_hit(bunny_open, inside):
    """Casting only the front faces' pixel boxes gives exactly the views of casting every pixel,
    with fewer rays than the hull footprint (rays that can only reach back faces are skipped);
    a camera inside the mesh's extent falls back to the hull footprint (here: the whole image)."""
    from pipeline.render import kernels
    from pipeline.render.cameras import cameras_for
    from pipeline.render.common import ViewBuffer

    if not kernels.AVAILABLE:
        pytest.skip("numba not installed: only the hull footprint exists")
    cfg = small_cfg(views=5, shading="headlight")
    K, T = cameras_for(bunny_open, cfg)
    if inside:  # camera at the centre of the mesh's bounding box
        T = T.copy()
        T[:, :3, 3] = 0.5 * (bunny_open.vertices.min(0) + bunny_open.vertices.max(0))
    W = H = 72
    bufs, rays = [], []
    for mode in ("front", "hull", "full"):
        r = raycast.RaycastRenderer(bunny_open, cfg)
        if mode == "hull":
            r.footprint = r.hull_footprint
        elif mode == "full":
            r.footprint = lambda K_, T_, w, h: raycast.Spans.full(w, h)
        buf = ViewBuffer(len(K), H, W)
        for i in range(len(K)):
            r.render_view(K[i], T[i], W, H, (buf.color[i], buf.depth[i], buf.mask[i]))
        bufs.append(buf)
        rays.append(r.n_rays)
    front, hull, full = bufs
    assert full.mask.sum() > 300
    for other in (hull, front):
        assert np.array_equal(other.mask, full.mask)
        assert np.array_equal(other.depth, full.depth)
        assert np.array_equal(other.color, full.color)
    if inside:
        assert rays[0] == rays[2]  # fell back to the whole image
    else:
        assert rays[0] < 0.9 * rays[1] < 0.9 * rays[2]
