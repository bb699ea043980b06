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


def _measure() -> None:
    """Render 12 objects in one Blender session; print data-block counts and RSS (JSON)."""
    import json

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
    print(json.dumps({"rss": rss, "counts": counts}))


def _in_fresh_interpreter(code: str) -> str:
    """Run ``code`` in a new Python (bpy must be imported before pymeshlab's Embree)."""
    import subprocess
    import sys

    from tests.conftest import ROOT

    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=600
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout.strip().splitlines()[-1]


def test_memory_flat_over_many_objects():
    import json

    out = json.loads(
        _in_fresh_interpreter(
            "from tests.pipeline.render.test_blender_memory import _measure; _measure()"
        )
    )
    rss, counts = out["rss"], out["counts"]
    assert all(c == counts[0] for c in counts), counts  # nothing accumulates in bpy.data
    assert counts[0]["meshes"] == 0 and counts[0]["materials"] == 0
    # without the clean-up RSS grows ~3.5 MB per object of this size (measured: +32 MB here)
    growth = (rss[-1] - rss[2]) / 2**20
    assert growth < 15, f"RSS grew {growth:.1f} MB over 9 objects"


def test_blender_renders_in_a_child_process_after_pymeshlab():
    """pymeshlab's own Embree breaks ``import bpy`` in the same process (clean runs before
    render in a build): the backend then renders in a spawned Blender process, same images."""
    code = (
        "import pymeshlab, json\n"
        "from pipeline.render import blender_backend as bb, raycast_backend as raycast\n"
        "from pipeline.render.cameras import cameras_for\n"
        "from pipeline.render.testmeshes import sample_mesh\n"
        "from tests.pipeline.render.conftest import small_cfg\n"
        "assert bb.embree_clash()\n"
        "m = sample_mesh('bunny10k_textured.obj')\n"
        "cfg = small_cfg(backend='blender', views=2, resolution=48, samples=1)\n"
        "K, T = cameras_for(m, cfg)\n"
        "ticks = []\n"
        "b = bb.render_views(m, K, T, 48, 48, cfg, progress=lambda: ticks.append(1))\n"
        "r = raycast.render_views(m, K, T, 48, 48, small_cfg(views=2, resolution=48))\n"
        "inter, union = (b.mask & r.mask).sum(), (b.mask | r.mask).sum()\n"
        "print(json.dumps({'iou': float(inter / union), 'ticks': len(ticks),\n"
        "                  'child': bb._CHILD is not None and bb._CHILD.pid() > 0}))\n"
    )
    import json

    out = json.loads(_in_fresh_interpreter(code))
    assert out["child"] and out["ticks"] == 2 and out["iou"] >= 0.99
