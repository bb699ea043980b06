"""One-sided surfaces: an open hemisphere seen from its open side (and from below) shows only
the inside faces that face the camera, identically in every backend."""

from __future__ import annotations

import numpy as np
import pytest

from online.camera import backproject_depth
from pipeline.render import render_views
from tests.pipeline.render.conftest import mask_iou, small_cfg
from tests.pipeline.render.onesided_helpers import bowl_cameras, bowl_reference

N = 96
RADIUS = 0.5


@pytest.fixture(scope="module")
def bowl_views(bowl):
    K, T = bowl_cameras(N)
    return (
        K,
        T,
        {
            b: render_views(bowl, K, T, N, N, small_cfg(backend=b))
            for b in ("raycast", "mitsuba", "blender")
        },
    )


@pytest.mark.parametrize("backend", ["raycast", "mitsuba", "blender"])
def test_only_inside_faces_facing_the_camera(bowl_views, backend):
    K, T, views = bowl_views
    v = views[backend]
    for i in range(len(K)):
        one, two = bowl_reference(K[i], T[i], N, RADIUS)
        assert mask_iou(v.mask[i], one > 0) > 0.98
        pts = backproject_depth(v.depth[i], K[i], T[i])
        r = np.linalg.norm(pts, axis=1)
        assert np.percentile(np.abs(r - RADIUS), 95) < 1e-3  # on the sphere
        assert (pts[:, 2] <= 1e-3).all()  # in the bowl (z <= 0)
        inward = -pts / r[:, None]
        facing = np.einsum("ij,ij->i", inward, pts - T[i][:3, 3]) < 0
        assert facing.mean() > 0.995  # inside faces, facing the camera
        # and not what a two-sided renderer shows (the outside of the near wall)
        differs = np.abs(two - one) > 0.05
        assert differs.sum() > 50 and np.abs(v.depth[i][differs] - two[differs]).min() > 0.01


def test_identical_in_all_backends(bowl_views):
    _, _, views = bowl_views
    ref = views["raycast"]
    for b in ("mitsuba", "blender"):
        v = views[b]
        assert mask_iou(ref.mask, v.mask) >= 0.999
        both = ref.mask & v.mask
        assert np.median(np.abs(ref.depth - v.depth)[both]) < 1e-5
        assert np.abs(ref.depth - v.depth)[both].max() < 1e-3 * 50  # rim grazing pixels at most
        assert np.median(np.abs(ref.color - v.color)[both]) < 1e-3
