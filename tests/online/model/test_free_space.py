"""Mask-0 rays: the whole box segment (priorlib's default) or vMAP's occluder rule — empty only
up to the measured depth + 5 cm, nothing drawn where an occluder is in front of the whole box.

Hand-worked setting: a camera at the origin looking along +z (identity pose), K with f = 2,
c = 1.5 on a 4×4 image, so pixel (u, v) sees direction ((u − 1.5) / 2, (v − 1.5) / 2, 1); the
box [−3, 3]² × [2, 3] is entered at t = z = 2 and left at 3 by every pixel's ray (|x|, |y| ≤
0.75 · 3 < 3). The tracked object is column u = 0 (depth 2.5); the other pixels see:
(0, 1) an occluder at 1 m (in front of the whole box: 1.05 ≤ 2), (0, 2) one at 1.96 m
(empty on [2, 2.01]), (0, 3) another object inside the box at 2.5 m ([2, 2.55]), (1, 1) a wall
at 4 m ([2, 3]), (1, 2) no depth ([2, 3]), the rest a wall at 5 m ([2, 3])."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from online.model.config import FitConfig
from online.model.fitting import free_t
from online.model.sampling import RayPool, free_segment
from online.views import ViewSet

LO, HI = np.array([-3.0, -3.0, 2.0]), np.array([3.0, 3.0, 3.0])
# (row v, column u) → expected end of the empty segment under vMAP's rule (None: not drawn)
END = {(0, 1): None, (0, 2): 2.01, (0, 3): 2.55, (1, 1): 3.0, (1, 2): 3.0}


def _view() -> ViewSet:
    depth = np.full((4, 4), 5.0, np.float32)
    mask = np.zeros((4, 4), bool)
    mask[:, 0] = True
    depth[:, 0] = 2.5
    depth[0, 1], depth[0, 2], depth[0, 3], depth[1, 1], depth[1, 2] = 1.0, 1.96, 2.5, 4.0, 0.0
    K = np.array([[2.0, 0, 1.5], [0, 2.0, 1.5], [0, 0, 1]])
    return ViewSet(
        np.zeros((1, 4, 4, 3), np.uint8), depth[None], mask[None], K[None], np.eye(4)[None]
    )


def test_free_segment_by_hand():
    near, far = np.full(6, 2.0), np.full(6, 3.0)
    d = np.array([1.0, 1.96, 2.5, 4.0, 0.0, 5.0])
    _, end = free_segment(near, far, d, 0.05)
    np.testing.assert_allclose(end, [2.0, 2.01, 2.55, 3.0, 3.0, 3.0])
    _, end = free_segment(near, far, d, None)  # priorlib's default: the box segment
    np.testing.assert_allclose(end, 3.0)
    _, end = free_segment(torch.tensor(near), torch.tensor(far), torch.tensor(d), 0.05)
    np.testing.assert_allclose(end.numpy(), [2.0, 2.01, 2.55, 3.0, 3.0, 3.0])


def test_pool_keeps_the_mask0_depths_and_drops_occluders_before_the_box():
    box = RayPool(_view(), LO, HI)
    vmap = RayPool(_view(), LO, HI, free_margin=0.05)
    assert box.n_object == 4 and box.n_free == 12
    assert vmap.n_free == 11 and 1 not in vmap.free_pix.tolist()  # pixel (0, 1): 1 m occluder
    depth = dict(zip(vmap.free_pix.tolist(), vmap.free_depth.tolist()))
    assert depth[2] == pytest.approx(1.96) and depth[3] == 2.5 and depth[6] == 0.0


@pytest.mark.parametrize("rule", ["box", "to_depth"])
def test_free_ray_samples_end_at_the_occluder(rule):
    """Every mask-0 pixel drawn 50 times, 24 points each: under vMAP's rule a ray's points lie
    in [2, end] of the table, under the box rule in [2, 3]; both fill their segment."""
    cfg = FitConfig(free_space=rule, holdout_views=0)
    pool = RayPool(_view(), LO, HI, free_margin=0.05 if rule == "to_depth" else None)
    rng = np.random.default_rng(0)
    batch = pool.draw_free(rng, 600)
    t = free_t(
        [batch],
        torch.tensor(LO[None]),
        torch.tensor(HI[None]),
        cfg,
        [torch.Generator().manual_seed(0)],
    )[0].double()
    assert t.shape == (600, 24)
    u = (batch.dirs[:, 0] * 2 + 1.5).round().long()
    v = (batch.dirs[:, 1] * 2 + 1.5).round().long()
    for (vv, uu), end in END.items():
        sel = (v == vv) & (u == uu)
        if end is None and rule == "to_depth":
            assert not sel.any()
            continue
        assert sel.any()
        want = 3.0 if rule == "box" or end is None else end
        ts = t[sel]
        assert ts.min() >= 2.0 - 1e-5 and ts.max() <= want + 1e-5, (vv, uu, float(ts.max()))
        assert ts.max() > want - 0.1 * (want - 2.0)  # the segment is filled to its end
