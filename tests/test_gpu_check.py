"""benchmarks/gpu_check.py, the prepared CUDA check, keeps running where it will run: without
Open3D, pymeshlab or numba (the GPU image has none of them). Dry run on the CPU."""

import json
import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import ROOT

BLOCK = ("open3d", "pymeshlab", "numba", "bpy", "mitsuba", "open_clip", "embreex")


def test_ellipsoid_views_are_exact():
    """Back-projected depth lands on the ellipsoid: |(p − c) / r| = 1."""
    from online.camera import backproject_depth
    from online.model.raycast import ellipsoid_views

    c, r = (0.8, 0.1, 0.7), (0.05, 0.06, 0.08)
    v = ellipsoid_views(c, r, n_views=4, size=48)
    assert 0.05 < v.mask.mean() < 0.9
    for i in range(4):
        p = backproject_depth(v.depth[i], v.K[i], v.T_world_cam[i])
        np.testing.assert_allclose((((p - c) / r) ** 2).sum(1), 1.0, atol=1e-5)


@pytest.mark.slow
def test_gpu_check_dry_run_without_the_heavy_packages(tmp_path):
    out = tmp_path / "g.json"
    code = (
        "import sys, runpy\n"
        f"for m in {BLOCK!r}: sys.modules[m] = None\n"
        f"sys.argv = ['gpu_check', '--device', 'cpu', '--steps', '1', '--full-steps', '30',"
        f" '--size', '48', '--mapper-objects', '1,2', '--mapper-frames', '2', '--mapper-size', '64',"
        f" '--scale-objects', '3', '--scale-frames', '4', '--scale-width', '96', '--scale-rays', '64',"
        f" '--scale-steps', '1', '--out', {str(out)!r}]\n"
        f"runpy.run_path({str(ROOT / 'benchmarks' / 'gpu_check.py')!r}, run_name='__main__')\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                         timeout=600)  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    doc = json.loads(out.read_text())
    assert doc["encoding"]["ok"]
    assert [b["K"] for b in doc["batched"]] == [1, 4, 8]
    assert doc["impls"][1]["backend_used"] == "cpu"
    assert [m["objects"] for m in doc["mapper"]] == [1, 2] and doc["mapper"][1]["speedup"] > 0
    sc = doc["scale"]  # the scale run, ellipsoid scene: both methods mapped, timed and scored
    assert sorted(sc["runs"]) == ["no-pause", "pause"] and "speedup_total" in sc["summary"]
    for r in sc["runs"].values():
        assert len(r["frame_s"]) == 4 and r["shapes"] == "ellipsoids" and "score_error" not in r
