"""The three backends agree on the same cameras (real meshes, open surfaces seen from behind).

Tolerances (also in docs/render.md): mask IoU >= 0.99; median |z-depth difference| <= 1 mm on
pixels both see; colour, per channel on pixels both see: ``unlit`` median <= 0.5/255 and 99th
percentile <= 0.01; ``headlight`` median <= 0.002 and 99th percentile <= 0.02 (measured at 80²:
medians <= 5e-5, 99th percentiles <= 0.002; Cycles interpolates the shading normal itself).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from pipeline.render import render_views
from pipeline.render.cameras import cameras_for
from pipeline.render.raycast_backend import RaycastRenderer
from tests.pipeline.render.conftest import mask_iou, small_cfg

BACKENDS = ("raycast", "mitsuba", "blender")
TOL = {"unlit": (0.5 / 255, 0.01), "headlight": (0.002, 0.02)}
R = 80


def back_face_first_hits(mesh, K, T, cfg) -> int:
    """Pixels whose first hit (plain ray casting) is a face seen from behind."""
    r = RaycastRenderer(mesh, cfg)
    total = 0
    for k, t in zip(K, T):
        from pipeline.render.common import local_pose, pixel_dirs_cam

        tl = local_pose(t, r.offset)
        d = (pixel_dirs_cam(k, R, R) @ tl[:3, :3].T).astype(np.float32)
        rays = np.concatenate([np.broadcast_to(tl[:3, 3], d.shape), d], 1).astype(np.float32)
        th, prim, _ = r.caster.cast(rays)
        hit = np.isfinite(th)
        total += int((np.einsum("ij,ij->i", r.face_normals[prim[hit]], d[hit]) > 0).sum())
    return total


def compare(a, b, shading: str) -> dict:
    both = a.mask & b.mask
    dc = np.abs(a.color - b.color)[both]
    return {
        "iou": mask_iou(a.mask, b.mask),
        "dz": float(np.median(np.abs(a.depth - b.depth)[both])),
        "c50": float(np.median(dc)),
        "c99": float(np.percentile(dc, 99)),
    }


def check(stats: dict, shading: str, what: str) -> None:
    c50, c99 = TOL[shading]
    assert stats["iou"] >= 0.99, (what, stats)
    assert stats["dz"] <= 1e-3, (what, stats)
    assert stats["c50"] <= c50 and stats["c99"] <= c99, (what, stats)


@pytest.fixture(scope="module")
def rendered(airplane_open, bunny_open, bowl):
    out = {}
    for name, mesh in {"airplane": airplane_open, "bunny": bunny_open, "bowl": bowl}.items():
        cfg = small_cfg(views=6)
        K, T = cameras_for(mesh, cfg)
        assert back_face_first_hits(mesh, K, T, cfg) > 50  # open surface seen from behind
        for shading in ("unlit", "headlight"):
            for backend in BACKENDS:
                c = small_cfg(views=6, backend=backend, shading=shading)
                out[name, shading, backend] = render_views(mesh, K, T, R, R, c)
    return out


@pytest.mark.parametrize("shading", ["unlit", "headlight"])
@pytest.mark.parametrize("mesh", ["airplane", "bunny", "bowl"])
def test_backends_agree_pairwise(rendered, mesh, shading):
    for x, y in itertools.combinations(BACKENDS, 2):
        a, b = rendered[mesh, shading, x], rendered[mesh, shading, y]
        assert np.array_equal(a.K, b.K) and np.array_equal(a.T_world_cam, b.T_world_cam)
        assert a.mask.sum() > 0.03 * a.mask.size
        check(compare(a, b, shading), shading, f"{mesh} {shading} {x}-{y}")


def test_off_centre_principal_point_and_non_square_images(airplane_open):
    cfg = small_cfg(views=2)
    K, T = cameras_for(airplane_open, cfg)
    K[:, 0, 2] += 9.3
    K[:, 1, 2] -= 22.1
    for W, H in [(96, 64), (64, 96)]:
        out = {b: render_views(airplane_open, K, T, W, H, small_cfg(backend=b)) for b in BACKENDS}
        for x, y in itertools.combinations(BACKENDS, 2):
            check(compare(out[x], out[y], "unlit"), "unlit", f"{W}x{H} {x}-{y}")


def test_unequal_focal_lengths_are_refused_by_mitsuba_and_blender(airplane_open):
    cfg = small_cfg(views=1)
    K, T = cameras_for(airplane_open, cfg)
    K[:, 1, 1] *= 1.1
    render_views(airplane_open, K, T, 32, 32, cfg)  # raycast takes any K
    for b in ("mitsuba", "blender"):
        with pytest.raises(ValueError, match="fx == fy"):
            render_views(airplane_open, K, T, 32, 32, small_cfg(backend=b))


def test_different_intrinsics_per_view(airplane_open):
    cfg = small_cfg(views=3)
    K, T = cameras_for(airplane_open, cfg)
    K[1, :2, :2] *= 1.3  # zoom in
    K[2, 0, 2] += 6.0  # shifted principal point
    out = {b: render_views(airplane_open, K, T, R, R, small_cfg(backend=b)) for b in BACKENDS}
    for x, y in itertools.combinations(BACKENDS, 2):
        check(compare(out[x], out[y], "unlit"), "unlit", f"per-view K {x}-{y}")
