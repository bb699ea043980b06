"""Geometric retrieval (no CLIP weights) on generated Replica-format scenes: right, wrong and
missing priors, and the time of each registration try.

For each scene: its library (``priorlib build SCENE --workflow workflows/demo.yaml``, no
embeddings) and a sequence (``priorlib make-sequence --frames 24 --width 480``, as ``make
demo``; ``--width`` other than 480: ``sequence<W>``), both built once into ``--work`` and
reused. Every object of the sequence is tried on
its keyframes as ``priorlib-map --keyframe-every 4 --prior-tries 3`` tries it (its first
observed frame and every 4th frame, until a try is accepted; an object is observed with
≥ ``MapperConfig.min_pixels`` pixels with depth), with :class:`online.geometry_retrieval.
GeometrySearch` (shortlist, then registration of the best 3). Mapping itself does not change
a try (it reads the frame only), so it is left out here; ``make demo`` runs the whole loop.

Ground truth (the library object built from the same instance id) only scores the outcome:
*right* / *wrong* = the accepted prior is / is not the object's own; *none* = no try accepted.
Leave-one-out: each object again with its own entry removed from the library (no prior may be
accepted then).

Pose error (issue 25 §1): for every accepted registration of an object's own entry, the accepted
``T_scene_lib`` against the ground truth (the oracle's: the entry's ``T_world_canonical``), in
``pose_error``: ``rotation_deg`` (angle of R_est · R_gtᵀ), ``translation_cm`` (how far the
entry's box centre lands from where the ground truth puts it) and ``corner_max_cm`` (the same,
worst of the box's 8 corners: what a slightly turned pose costs at the surface); per scene
``pose_within`` counts those within 5° and 1 cm (the issue's bar). A bin turned about its axis
is as right as unturned: ``rotation_sym_deg`` / ``translation_sym_cm`` are the error to the
nearest of the true poses, those the true object's symmetries make equivalent (its mesh and
colours in the scene; :mod:`benchmarks.pose_truth`), ``pose_within_sym`` counts those within
5° and 1 cm at acceptance, ``pose_within_sym_final`` after the later keyframes refined them,
``pose_within_sym_every_keyframe`` those within at every later keyframe (``pose_error_followed``:
the pose after each).

    python benchmarks/retrieval_geometry.py                     # demo scene + make-scene seed 3
    python benchmarks/retrieval_geometry.py --scenes demo --work /tmp/rg

Prints a table and writes ``benchmarks/results/retrieval_geometry.json``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.common import machine, write_result  # noqa: E402
from benchmarks.pose_truth import object_symmetries, pose_error  # noqa: E402


def _priorlib(*args) -> None:
    subprocess.run([sys.executable, "-m", "pipeline", *map(str, args)], check=True, cwd=ROOT)


def prepare(name: str, work: Path, seed: int, objects: int, width: int) -> tuple[Path, Path, Path]:
    """(scene, library, sequence) of scene ``name`` (demo: assets/demo_scene; else make-scene)."""
    d = work / name
    scene = ROOT / "assets" / "demo_scene" if name == "demo" else d / "scene"
    if name != "demo" and not scene.exists():
        _priorlib("make-scene", "-o", scene, "--num-objects", objects, "--seed", seed)
    lib, seq = d / "library.h5", d / f"sequence{'' if width == 480 else width}"
    if not lib.exists():
        _priorlib("build", scene, "-o", lib, "--workflow", ROOT / "workflows" / "demo.yaml")
    if not seq.exists():
        _priorlib("make-sequence", scene, "-o", seq, "--frames", 24, "--width", width)
    return scene, lib, seq


def keyframe_tries(seq, every: int, min_pixels: int) -> dict[int, list[int]]:
    """Per object id the frames its keyframes fall on (first observed, then every ``every``-th)."""
    out: dict[int, list[int]] = {}
    for i in range(len(seq)):
        f = seq[i]
        ids, counts = np.unique(f.instances[f.depth > 0], return_counts=True)
        for iid, n in zip(ids.tolist(), counts.tolist()):
            if iid == 0 or n < min_pixels:
                continue
            if iid not in out or i % every == 0:
                out.setdefault(iid, []).append(i)
    return out


def run_object(search, seq, iid: int, frames: list[int], tries: int) -> dict:
    """Tries on the first ``tries`` keyframes until one is accepted; then, as the mapper does,
    each later keyframe follows the accepted prior (``GeometrySearch.follow``: dropped when
    contradicted, else its pose refined on every view so far). ``T_scene_lib``: the pose at
    acceptance, ``T_final``: after the last keyframe (None when dropped)."""
    log, found = [], None
    for i in frames[:tries]:
        entry = {"frame": i}
        found = search(iid, seq[i], entry)
        log.append(entry)
        if found is not None:
            break
    acc = next((e["match"] for e in log if e.get("accepted")), None)
    out = {"accepted": acc, "tries": log, "T_scene_lib": None if found is None else found[1]}
    if found is not None and hasattr(search, "follow"):
        followed, out["T_followed"] = [], []
        for i in frames[len(log) :]:
            f = search.follow(iid, seq[i])
            if f is not None:
                followed.append({"frame": i, **{a: b for a, b in f.items() if a != "move"}})
            placed = getattr(search, "_placed", {}).get(iid)
            if placed is not None:
                out["T_followed"].append((i, placed[1]))
        out["followed"] = followed
        placed = getattr(search, "_placed", {}).get(iid)
        out["T_final"] = None if placed is None else placed[1]
    return out


def true_symmetries(scene: Path) -> dict[int, list]:
    """Per instance id the symmetries of its true mesh (:func:`benchmarks.pose_truth.
    object_symmetries`, with its colours), from the scene as ``priorlib evaluate`` reads it."""
    from pipeline.evaluation.groundtruth import ground_truth

    gt, _ = ground_truth(scene)
    return {
        iid: object_symmetries(m.vertices, m.faces, m.visual.vertex_colors) for iid, m in gt.items()
    }


def bench_scene(
    name: str,
    lib_path: Path,
    seq_path: Path,
    every: int,
    tries: int,
    disambiguate=False,
    scene: Path | None = None,
) -> dict:
    from online.geometry_retrieval import GeometrySearch
    from online.library import Library
    from online.mapping.mapper import MapperConfig
    from online.sequences import VmapReplicaSequence

    seq = VmapReplicaSequence(seq_path)
    lib = Library(lib_path)
    own = {lib.info(o).instance_id: o for o in lib.ids}
    kf = keyframe_tries(seq, every, MapperConfig().min_pixels)
    t0 = time.perf_counter()
    from online.geometry_retrieval import GeometryConfig

    gcfg = GeometryConfig(disambiguate=disambiguate)
    full = GeometrySearch(lib, gcfg)
    for o in lib.ids:
        full.descriptor(o)
    syms = true_symmetries(scene) if scene is not None else {}
    t_prep = time.perf_counter() - t0
    objects = {}
    for iid, frames in sorted(kf.items()):
        right = own.get(iid)
        res = run_object(full, seq, iid, frames, tries)
        res["own"] = right
        res["outcome"] = (
            "none" if res["accepted"] is None else "right" if res["accepted"] == right else "wrong"
        )
        ranks = [
            c["rank"]
            for e in res["tries"]
            for c in e.get("candidates", [])
            if c["candidate"] == right
        ]
        res["own_rank"] = min(ranks) if ranks else None
        T = res.pop("T_scene_lib")
        T_final = res.pop("T_final", None)
        T_followed = res.pop("T_followed", [])
        if res["outcome"] == "right":
            info = lib.info(right)
            S = syms.get(iid)
            res["symmetries"] = None if S is None else len(S)
            res["pose_error"] = pose_error(
                T, info.T_world_canonical, info.box, full.prior_points(right), S
            )
            res["T_scene_lib"] = np.asarray(T).round(6).tolist()
            if T_final is not None:
                res["pose_error_final"] = pose_error(
                    T_final, info.T_world_canonical, info.box, full.prior_points(right), S
                )
                res["T_final"] = np.asarray(T_final).round(6).tolist()
            res["pose_error_followed"] = [
                {
                    "frame": i,
                    **pose_error(Tf, info.T_world_canonical, info.box, None, S),
                }
                for i, Tf in T_followed
            ]
        if right is not None:
            loo = GeometrySearch(lib, gcfg, ids=[o for o in lib.ids if o != right])
            loo._points, loo._desc = full._points, full._desc  # the same renders
            loo._colors = full._colors
            r = run_object(loo, seq, iid, frames, tries)
            r.pop("T_scene_lib")
            res["without_own"] = {"accepted": r["accepted"], "tries": r["tries"]}
        objects[str(iid)] = res
    secs = [
        c["seconds"]
        for o in objects.values()
        for part in (o, o.get("without_own", {}))
        for e in part.get("tries", [])
        for c in e.get("candidates", [])
    ]
    with_own = [o for o in objects.values() if o["own"] is not None]
    n_right = sum(o["outcome"] == "right" for o in with_own)
    return {
        "scene": name,
        "library": str(lib_path),
        "library_objects": len(lib),
        "objects_seen": len(objects),
        "objects_in_library": len(with_own),
        "right": n_right,
        "wrong": sum(o["outcome"] == "wrong" for o in objects.values()),
        "none": sum(o["outcome"] == "none" for o in with_own),
        "right_share": n_right / max(len(with_own), 1),
        "loo_accepted": sum(o["without_own"]["accepted"] is not None for o in with_own),
        "not_in_library_accepted": sum(
            o["accepted"] is not None for o in objects.values() if o["own"] is None
        ),
        "pose_within": sum(o.get("pose_error", {}).get("within_5deg_1cm", False) for o in with_own),
        "pose_within_sym": sum(
            o.get("pose_error", {}).get("within_sym_5deg_1cm", False) for o in with_own
        ),
        "pose_errors": {o["own"]: o["pose_error"] for o in with_own if "pose_error" in o},
        "pose_errors_final": {
            o["own"]: o["pose_error_final"] for o in with_own if "pose_error_final" in o
        },
        "pose_within_sym_final": sum(
            o.get("pose_error_final", {}).get("within_sym_5deg_1cm", False) for o in with_own
        ),
        "pose_within_sym_every_keyframe": sum(
            all(e["within_sym_5deg_1cm"] for e in o.get("pose_error_followed", []))
            for o in with_own
            if "pose_error" in o
        ),
        "dropped": sum(any("drop" in f for f in o.get("followed", [])) for o in objects.values()),
        "tries": len(secs),
        "seconds_per_try_mean": float(np.mean(secs)) if secs else None,
        "seconds_per_try_median": float(np.median(secs)) if secs else None,
        "prepare_seconds": t_prep,
        "objects": objects,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--scenes",
        nargs="+",
        default=["demo", "seed3"],
        help="demo (assets/demo_scene) and/or seedN (priorlib make-scene --seed N)",
    )
    p.add_argument("--objects", type=int, default=6, help="objects of a make-scene scene")
    p.add_argument("--work", type=Path, default=ROOT / "out" / "retrieval_geometry")
    p.add_argument("--keyframe-every", type=int, default=4)
    p.add_argument("--tries", type=int, default=3)
    p.add_argument("--width", type=int, default=480, help="sequence width (make demo: 480)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument(
        "--disambiguate",
        action="store_true",
        help="colour test of near-symmetric poses (GeometryConfig.disambiguate, online/symmetry.py)",
    )
    p.add_argument(
        "--out", type=Path, default=ROOT / "benchmarks" / "results" / "retrieval_geometry.json"
    )
    a = p.parse_args(argv)
    import torch

    from online.geometry_retrieval import GeometryConfig
    from online.register import RegistrationConfig

    torch.set_num_threads(a.threads)
    rows = []
    for name in a.scenes:
        seed = 0 if name == "demo" else int(name.removeprefix("seed"))
        scene, lib, seq = prepare(name, a.work, seed, a.objects, a.width)
        rows.append(bench_scene(name, lib, seq, a.keyframe_every, a.tries, a.disambiguate, scene))
    head = (
        f"{'scene':8} {'lib':>4} {'seen':>5} {'in lib':>6} {'right':>6} {'wrong':>6} "
        f"{'none':>5} {'LOO acc':>7} {'pose ok':>11} {'tries':>6} {'s/try':>7} {'median':>7}"
    )
    print(head)
    for r in rows:
        print(
            f"{r['scene']:8} {r['library_objects']:>4} {r['objects_seen']:>5} "
            f"{r['objects_in_library']:>6} {r['right']:>6} {r['wrong']:>6} {r['none']:>5} "
            f"{r['loo_accepted']:>7} {r['pose_within']:>3}/{r['pose_within_sym']}/"
            f"{r['pose_within_sym_final']}/{r['pose_within_sym_every_keyframe']:<2}"
            f"{r['tries']:>6} "
            f"{r['seconds_per_try_mean']:>7.3f} {r['seconds_per_try_median']:>7.3f}"
        )
    print(
        "pose ok: within 5° and 1 cm of the ground truth / of a pose its symmetries make "
        "equivalent / the same after the later keyframes' refinement / at every later keyframe"
    )
    print(
        "accepted poses against the ground truth (rotation °, box centre cm, worst corner cm, "
        "surface cm):"
    )
    for r in rows:
        for oid, e in r["pose_errors"].items():
            print(
                f"  {r['scene']:8} {oid}: {e['rotation_deg']:7.2f}° {e['translation_cm']:7.2f} cm "
                f"{e['corner_max_cm']:7.2f} cm {e.get('surface_cm', float('nan')):6.2f} cm | "
                f"up to symmetry {e.get('rotation_sym_deg', float('nan')):6.2f}° "
                f"{e.get('translation_sym_cm', float('nan')):5.2f} cm"
                f"{'' if e.get('within_sym_5deg_1cm') else '  OFF'}"
            )
            e = r["pose_errors_final"].get(oid)
            if e is not None:
                print(
                    f"  {'':8} {'refined':8}: up to symmetry {e['rotation_sym_deg']:6.2f}° "
                    f"{e['translation_sym_cm']:5.2f} cm{'' if e['within_sym_5deg_1cm'] else '  OFF'}"
                )
    doc = {
        "machine": {
            **machine(),
            "threads": a.threads,
            "device": "cpu",
        },
        "settings": {
            "keyframe_every": a.keyframe_every,
            "tries": a.tries,
            "candidates": 3,
            "workflow": "workflows/demo.yaml",
            "mask_pixels": RegistrationConfig().mask_pixels,
            "sequence": f"make-sequence --frames 24 --width {a.width}",
            "min_score": GeometryConfig().min_score,
            "disambiguate": a.disambiguate,
        },
        "results": rows,
    }
    write_result(a.out, doc, default=str)
    print(f"wrote {a.out}")
    ok = all(r["right_share"] >= 0.9 and r["wrong"] == 0 and r["loo_accepted"] == 0 for r in rows)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
