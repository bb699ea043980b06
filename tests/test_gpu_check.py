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
    from online.raycast import ellipsoid_views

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
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=600
    )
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


def test_scale_run_on_the_ellipsoid_walk_without_open3d():
    """gpu_check's scale run (benchmarks/mapper_scale.run, ellipsoid scene, pausing on and
    off) in a tiny size on the CPU: every frame timed, objects in view and stepped counted,
    both runs scored; pausing never steps more objects than no pausing."""
    code = (
        "import sys, json\n"
        f"for m in {BLOCK!r}: sys.modules[m] = None\n"
        "from benchmarks.gpu_check import scale_run\n"
        "print(json.dumps(scale_run('cpu', 3, 6, 96, 256, 2)))\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=900
    )
    assert res.returncode == 0, res.stderr[-3000:]
    sc = json.loads(res.stdout.strip().splitlines()[-1])
    p, n = sc["runs"]["pause"], sc["runs"]["no-pause"]
    assert len(p["frame_s"]) == len(n["frame_s"]) == 6 and p["in_view"] == n["in_view"]
    assert all(a <= b for a, b in zip(p["stepped"], n["stepped"]))
    assert sum(n["object_steps"].values()) == 2 * sum(
        n["stepped"]
    )  # 2 steps per stepped object, frame
    assert sum(p["in_view"]) > 0 and "score_error" not in p
    for r in (p, n):  # scored: every ground-truth object is either scored or missing
        assert r["whole"]["n_objects"] + len(r["whole"]["missing"]) == 3
    assert sc["summary"]["speedup_total"] > 0


def test_the_scale_scene_has_40_objects_of_varied_size_on_the_ring():
    from benchmarks.mapper_scale import RING, placements, trajectory

    pl = np.array(placements(44))
    assert len(pl) == 44 and 0.10 <= pl[:, 2].min() and pl[:, 2].max() <= 0.28
    np.testing.assert_allclose(np.hypot(pl[:, 0], pl[:, 1]), RING)
    T = trajectory(600)
    assert len(T) == 600 and all(abs(t[2, 3] - 0.5) < 1e-9 for t in T)
