"""The blender backend frees each object's data: data-block counts and RSS stay flat."""

from __future__ import annotations

import numpy as np
import psutil

from pipeline.render import blender_backend as bb
from pipeline.render.cameras import cameras_for
from pipeline.render.testmeshes import sample_mesh
from tests.pipeline.render.conftest import small_cfg


def _counts(bpy) -> dict:
    d = bpy.data
    return {
        k: len(getattr(d, k)) for k in ("meshes", "materials", "images", "objects", "node_groups")
    }


def test_memory_flat_over_many_objects():
    base = sample_mesh("bunny10k_textured.obj")
    cfg = small_cfg(backend="blender", views=2, resolution=48, samples=1)
    session = bb.session()
    proc = psutil.Process()
    rss, counts = [], []
    for i in range(12):
        m = base.translated(np.array([0.01 * i, 0.0, 0.0]))  # a "new" object each time
        K, T = cameras_for(m, cfg)
        views = bb.render_views(m, K, T, 48, 48, cfg)
        assert views.mask.any()
        counts.append(_counts(session.bpy))
        rss.append(proc.memory_info().rss)
    assert all(c == counts[0] for c in counts), counts  # nothing accumulates in bpy.data
    assert counts[0]["meshes"] == 0 and counts[0]["materials"] == 0
    # without the clean-up RSS grows ~3.5 MB per object of this size (measured: +32 MB here)
    growth = (rss[-1] - rss[2]) / 2**20
    assert growth < 15, f"RSS grew {growth:.1f} MB over 9 objects"
