"""Real observations outrank a prior's synthesized views (online/mapping/rays.py
keep_real_surfaces), hand-worked on a 4 × 4 synthesized view looking down +z from the origin
(f = 4, principal point 1.5, 1.5): the prior's surface at z = 1 m on the left two columns,
nothing on the right two."""

from __future__ import annotations

import numpy as np

from online.mapping.rays import keep_real_surfaces
from online.views import ViewSet


def _view() -> ViewSet:
    depth = np.zeros((1, 4, 4), np.float32)
    depth[0, :, :2] = 1.0
    mask = depth > 0
    K = np.array([[[4.0, 0, 1.5], [0, 4.0, 1.5], [0, 0, 1]]])
    return ViewSet(np.zeros((1, 4, 4, 3), np.float32), depth, mask, K, np.eye(4)[None])


def _point(u: float, v: float, z: float) -> np.ndarray:
    """The point at pixel (u, v), z metres deep."""
    return np.array([(u - 1.5) * z / 4.0, (v - 1.5) * z / 4.0, z])


def test_seen_surfaces_are_not_carved():
    syn = _view()
    pts = np.stack(
        [
            _point(0, 0, 0.9),  # 10 cm in front of the prior's surface: the ray would carve it
            _point(1, 1, 0.99),  # 1 cm in front: within the tolerance, kept
            _point(0, 3, 1.2),  # behind the prior's surface: nothing carved, kept
            _point(3, 2, 2.0),  # where the prior is empty: its free ray would carve it
        ]
    )
    assert keep_real_surfaces(syn, pts, tolerance=0.03) == 2
    unknown = syn.mask[0] & (syn.depth[0] == 0)
    assert unknown.sum() == 2 and unknown[0, 0] and unknown[2, 3]
    assert syn.depth[0, 1, 1] == 1.0 and syn.depth[0, 3, 0] == 1.0  # the rest as synthesized
    assert syn.mask[0, :, 2:].sum() == 1  # the right half still free but the seen pixel


def test_nothing_seen_changes_nothing():
    syn = _view()
    assert keep_real_surfaces(syn, np.zeros((0, 3))) == 0
    assert (syn.depth == _view().depth).all() and (syn.mask == _view().mask).all()
