"""Several runs of one method (``priorlib-map --seeds N``), scored and compared as mean ±
spread; RO-MAP's grid box; the scene-level TSDF scored at scene level."""

from __future__ import annotations

import json

import numpy as np
import pytest

from online.sequences.frame import Frame
from tests.maphelpers import assert_map_ran


def _metrics(d, objects, scene="scene", proto="scene"):
    (d / "eval").mkdir(parents=True)
    objs = {
        k: dict(zip(("accuracy_cm", "completion_cm", "cr_1cm", "cr_5cm"), v))
        for k, v in objects.items()
    }
    doc = {
        "map_path": str(d),
        "scene_path": scene,
        proto: {"objects": objs, "missing": [], "n_objects": len(objs)},
    }
    (d / "eval" / "metrics.json").write_text(json.dumps(doc))


def test_compare_gives_mean_and_sample_spread_by_hand(tmp_path, cli):
    """Three seeds with accuracies 1, 2, 3 cm: mean 2.00, sample standard deviation
    sqrt(((1−2)² + 0 + (3−2)²) / 2) = 1.00; completions 2, 2, 2: 2.00 ± 0.00. A single run
    beside it keeps its plain figures."""
    group = tmp_path / "neural3"
    for k, acc in enumerate((1.0, 2.0, 3.0)):
        _metrics(group / f"seed_{k}", {"scene": (acc, 2.0, 50.0, 90.0)})
    (group / "seeds.json").write_text(
        json.dumps({"seeds": [0, 1, 2], "runs": ["seed_0", "seed_1", "seed_2"]})
    )
    _metrics(tmp_path / "tsdf", {"scene": (0.5, 3.0, 70.0, 95.0)})
    out = tmp_path / "cmp.md"
    res = cli("compare", group, tmp_path / "tsdf", "-o", out, check=True)
    md = out.read_text()
    assert "| neural3 x3 | 2.00 ± 1.00 | 2.00 ± 0.00 | 50.00 ± 0.00 | 90.00 ± 0.00 | 1 | 0 |" in md
    assert "| tsdf | 0.50 | 3.00 | 70.00 | 95.00 | 1 | 0 |" in md
    assert "2.00 ± 1.00" in res.stdout
    (group / "seeds.json").write_text(json.dumps({"runs": ["seed_0", "seed_9"]}))
    res = cli("compare", group, tmp_path / "tsdf")
    assert res.returncode == 2 and "seed_9" in res.stderr


def test_roamap_grid_spans_the_object_box_with_10_percent(tmp_path):
    """One frame of a 40 × 20 cm plane at z = 1 m: the observed points span x, y ∈ [−0.2, 0.2]
    × [−0.1, 0.1] (to a pixel: half extents 0.195, 0.095, 0). The object's box: centre ±
    max(1.1 · half extent, half extent + 1 cm); the model's box is that × 1.5 (box_growth).
    The 64³ grid spans the object's box, not the model's."""
    from online.mapping.mapper import MapperConfig, ObjectMapper

    H, W, f = 60, 80, 100.0
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]])
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    x, y = (u - K[0, 2]) / f, (v - K[1, 2]) / f
    inst = np.where((np.abs(x) <= 0.2) & (np.abs(y) <= 0.1), 3, 0)
    depth = np.ones((H, W), np.float32)
    mapper = ObjectMapper(MapperConfig(steps_per_frame=0))
    mapper.add_frame(Frame(np.full((H, W, 3), 0.5, np.float32), depth, inst, K, np.eye(4)))
    lo, hi = mapper.object_box(3)
    xs, ys = x[inst == 3], y[inst == 3]
    hx, hy = (xs.max() - xs.min()) / 2, (ys.max() - ys.min()) / 2
    assert hx == pytest.approx(0.195) and hy == pytest.approx(0.095)  # pixel centres
    # x: 1.1 · 0.195 = 0.2145 > 0.195 + 0.01; y: 1.1 · 0.095 = 0.1045 < 0.095 + 0.01 = 0.105
    np.testing.assert_allclose(hi - lo, 2 * np.array([0.2145, 0.105, 0.01]), atol=1e-6)
    m = mapper.tracks[3].model
    np.testing.assert_allclose(m.box_max - m.box_min, 1.5 * (hi - lo), rtol=1e-5)
    from online.model.extract import occupancy_grid

    _, origin, spacing = occupancy_grid(m, grid=64, box=(lo, hi))
    np.testing.assert_allclose(origin + 63 * spacing, hi)


