"""Where priorlib's paper profile could differ from the paper and vMAP, measured on the maps:
the demo scene's sequence mapped with ``workflows/paper-map.yaml`` (its meshes at the vMAP
protocol's 5 mm / at most 256 points per side) and with one setting changed at a time.

- ``close_at_box``: the mesh grid padded with one empty layer, capping surfaces the object's
  box cuts (priorlib's default) vs left open (the paper profile: "disable any mesh
  post-processing").
- ``fit.loss_mean``: colour and depth losses averaged over all of an object's rays (the paper
  profile; the paper does not say) vs over its mask-1 rays only, as vMAP's
  ``reduce_batch_loss``.

Scored with ``priorlib evaluate --protocol vmap whole`` (accuracy / completion in cm, CR@1cm).

    python benchmarks/paper_differences.py [--frames 24] [--width 480] [--seeds 0]

Prints a table and writes ``benchmarks/results/paper_differences.json``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.common import mesh_pieces, write_result  # noqa: E402

BIN = Path(sys.executable).parent
VARIANTS = {
    "paper profile": [],
    "close_at_box: true": ["--set", "close_at_box=true"],
    "fit.loss_mean: masked": ["--set", "fit.loss_mean=masked"],
}
PROTOCOLS = ("vmap", "whole")


def _run(cmd: list[str]) -> None:
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed ({r.returncode}): {r.stderr.strip()[-600:]}")


def map_and_score(seq: Path, out: Path, extra: list[str], seed: int) -> dict:
    t0 = time.perf_counter()
    cfg = ROOT / "workflows" / "paper-map.yaml"
    _run([str(BIN / "priorlib-map"), str(seq), "-o", str(out), "--config", str(cfg),
          "--max-side", "256", "--set", f"seed={seed}", "--quiet", *extra])  # fmt: skip
    wall = time.perf_counter() - t0
    _run([str(BIN / "priorlib"), "evaluate", str(out), "--scene", str(ROOT / "assets/demo_scene"),
          "--protocol", *PROTOCOLS, "--quiet"])  # fmt: skip
    doc = json.loads((out / "eval" / "metrics.json").read_text())
    row = {"seed": seed, "map_s": round(wall, 1)}
    for p in PROTOCOLS:
        m = doc[p]["mean"]
        row[p] = {k: round(float(m[k]), 3) for k in ("accuracy_cm", "completion_cm", "cr_1cm")}
        row[p]["objects"] = sorted(doc[p]["objects"])
    row["mesh_pieces"] = list(mesh_pieces(out / "meshes").values())
    return row


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=24, help="frames of the demo sequence")
    ap.add_argument("--width", type=int, default=480, help="image width in pixels")
    ap.add_argument("--seeds", default="0", help="comma-separated mapping seeds")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated names")
    ap.add_argument("-o", "--out", default=str(ROOT / "benchmarks/results/paper_differences.json"))
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    names = args.variants.split(",")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        seq = Path(tmp) / "sequence"
        _run([str(BIN / "priorlib"), "make-sequence", str(ROOT / "assets/demo_scene"), "-o",
              str(seq), "--frames", str(args.frames), "--width", str(args.width)])  # fmt: skip
        for name in names:
            for seed in seeds:
                row = map_and_score(seq, Path(tmp) / f"map_{len(rows)}", VARIANTS[name], seed)
                rows.append({"variant": name, **row})
                v, w = row["vmap"], row["whole"]
                print(
                    f"{name:24s} seed {seed}  vmap {v['accuracy_cm']:.2f} / {v['completion_cm']:.2f} cm"
                    f" CR {v['cr_1cm']:.1f} %  whole {w['accuracy_cm']:.2f} / "
                    f"{w['completion_cm']:.2f}"
                    f"  pieces {row['mesh_pieces']}  {row['map_s']:.0f} s",
                    flush=True,
                )
    doc = {
        "what": "paper profile vs one setting changed, demo scene, vmap and whole protocols",
        "frames": args.frames,
        "width": args.width,
        "rows": rows,
    }
    write_result(args.out, doc, args=args)


if __name__ == "__main__":
    main()
