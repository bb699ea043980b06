"""Objects from a segmenter's masks (``--associate``) and from depth alone (``--segment
geometric``), against the map with ground-truth masks of the same frames.

Scenes: the four objects of the mapping tests (pymeshlab's bunny and cow, a box, a cylinder)
with their positions shuffled and turned per scene seed, above a floor, ray cast (Open3D) from
a camera circling them. The segmenter is simulated from the ground truth: new random ids every
frame, 10 % of masks missed, a blob in 5 % of frames, every border eroded or dilated by a
pixel. Maps are object-level TSDF volumes (5 mm). Per run: tracks kept, objects found once,
duplicates, spurious tracks, purity (the share of a track's pixels that are its object's),
whole-object accuracy and completion (cm), completion's ratio to the ground-truth-mask map's, and the cost per
frame (ms) of association and of segmentation against the objects in view. Geometric masks
are associated as ``priorlib-map --segment geometric`` does: without ``planes`` and ``refine``
(they follow the depth already).

    python benchmarks/association.py [--scenes 0,1,2] [--seeds 0,1] [--frames 40]

Prints a table and writes ``benchmarks/results/association.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.common import write_result  # noqa: E402


def scene(seed: int, n_frames: int, width: int):
    """(meshes, frames) of scene ``seed``: the four objects on shuffled spots, each turned
    about z, above a floor (id 0 in the ground truth)."""
    import trimesh

    from online.camera import intrinsics_from_fov, look_at
    from online.raycast import pattern_colors
    from online.raycast.meshes import scene_frames
    from tests.online.mapping.scenes import four_meshes

    rng = np.random.default_rng(seed)
    spots = np.array([[0.12, 0.0], [-0.12, 0.02], [0.0, 0.14], [0.0, -0.15]])[rng.permutation(4)]
    meshes = []
    for m, (x, y) in zip(four_meshes(), spots):
        m = m.copy()
        c = m.bounds.mean(0)
        m.apply_translation(-c)
        m.apply_transform(
            trimesh.transformations.rotation_matrix(rng.uniform(0, 2 * np.pi), [0, 0, 1])
        )
        m.apply_translation([x, y, c[2]])
        meshes.append(m)
    z0 = min(float(m.bounds[0, 2]) for m in meshes)
    floor = trimesh.Trimesh(
        [[-0.9, -0.9, z0], [0.9, -0.9, z0], [0.9, 0.9, z0], [-0.9, 0.9, z0]],
        [[0, 1, 2], [0, 2, 3]],
        process=False,
    )
    height = width * 3 // 4
    K = intrinsics_from_fov(width, height, 60.0)
    radius, elev = rng.uniform(0.5, 0.7), rng.uniform(np.pi / 8, np.pi / 4)
    poses = []
    for i in range(n_frames):
        a = 2 * np.pi * i / n_frames
        eye = radius * np.array([np.cos(a) * np.cos(elev), np.sin(a) * np.cos(elev), np.sin(elev)])
        poses.append(look_at(eye, np.zeros(3)))
    cols = [pattern_colors(m.vertices) for m in [*meshes, floor]]
    frames = scene_frames([*meshes, floor], K, np.stack(poses), width, height, cols)
    return meshes, [
        replace(f, instances=np.where(f.instances == 5, 0, f.instances)) for f in frames
    ]


def metrics(tsdf, iid: int, gt) -> dict:
    """Whole-object accuracy and completion (cm) of ``iid``'s mesh, full meshes."""
    from pipeline.evaluation.metrics import surface_metrics

    return surface_metrics(tsdf.mesh(iid), gt)


def score(frames, relabelled, kept, meshes, gt_map, c_gt) -> dict:
    """Tracks → objects by pixel majority; found / duplicates / spurious, purity, completion."""
    from tests.online.mapping.scenes import fuse_tsdf, only_tracks, track_votes

    votes = track_votes(frames, relabelled, kept)
    owner = {t: max(v, key=v.get) for t, v in votes.items()}
    purity = [max(v.values()) / sum(v.values()) for v in votes.values()]
    objs = range(1, len(meshes) + 1)
    per = {i: [t for t, o in owner.items() if o == i] for i in objs}
    ours = fuse_tsdf([only_tracks(r, kept) for r in relabelled])
    m = {i: min((metrics(ours, t, meshes[i - 1]) for t in ts), key=lambda d: d["completion_cm"])
         for i, ts in per.items() if ts}  # fmt: skip
    comp = {i: d["completion_cm"] for i, d in m.items()}
    found = [i for i in objs if per[i]]
    mean_ours = float(np.mean([comp[i] for i in found])) if found else float("inf")
    mean_gt = float(np.mean([c_gt[i]["completion_cm"] for i in found])) if found else float("nan")
    acc = float(np.mean([m[i]["accuracy_cm"] for i in found])) if found else float("inf")
    acc_gt = float(np.mean([c_gt[i]["accuracy_cm"] for i in found])) if found else float("nan")
    return {
        "tracks_kept": len(kept),
        "found_once": sum(len(per[i]) == 1 for i in objs),
        "missed": sum(len(per[i]) == 0 for i in objs),
        "duplicates": sum(max(len(per[i]) - 1, 0) for i in objs),
        "spurious": sum(o not in objs for o in owner.values()),
        "purity": round(float(np.mean(purity)) if purity else 0.0, 4),
        "completion_cm": round(mean_ours, 4),
        "completion_gt_masks_cm": round(mean_gt, 4),
        "completion_ratio": round(mean_ours / mean_gt, 4) if found else None,
        "worst_object_ratio": round(max(comp[i] / c_gt[i]["completion_cm"] for i in found), 4)
        if found
        else None,
        "accuracy_cm": round(acc, 4),
        "accuracy_gt_masks_cm": round(acc_gt, 4),
    }