@pytest.mark.slow
def test_seeds_map_evaluate_compare(replica_scene, tmp_path, cli):
    """The demo's commands, small: ``--seeds 3`` of the object-level TSDF (deterministic: three
    equal runs, so the mean is the single run's figure and the spread exactly 0.00), evaluate
    scores each run, compare prints mean ± spread beside the 1 cm scene-level TSDF (one scene
    mesh: no objects, scored at scene level). ``--seeds 2`` of the neural mapper: runs with
    seeds 0 and 1, cavity filling off as asked."""
    from online.mapping.cli import main

    src, _ = replica_scene
    seq, runs, one, scene = (tmp_path / n for n in ("seq", "runs", "one", "scene_tsdf"))
    cli("make-sequence", src, "-o", seq, "--frames", "8", "--width", "240", check=True)
    assert main([str(seq), "-o", str(runs), "--method", "tsdf", "--seeds", "3", "--quiet"]) == 0
    doc = json.loads((runs / "seeds.json").read_text())
    assert doc["seeds"] == [0, 1, 2] and doc["runs"] == ["seed_0", "seed_1", "seed_2"]
    assert main([str(seq), "-o", str(one), "--method", "tsdf", "--quiet"]) == 0
    assert main([str(seq), "-o", str(scene), "--method", "tsdf-scene", "--quiet"]) == 0
    assert [p.name for p in (scene / "meshes").iterdir()] == ["scene.ply"]
    assert json.loads((scene / "report.json").read_text())["objects"] == {}
    res = cli("evaluate", runs, "--scene", src, "--protocol", "whole", "scene", check=True)
    assert " ± " in res.stdout
    for d in (one, scene):
        cli("evaluate", d, "--scene", src, "--protocol", "whole", "scene", "--quiet", check=True)
    t = json.loads((scene / "eval" / "metrics.json").read_text())
    assert t["whole"]["n_objects"] == 0 and t["whole"]["missing"]  # no objects: all missing
    assert t["scene"]["n_objects"] == 1 and t["scene"]["mean"]["cr_5cm"] > 50.0, t["scene"]
    single = json.loads((one / "eval" / "metrics.json").read_text())["scene"]["mean"]
    cli("compare", runs, one, scene, "--protocol", "scene", "-o", tmp_path / "cmp.md", check=True)
    md = (tmp_path / "cmp.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| runs"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[0] == "runs (tsdf) x3", row
    keys = ("accuracy_cm", "completion_cm", "cr_1cm", "cr_5cm")
    assert cells[1:5] == [f"{single[k]:.2f} ± 0.00" for k in keys], (row, single)
    assert "| one (tsdf) |" in md and "| scene_tsdf (tsdf-scene) |" in md
    assert "over N runs" in md
    # the neural mapper: one run per seed, the seed in each report and config
    neural = tmp_path / "neural"
    rc = main(
        [
            str(seq),
            "-o",
            str(neural),
            "--seeds",
            "2",
            "--max-frames",
            "2",
            "--rays",
            "256",
            "--steps-per-frame",
            "1",
            "--keep-cavities",
            "--voxel",
            "0.02",
            "--quiet",
        ]
    )
    assert_map_ran(rc, neural)
    assert json.loads((neural / "seeds.json").read_text())["seeds"] == [0, 1]
    for k in (0, 1):
        assert json.loads((neural / f"seed_{k}" / "report.json").read_text())["seed"] == k
        cfg = (neural / f"seed_{k}" / "config.yaml").read_text()
        assert f"\nseed: {k}\n" in cfg and "fill_cavities: false" in cfg
    # a --seeds folder is not replaced by a single run, nor the other way round
    res = subprocess_map(seq, runs)
    assert res.returncode == 2 and "no report.json" in res.stderr


def subprocess_map(seq, out):
    import subprocess
    import sys

    return subprocess.run(
        [
            sys.executable,
            "-m",
            "online.mapping.cli",
            str(seq),
            "-o",
            str(out),
            "--method",
            "tsdf",
            "--quiet",
        ],
        capture_output=True,
        text=True,
    )
