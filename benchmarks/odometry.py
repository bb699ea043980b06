"""``priorlib-map --odometry`` against the true poses on a generated walk: ATE after rigid
alignment (TUM's evaluate_ate.py definition) and the TSDF map's whole-object completion with
tracked vs true poses: ``priorlib-map --odometry``, then ``priorlib evaluate --align-to`` the
sequence's true poses (the map's world is its first camera; pipeline/evaluation/align.py).
``seconds_per_frame``: tracking and TSDF fusion together.

    python benchmarks/odometry.py [--scenes demo,3,7] [--frames 60] [--width 320]
        [--out benchmarks/results/odometry.json]

Scenes: ``demo`` (assets/demo_scene) and ``priorlib make-scene`` seeds (6 real meshes each).

Prints a table and writes JSON (benchmarks/common.py).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.common import write_result  # noqa: E402


def _cli(*args) -> None:
    subprocess.run([sys.executable, "-m", *map(str, args)], check=True, cwd=ROOT)


def one_scene(scene: Path, tmp: Path, frames: int, width: int) -> dict:
    """Map a generated walk of ``scene`` with true poses and with ``--odometry``; the row."""
    import json

    seq_dir = tmp / "seq"
    _cli("pipeline.cli", "make-sequence", scene, "-o", seq_dir, "--frames", frames,
         "--width", width)  # fmt: skip
    rows, track_s, aligned = {}, 0.0, {}
    for name, flags in (("true poses", []), ("odometry", ["--odometry"])):
        out = tmp / name.replace(" ", "_")
        t0 = time.perf_counter()
        _cli("online.mapping.cli", seq_dir, "-o", out, "--method", "tsdf", "--quiet", *flags)
        if flags:
            track_s = time.perf_counter() - t0  # tracking and the TSDF fusion
        # the odometry map's world is its first camera: moved onto the true poses first
        align = ["--align-to", seq_dir / "traj_w_c.txt"] if flags else []
        _cli("pipeline.cli", "evaluate", out, "--scene", scene, "--protocol", "whole",
             "--quiet", *align)  # fmt: skip
        doc = json.loads((out / "eval" / "metrics.json").read_text())
        m = doc["whole"]["mean"]
        rows[name] = {k: m[k] for k in ("accuracy_cm", "completion_cm", "cr_1cm")}
        aligned = doc.get("aligned", aligned)
    rms, worst = aligned["ate_rmse_cm"] / 100, aligned["ate_max_cm"] / 100
    ratio = rows["odometry"]["completion_cm"] / rows["true poses"]["completion_cm"]
    return {
        "ate_rmse_cm": round(100 * rms, 3),
        "ate_max_cm": round(100 * worst, 3),
        "seconds_per_frame": round(track_s / frames, 3),
        "alignment": aligned["by"],
        "tsdf_whole": rows,
        "completion_ratio": round(ratio, 3),
        "meets_targets": bool(rms <= 0.02 and ratio <= 1.25),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default="demo,3,7",
                    help="demo (assets/demo_scene) and make-scene seeds (6 objects), or paths")  # fmt: skip
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "odometry.json")
    a = ap.parse_args()

    scenes = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for name in a.scenes.split(","):
            d = tmp / f"scene_{len(scenes)}"
            d.mkdir()
            if name == "demo":
                scene = ROOT / "assets" / "demo_scene"
            elif name.isdigit():
                scene = d / "scene"
                _cli("pipeline.cli", "make-scene", "-o", scene, "--num-objects", 6, "--seed", name)
            else:
                scene = Path(name)
            scenes[name] = one_scene(scene, d, a.frames, a.width)
    doc = {
        "frames": a.frames,
        "width": a.width,
        "tracker": "Open3D ICP (coloured, point-to-plane, generalized) and the constant-velocity "
        "prediction, the pose that best reprojects into the last frames kept "
        "(online/sequences/odometry.py)",
        "scenes": scenes,
        "targets": {"ate_rmse_cm": 2.0, "completion_ratio": 1.25},
        "meets_targets": all(r["meets_targets"] for r in scenes.values()),
    }
    print(f"{'scene':<8} {'ATE cm':>7} {'max cm':>7} {'s/frame':>8} {'comp true':>10} "
          f"{'comp odo':>9} {'ratio':>6}")  # fmt: skip
    for name, r in scenes.items():
        c = r["tsdf_whole"]
        print(f"{name:<8} {r['ate_rmse_cm']:7.2f} {r['ate_max_cm']:7.2f} "
              f"{r['seconds_per_frame']:8.2f} {c['true poses']['completion_cm']:10.2f} "
              f"{c['odometry']['completion_cm']:9.2f} {r['completion_ratio']:6.2f}")  # fmt: skip
    write_result(a.out, doc)


if __name__ == "__main__":
    main()
