"""``priorlib-map --odometry`` against the true poses on a generated walk: ATE after rigid
alignment (TUM's evaluate_ate.py definition) and the TSDF map's whole-object completion with
tracked vs true poses: ``priorlib-map --odometry``, then ``priorlib evaluate --align-to`` the
sequence's true poses (the map's world is its first camera; pipeline/evaluation/align.py).
``seconds_per_frame``: tracking and TSDF fusion together.

    python benchmarks/odometry.py [--scene assets/demo_scene] [--frames 60] [--width 320]
        [--out benchmarks/results/odometry.json]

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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", type=Path, default=ROOT / "assets" / "demo_scene")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "odometry.json")
    a = ap.parse_args()

    import json

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        seq_dir = tmp / "seq"
        _cli("pipeline.cli", "make-sequence", a.scene, "-o", seq_dir, "--frames", a.frames,
             "--width", a.width)  # fmt: skip
        rows, track_s, aligned = {}, 0.0, {}
        for name, flags in (("true poses", []), ("odometry", ["--odometry"])):
            out = tmp / name.replace(" ", "_")
            t0 = time.perf_counter()
            _cli("online.mapping.cli", seq_dir, "-o", out, "--method", "tsdf", "--quiet", *flags)
            if flags:
                track_s = time.perf_counter() - t0  # tracking and the TSDF fusion
            # the odometry map's world is its first camera: moved onto the true poses first
            align = ["--align-to", seq_dir / "traj_w_c.txt"] if flags else []
            _cli("pipeline.cli", "evaluate", out, "--scene", a.scene, "--protocol", "whole",
                 "--quiet", *align)  # fmt: skip
            doc = json.loads((out / "eval" / "metrics.json").read_text())
            m = doc["whole"]["mean"]
            rows[name] = {k: m[k] for k in ("accuracy_cm", "completion_cm", "cr_1cm")}
            aligned = doc.get("aligned", aligned)
    rms, worst = aligned["ate_rmse_cm"] / 100, aligned["ate_max_cm"] / 100
    ratio = rows["odometry"]["completion_cm"] / rows["true poses"]["completion_cm"]
    doc = {
        "scene": str(a.scene),
        "frames": a.frames,
        "width": a.width,
        "tracker": "Open3D coloured ICP, frame to frame (online/sequences/odometry.py)",
        "ate_rmse_cm": round(100 * rms, 3),
        "ate_max_cm": round(100 * worst, 3),
        "seconds_per_frame": round(track_s / a.frames, 3),
        "alignment": aligned["by"],
        "tsdf_whole": rows,
        "completion_ratio": round(ratio, 3),
        "targets": {"ate_rmse_cm": 2.0, "completion_ratio": 1.25},
        "meets_targets": bool(rms <= 0.02 and ratio <= 1.25),
    }
    print(f"ATE {100 * rms:.2f} cm RMS ({100 * worst:.2f} max), {track_s / a.frames:.2f} s/frame")
    print(f"{'poses':<12} {'acc cm':>7} {'comp cm':>8} {'CR@1cm':>7}")
    for name, r in rows.items():
        print(f"{name:<12} {r['accuracy_cm']:7.2f} {r['completion_cm']:8.2f} {r['cr_1cm']:7.1f}")
    write_result(a.out, doc)


if __name__ == "__main__":
    main()