def run(scene_seed: int, seeds: list[int], n_frames: int, width: int) -> list[dict]:
    from online.mapping.associate import AssociateConfig, Associator
    from online.mapping.segment import GeometricSegmenter
    from tests.online.mapping.scenes import merged, segmenter

    meshes, frames = scene(scene_seed, n_frames, width)
    from tests.online.mapping.scenes import fuse_tsdf

    gt_map = fuse_tsdf(frames)
    c_gt = {i: metrics(gt_map, i, meshes[i - 1]) for i in range(1, len(meshes) + 1)}
    in_view = float(np.mean([len(np.unique(f.instances[f.instances > 0])) for f in frames]))
    rows = []
    for seed in seeds:
        noisy, _ = segmenter(frames, seed)
        assoc, t0 = Associator(), time.perf_counter()
        rel = [assoc(f) for f in noisy]
        ms = (time.perf_counter() - t0) / len(frames) * 1e3
        rel = merged(rel, assoc.aliases())  # what the run's merges give a TSDF
        kept = [t for t in assoc.tracks if t not in assoc.dropped()]
        rows.append({"scene": scene_seed, "masks": "segmenter", "seed": seed,
                     "objects_in_view": in_view, "associate_ms": round(ms, 2),
                     "merges": len(assoc.aliases()),
                     **score(frames, rel, kept, meshes, gt_map, c_gt)})  # fmt: skip
    seg, assoc = GeometricSegmenter(), Associator(AssociateConfig(planes=False, refine=0))
    t0 = time.perf_counter()
    segd = [seg(replace(f, instances=np.zeros_like(f.instances))) for f in frames]
    t1 = time.perf_counter()
    rel = [assoc(f) for f in segd]
    t2 = time.perf_counter()
    rel = merged(rel, assoc.aliases())
    kept = [t for t in assoc.tracks if t not in assoc.dropped()]
    rows.append({"scene": scene_seed, "masks": "none (--segment geometric)", "seed": None,
                 "objects_in_view": in_view, "merges": len(assoc.aliases()),
                 "segment_ms": round((t1 - t0) / len(frames) * 1e3, 2),
                 "associate_ms": round((t2 - t1) / len(frames) * 1e3, 2),
                 **score(frames, rel, kept, meshes, gt_map, c_gt)})  # fmt: skip
    return rows


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default="0,1,2", help="comma-separated scene seeds")
    ap.add_argument("--seeds", default="0,1", help="comma-separated segmenter seeds")
    ap.add_argument("--frames", type=int, default=40, help="frames per scene")
    ap.add_argument("--width", type=int, default=320, help="image width in pixels")
    ap.add_argument("-o", "--out", default=str(ROOT / "benchmarks/results/association.json"))
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    rows = []
    print(f"{'scene':>5} {'masks':28s} {'seed':>4} {'found':>5} {'dup':>3} {'spur':>4} "
          f"{'purity':>6} {'compl cm':>8} {'vs gt':>6} {'worst':>6} {'acc cm':>6} {'gt acc':>6} "
          f"{'seg ms':>6} {'assoc ms':>8}")  # fmt: skip
    for s in [int(x) for x in args.scenes.split(",")]:
        for r in run(s, seeds, args.frames, args.width):
            rows.append(r)
            print(
                f"{r['scene']:>5} {r['masks']:28s} {str(r['seed']):>4} {r['found_once']:>5} "
                f"{r['duplicates']:>3} {r['spurious']:>4} {r['purity']:>6.3f} "
                f"{r['completion_cm']:>8.3f} {r['completion_ratio']:>6.3f} "
                f"{r['worst_object_ratio']:>6.3f} {r['accuracy_cm']:>6.3f} "
                f"{r['accuracy_gt_masks_cm']:>6.3f} {r.get('segment_ms', 0):>6.1f} "
                f"{r['associate_ms']:>8.1f}",
                flush=True,
            )
    doc = {
        "what": "--associate on simulated segmenter masks and --segment geometric on no masks, "
        "vs the ground-truth-mask TSDF map of the same frames",
        "frames": args.frames,
        "width": args.width,
        "rows": rows,
    }
    write_result(args.out, doc, args=args)


if __name__ == "__main__":
    main()
