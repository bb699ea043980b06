"""Fixtures of the model tests: a real mesh (pymeshlab's Stanford bunny), its ray-cast views,
and one model fitted on them at reduced settings (shared, fitted once per session)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

BUNNY_SIZE = 0.15
"""Largest extent of the test bunny in metres (a small library object)."""


@pytest.fixture(scope="session", autouse=True)
def _threads():
    torch.set_num_threads(2)


@pytest.fixture(scope="session")
def bunny():
    """The Stanford bunny (closed, outward winding) scaled to 15 cm, centred at (0.3, -0.2, 0.8)."""
    import pymeshlab
    import trimesh

    path = Path(pymeshlab.__file__).parent / "tests" / "sample_meshes" / "bunny.obj"
    m = trimesh.load(path, process=False)
    v = (m.vertices - m.bounds.mean(0)) / m.extents.max() * BUNNY_SIZE + np.array([0.3, -0.2, 0.8])
    return trimesh.Trimesh(v, m.faces, process=False)


@pytest.fixture(scope="session")
def bunny_views(bunny):
    from online.raycast import raycast_views

    return raycast_views(bunny.vertices, bunny.faces, n_views=40, size=96, seed=0)


FIT_STEPS = 250
FIT_RAYS = 2048


@pytest.fixture(scope="session")
def bunny_fit(bunny_views):
    """The bunny fitted at reduced settings (250 steps × 2048 rays, 40 views of 96², fast CPU path)."""
    from online.model.config import FitConfig, ModelConfig
    from online.model.fitting import fit_object

    cfg = FitConfig(steps=FIT_STEPS, rays=FIT_RAYS, backend="cpu", seed=0)
    return fit_object(bunny_views, ModelConfig(), cfg, progress=False)
