"""Do priors help the map? Whole-object completion per object from scratch, with geometry-
retrieved priors (``--retrieval geometry``: the real loop, no oracle) and with oracle priors
(ground-truth retrieval and pose), on the demo scene and generated scenes (issue 25's bar:
every object with geometry priors no worse than from scratch by more than 10 %, their mean
within 25 % of the oracle's).

Each scene: its library and sequence as ``benchmarks/retrieval_geometry.py`` builds them
(``priorlib build --workflow workflows/demo.yaml``, ``make-sequence --frames 24 --width 480``),
then ``priorlib-map`` with ``make demo``'s settings (2048 rays, a keyframe every 4 frames, 6
steps per frame) three times, and ``priorlib evaluate --protocol whole seen``. Runs already in
``--work`` are reused (``--fresh`` to run them again).

    python benchmarks/priors_help.py                 # demo + make-scene seeds 3, 5, 7, 11
    python benchmarks/priors_help.py --scenes seed7 --work /tmp/ph

Prints a table per scene and writes ``benchmarks/results/priors_help.json``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.common import machine, write_result  # noqa: E402
from benchmarks.retrieval_geometry import prepare  # noqa: E402

RUNS = {
    "scratch": [],
    "geometry": ["--retrieval", "geometry"],
    "oracle": ["--oracle-priors"],
}
MAP_ARGS = ["--rays", "2048", "--keyframe-every", "4", "--steps-per-frame", "6", "--quiet"]


def run_maps(scene: Path, lib: Path, seq: Path, d: Path, fresh: bool) -> dict[str, Path]:
    out = {}
    for name, extra in RUNS.items():
        o = d / f"map_{name}"
        if fresh and o.exists():
            shutil.rmtree(o)
        if not (o / "eval" / "metrics.json").exists():
            if o.exists():
                shutil.rmtree(o)
            lib_args = [] if name == "scratch" else ["--library", str(lib)]
            cmd = [sys.executable, "-m", "online.mapping.cli", str(seq), "-o", str(o)]
            subprocess.run(cmd + MAP_ARGS + lib_args + extra, check=True, cwd=ROOT)
            ev = [sys.executable, "-m", "pipeline", "evaluate", str(o), "--scene", str(scene)]
            subprocess.run(ev + ["--protocol", "whole", "seen"], check=True, cwd=ROOT)
        out[name] = o
    return out


def scene_result(name: str, maps: dict[str, Path]) -> dict:
    per = {}
    for run, o in maps.items():
        m = json.loads((o / "eval" / "metrics.json").read_text())
        rep = json.loads((o / "report.json").read_text())
        per[run] = {
            "whole": {k: v["completion_cm"] for k, v in m["whole"]["objects"].items()},
            "whole_accuracy": {k: v["accuracy_cm"] for k, v in m["whole"]["objects"].items()},
            "seen": {k: v["completion_cm"] for k, v in m["seen"]["objects"].items()},
            "accepted": (rep.get("priors") or {}).get("accepted"),
        }
    objs = sorted(per["scratch"]["whole"])
    mean = {r: sum(per[r]["whole"][o] for o in objs) / len(objs) for r in per}
    worst = max(per["geometry"]["whole"][o] / per["scratch"]["whole"][o] for o in objs)
    return {
        "scene": name,
        "objects": objs,
        "runs": per,
        "mean_whole_completion_cm": mean,
        "worst_geometry_over_scratch": worst,
        "geometry_over_oracle": mean["geometry"] / mean["oracle"],
        "bar_met": bool(worst <= 1.10 and mean["geometry"] <= 1.25 * mean["oracle"]),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", nargs="+", default=["demo", "seed3", "seed5", "seed7", "seed11"])
    p.add_argument("--objects", type=int, default=6, help="objects of a make-scene scene")
    p.add_argument("--work", type=Path, default=ROOT / "out" / "retrieval_geometry")
    p.add_argument("--fresh", action="store_true", help="run the maps again")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "priors_help.json")
    a = p.parse_args(argv)
    rows = []
    for name in a.scenes:
        seed = 0 if name == "demo" else int(name.removeprefix("seed"))
        scene, lib, seq = prepare(name, a.work, seed, a.objects, 480)
        rows.append(scene_result(name, run_maps(scene, lib, seq, a.work / name, a.fresh)))
    for r in rows:
        print(f"{r['scene']}: whole-object completion cm (scratch / geometry / oracle)")
        for o in r["objects"]:
            s, g, q = (r["runs"][k]["whole"][o] for k in ("scratch", "geometry", "oracle"))
            flag = "" if g <= 1.1 * s else "  WORSE"
            print(f"  {o:10} {s:6.2f} {g:6.2f} {q:6.2f}{flag}")
        m = r["mean_whole_completion_cm"]
        print(
            f"  {'mean':10} {m['scratch']:6.2f} {m['geometry']:6.2f} {m['oracle']:6.2f}   "
            f"geometry / oracle {r['geometry_over_oracle']:.2f}, worst geometry / scratch "
            f"{r['worst_geometry_over_scratch']:.2f}: bar {'met' if r['bar_met'] else 'NOT met'}"
        )
    doc = {
        "machine": machine(),
        "settings": {"map": MAP_ARGS, "sequence": "make-sequence --frames 24 --width 480"},
        "results": rows,
    }
    write_result(a.out, doc)
    print(f"wrote {a.out}")
    return 0 if all(r["bar_met"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
