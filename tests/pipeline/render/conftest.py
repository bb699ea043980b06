"""Fixtures of the render tests: real sample meshes (pymeshlab's scans), an open hemisphere."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.render.render_config import RenderConfig
from pipeline.render.testmeshes import hemisphere, open_cut, sample_mesh


@pytest.fixture(scope="session")
def airplane_open():
    """pymeshlab's vertex-coloured airplane, top 40% cut off: an open real surface."""
    return open_cut(sample_mesh("colored_airplane.ply"), axis=2, quantile=0.6)


@pytest.fixture(scope="session")
def bunny_open():
    """pymeshlab's textured bunny (texture baked to vertex colours), cut open along y."""
    return open_cut(sample_mesh("bunny10k_textured.obj"), axis=1, quantile=0.7)


@pytest.fixture(scope="session")
def bowl():
    """Open hemisphere (z <= 0) of radius 0.5 at the origin, normals inward."""
    return hemisphere(radius=0.5)


def small_cfg(**kw) -> RenderConfig:
    """A cheap config for tests: 2 threads, small images, few samples."""
    base = dict(views=6, resolution=80, samples=2, threads=2)
    base.update(kw)
    return RenderConfig(**base)


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """|a ∧ b| / |a ∨ b| of boolean masks (1 when both are empty)."""
    union = np.logical_or(a, b).sum()
    return 1.0 if union == 0 else float(np.logical_and(a, b).sum() / union)
