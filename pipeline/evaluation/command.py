"""``priorlib evaluate MAP --scene SCENE [--sequence SEQ] [-o OUT]``: score a mapped scene.

Compares the object meshes written by ``priorlib-map`` (``MAP/meshes/obj_<id>.ply|glb``) with
the ground-truth objects of a Replica-format scene, a ScanNet scan, or a folder of meshes
(:mod:`pipeline.evaluation.groundtruth`), under the protocols of :mod:`pipeline.evaluation.objects`:

* ``whole``: each object's cleaned mesh (the clean stage's defaults, paper §3.3: tiny, flat
  and stray pieces go, as in the paper's evaluation), nothing culled;
* ``seen``: the same, with both meshes culled to what the sequence's frames saw (τ = 2 cm);
  the sequence defaults to the one named in ``MAP/report.json``;
* ``vmap``: every non-background object uncleaned, the reconstruction cut to the ground
  truth's oriented box enlarged by 1/0.9, always 10k points (vMAP's protocol, Table 2);
* ``scene`` / ``scene-seen``: scene level (the paper's Table 3): every mesh of the map, the
  background's (``priorlib-map --background``) included, against the whole scene mesh,
  ``--scene-points`` (200k) points, nothing culled / both culled with τ = 3 cm.

``--points 0`` scores whole / seen on the full meshes (every vertex, exact point–triangle
distances) instead of 10k samples. A MAP written with ``priorlib-map --seeds N``
(``seeds.json``) is scored run by run (``MAP/seed_<k>/eval``, or ``OUT/seed_<k>``) and the mean
± standard deviation over the runs is printed (``priorlib compare`` puts such groups side by
side).

Writes, atomically, ``OUT/metrics.json`` (per protocol: each object's accuracy, completion,
CR@1/5 cm and the means), ``OUT/summary.md`` (the same as Markdown tables), ``OUT/config.yaml``, ``OUT/heatmaps/obj_<id>_{accuracy,completion}.ply``
(the reconstruction coloured by its distance to the ground truth, and the ground truth by its
distance to the reconstruction: blue 0, grey ``--heat-max``/2, red ≥ ``--heat-max``) and
``OUT/sheet.png`` (per object: ground truth | reconstruction | the two heat maps; its heat
scale in ``OUT/sheet.json``). Exit 2 on bad
input, naming the file.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from online.atomic import atomic_dir, check_out_dir, read_json
from online.camera import intrinsics_from_fov, look_at
from online.cliformat import (
    add_intrinsics,
    add_objects,
    add_out,
    old_spelling,
    plain,
)
from online.configs import dump_yaml
from online.errors import InputError
from online.ids import instance_arg, object_name
from online.raycast import render_mesh
from pipeline.evaluation.align import alignment
from pipeline.evaluation.compare import METRIC_COLUMNS, compare, load_run, print_table
from pipeline.evaluation.groundtruth import ground_truth, load_reconstructions, scene_mesh
from pipeline.evaluation.mapdoc import read_map_report
from pipeline.evaluation.objects import EvalConfig, error_colors, evaluate_objects, vertex_errors
from pipeline.evaluation.seqcull import frames as _frames
from pipeline.evaluation.seqcull import open_sequence as _open_sequence
from pipeline.evaluation.seqcull import sequence_path as _sequence_path

PROTOCOLS = ("whole", "seen", "vmap", "scene", "scene-seen")
VMAP_POINTS = 10000
"""Points per mesh of the vmap protocol (vMAP's ``eval_3D_obj.py``: N = 10k for objects)."""
_EL = np.radians(35.0)  # elevation of the contact sheet's camera


def register(subparsers) -> None:
    """Add the ``evaluate`` subcommand."""
    p = subparsers.add_parser(
        "evaluate",
        help="score mapped object meshes against a scene's ground truth",
        description=plain(__doc__.split("\n\n")[0]),
    )
    p.add_argument(
        "map", type=Path, metavar="MAP", help="output folder of priorlib-map (with meshes/)"
    )
    p.add_argument(
        "--scene",
        type=Path,
        required=True,
        help="Replica-format scene, ScanNet scan folder, or folder of obj_<id>.ply",
    )
    p.add_argument(
        "--sequence",
        type=Path,
        default=None,
        help="sequence for the seen protocol (default: MAP/report.json's)",
    )
    add_out(p, "the evaluation folder to write (default: MAP/eval)", required=False)
    p.add_argument(
        "--protocol",
        nargs="+",
        choices=PROTOCOLS,
        default=None,
        help="protocols (default: whole, and seen when a sequence is known)",
    )
    only = add_objects(p, instance_arg, "score only these objects (e.g. RO-MAP's subsets)")
    old_spelling(p, only, "--only")
    p.add_argument(
        "--match",
        choices=["auto", "id", "geometry"],
        default="auto",
        help="how map objects meet ground-truth objects: by instance id, or one to one by "
        "their boxes' overlap (maps of a segmenter's masks); auto: geometry when the map "
        "was made with --associate or --segment (default: %(default)s)",
    )
    p.add_argument(
        "--points",
        type=int,
        default=10000,
        metavar="N",
        help="points sampled per mesh (0: the full meshes; vmap: always 10000)",
    )
    p.add_argument("--tau", type=float, default=0.02, metavar="M", help="culling tolerance, metres")
    p.add_argument(
        "--scene-points", type=int, default=200000, metavar="N", help="points per scene mesh"
    )
    p.add_argument(
        "--scene-tau", type=float, default=0.03, metavar="M", help="scene culling tolerance, metres"
    )
    p.add_argument(
        "--stride",
        type=int,
        default=1,
        metavar="K",
        help="culling uses every k-th of the frames the map used",
    )
    add_intrinsics(
        p,
        "the sequence's camera (default: the one MAP/report.json records, "
        "else the sequence's camera.json, else Replica's 1200×680)",
    )
    p.add_argument(
        "--align-to",
        type=Path,
        default=None,
        metavar="FILE",
        help="the true camera poses (TUM trajectory, or traj_w_c.txt): the map is moved onto "
        "them first (a map made with --odometry, whose world is its first camera)",
    )
    p.add_argument(
        "--heat-max", type=float, default=0.02, metavar="M", help="red in the heat maps, metres"
    )
    p.add_argument("--quiet", action="store_true", help="no table")
    p.set_defaults(func=run)


def _report(args) -> dict:
    """``MAP/report.json`` (``{}`` when there is none)."""
    report = args.map / "report.json"
    if not report.is_file():
        return {}
    return read_map_report(report)  # the one check of report.json (mapdoc): exit 2 naming it


def run(args: argparse.Namespace) -> int:

    _check_flags(args)
    if (args.map / "seeds.json").is_file():
        return _run_seeds(args)
    check_out_dir(args.out or args.map / "eval", "metrics.json")
    pred = load_reconstructions(args.map)
    aligned, M = None, None
    if args.align_to is not None:
        objs = [m for k, m in pred.items() if k not in ("background", "scene")]
        focus = np.mean([m.bounds.mean(0) for m in objs], 0) if objs else None
        M, aligned = alignment(args.map, args.align_to, focus)
        pred = {k: m.copy().apply_transform(M) for k, m in pred.items()}
    report = _report(args)
    seq_path = _sequence_path(args, report)
    protocols = args.protocol or (["whole", "seen"] if seq_path else ["whole"])
    seen = [p for p in protocols if p.endswith("seen")]
    if seen and seq_path is None:
        raise InputError(args.map, f"{seen[0]} needs --sequence (report.json names none)")
    seq, idx, culling = _open_sequence(args, seq_path, report) if seen else (None, [], None)
    cfg = EvalConfig(n_points=args.points, tau=args.tau)
    # the paths' keys end in _path: "scene" is also a protocol's name
    doc, heat = {"map_path": str(args.map), "scene_path": str(args.scene)}, {}
    if aligned is not None:
        doc["aligned"] = aligned
    gts: dict = {}
    for proto in protocols:
        frames = _frames(seq, idx, args.quiet) if proto.endswith("seen") else None
        if frames is not None and M is not None:  # the culling cameras in the scene too
            frames = ((d, K, M @ T) for d, K, T in frames)
        res = _score(proto, pred, args, cfg, gts, frames, _by_geometry(args, report))
        meshes = res.pop("meshes")
        res["objects"] = {_name(k): v for k, v in res["objects"].items()}
        for key in ("missing", "unseen", "extra"):  # one id form: obj_0004 (online.ids)
            if key in res:
                res[key] = [_name(k) for k in res[key]]
        if proto.endswith("seen"):
            res["culling"] = culling  # the camera and frames culling used
        doc[proto] = res
        if proto == protocols[0]:
            heat = meshes
    out = args.out or args.map / "eval"
    with atomic_dir(out, "metrics.json") as tmp:
        (tmp / "metrics.json").write_text(json.dumps(doc, indent=1))
        (tmp / "summary.md").write_text(summary_markdown(doc, protocols))
        (tmp / "config.yaml").write_text(dump_yaml(cfg))
        _write_heatmaps(tmp, heat, args.heat_max, protocols[0])
    if not args.quiet:
        _print_table(doc, protocols)
    if aligned is not None:
        print(
            f"aligned to {args.align_to} over {aligned['frames']} frames: "
            f"ATE {aligned['ate_rmse_cm']:.2f} cm RMS, {aligned['ate_max_cm']:.2f} cm max"
        )
    print(f"{out}: {', '.join(protocols)} over {doc[protocols[0]]['n_objects']} objects")
    return 0


def _run_seeds(args: argparse.Namespace) -> int:
    """A ``--seeds`` map: each run scored as a map of its own, then the mean ± spread."""
    from copy import copy

    doc = read_json(args.map / "seeds.json", what="seeds.json")
    runs = doc.get("runs")
    if not (isinstance(runs, list) and runs and all(isinstance(r, str) for r in runs)):
        raise InputError(args.map / "seeds.json", "'runs' must be a non-empty list of folders")
    for r in runs:
        if not (args.map / r / "report.json").is_file():
            raise InputError(args.map / r, "listed in seeds.json but not a priorlib-map output")
    for r in runs:
        sub = copy(args)
        sub.map, sub.out, sub.quiet = args.map / r, (args.out / r if args.out else None), True
        run(sub)
    group = load_run(args.map, args.out)
    if not args.quiet:
        print_table(compare([group], args.protocol))
    return 0


def _check_flags(args) -> None:
    """Numeric options out of range: InputError (exit 2) before anything is read."""
    for flag, v, ok in (
        ("--points", args.points, args.points >= 0),
        ("--scene-points", args.scene_points, args.scene_points >= 1),
        ("--stride", args.stride, args.stride >= 1),
        ("--heat-max", args.heat_max, args.heat_max > 0),
        ("--tau", args.tau, 0 <= args.tau < 10),
        ("--scene-tau", args.scene_tau, 0 <= args.scene_tau < 10),
    ):
        if not ok:
            raise InputError(None, f"{flag} out of range: {v}")
    k = args.intrinsics
    if k is not None and not (np.isfinite(k).all() and k[0] > 0 and k[1] > 0):
        raise InputError(None, f"--intrinsics: finite, FX and FY > 0, got {k}")


def _by_geometry(args, report: dict) -> bool:
    """Whether objects are matched by geometry (``--match``; auto: the map's ids are tracks)."""
    if args.match != "auto":
        return args.match == "geometry"
    run = report.get("run", {}) if isinstance(report, dict) else {}
    return bool(run.get("associate"))


def _score(proto: str, pred: dict, args, cfg, gts: dict, frames, geometry=False) -> dict:
    """One protocol's :func:`pipeline.evaluation.objects.evaluate_objects` result (ground truths cached
    in ``gts``), with what the ground truth left out and why."""

    if proto.startswith("scene"):
        import trimesh

        if "scene" not in gts:
            gts["scene"] = {"scene": scene_mesh(args.scene)}
        pcfg = EvalConfig(**{**cfg.__dict__, "n_points": args.scene_points, "tau": args.scene_tau})
        p = {"scene": trimesh.util.concatenate(list(pred.values()))} if pred else {}
        res = evaluate_objects(p, gts["scene"], pcfg, frames)
        return {**res, "background": "background" in pred}
    clean = proto != "vmap"
    if clean not in gts:
        gts[clean] = ground_truth(args.scene, clean)
    gt, left = gts[clean]
    if args.objects is not None:
        gt = {k: v for k, v in gt.items() if k in set(args.objects)}
    pcfg = EvalConfig(**{**cfg.__dict__, "crop": not clean})
    if not clean:
        pcfg.n_points = VMAP_POINTS
    objs = {k: v for k, v in pred.items() if isinstance(k, int)}
    matched = None
    if geometry:  # map ids are tracks: each takes the ground-truth id its box overlaps most
        from pipeline.evaluation.objects import match_by_geometry

        pairs = match_by_geometry(objs, gt)
        matched = {_name(k): _name(g) for k, g in sorted(pairs.items())}
        spare = sorted(k for k in objs if k not in pairs)  # extra, by the map's own names
        objs = {pairs[k]: objs[k] for k in pairs}
    if args.objects is not None:
        objs = {k: v for k, v in objs.items() if k in set(args.objects)}
    res = evaluate_objects(objs, gt, pcfg, frames)
    out = {**res, "left_out": {_name(k): v for k, v in sorted(left.items())}}
    if matched is not None:
        out["matched"] = matched
        out["extra"] = spare
    return out


def _write_heatmaps(out: Path, meshes: dict, heat_max: float, proto: str) -> None:
    """Heat-map PLYs and the contact sheet (module docstring)."""

    (out / "heatmaps").mkdir()
    tiles = []
    for k, (p, g) in sorted(meshes.items(), key=lambda kv: str(kv[0])):
        acc, comp = p.copy(), g.copy()
        acc.visual.vertex_colors = _u8(error_colors(vertex_errors(p, g), heat_max))
        comp.visual.vertex_colors = _u8(error_colors(vertex_errors(g, p), heat_max))
        name = _name(k)
        acc.export(out / "heatmaps" / f"{name}_accuracy.ply")
        comp.export(out / "heatmaps" / f"{name}_completion.ply")
        tiles.append((k, [g, p, acc, comp]))
    if tiles:
        from PIL import Image

        Image.fromarray(
            _sheet(
                tiles,
                f"{proto}: ground truth | reconstruction | accuracy | "
                f"completion (red >= {heat_max * 100:g} cm)",
            )
        ).save(out / "sheet.png")
        sheet = {  # what the report's colour bar needs (pipeline.report.legends.heat_bar)
            "protocol": proto,
            "heat_max_m": heat_max,
            "columns": ["ground truth", "reconstruction", "accuracy", "completion"],
            "objects": [_name(k) for k, _ in tiles],
        }
        (out / "sheet.json").write_text(json.dumps(sheet, indent=1))


def _name(k) -> str:
    """``obj_0004`` of instance 4; ``scene`` / ``background`` as they are."""

    return k if isinstance(k, str) else object_name(k)


def _vertex_colors(mesh) -> np.ndarray:
    """(V, 3) float colours in [0, 1] of any trimesh visual (textures baked to colours)."""
    vis = mesh.visual if mesh.visual.kind != "texture" else mesh.visual.to_color()
    return np.asarray(vis.vertex_colors, np.float32)[:, :3] / 255.0


def _u8(c: np.ndarray) -> np.ndarray:
    return np.clip(np.round(c * 255), 0, 255).astype(np.uint8)


def _sheet(tiles, title: str, size: int = 160) -> np.ndarray:
    """Rows of (ground truth, reconstruction, accuracy, completion) renders, one per object,
    all four from the same camera: looking down at 35° from the box's −y side, the ground
    truth's bounding sphere filling the view. Returns (H, W, 3) uint8."""
    from PIL import Image, ImageDraw

    K = intrinsics_from_fov(size, size, 50.0)
    head, gap = 18, 2
    sheet = np.full((head + len(tiles) * (size + gap), 4 * (size + gap) + 60, 3), 30, np.uint8)
    for r, (_, ms) in enumerate(tiles):
        lo, hi = ms[0].bounds
        c, rad = (lo + hi) / 2, max(float(np.linalg.norm(hi - lo)) / 2, 1e-3)
        eye = c + rad / np.sin(np.radians(25)) * np.array([0.0, -np.cos(_EL), np.sin(_EL)])
        T = look_at(eye, c)[None]
        y = head + r * (size + gap)
        for j, m in enumerate(ms):
            col = _vertex_colors(m)
            v = render_mesh(np.asarray(m.vertices), np.asarray(m.faces), col, K, T)
            img = np.where(v.mask[0][..., None], v.color_float(0), 0.12)
            sheet[y : y + size, 60 + j * (size + gap) : 60 + j * (size + gap) + size] = _u8(img)
    im = Image.fromarray(sheet)
    draw = ImageDraw.Draw(im)
    draw.text((4, 3), title, fill=(230, 230, 230))
    for r, (k, _) in enumerate(tiles):
        label = _name(k)
        draw.text((4, head + r * (size + gap) + size // 2), label, fill=(230, 230, 230))
    return np.asarray(im)


def _rows(res: dict) -> list[tuple[str, list[str]]]:
    """(label, formatted metrics) per object, then the mean."""
    rows = list(res["objects"].items()) + ([("mean", res["mean"])] if res["mean"] else [])
    return [(k, [f"{m[n]:.2f}" for _, n in METRIC_COLUMNS]) for k, m in rows]


def summary_markdown(doc: dict, protocols) -> str:
    """The tables of :func:`_print_table` as Markdown (``OUT/summary.md``)."""
    out = [f"# {doc['map_path']} vs {doc['scene_path']}", ""]
    for proto in protocols:
        res = doc[proto]
        out += [
            f"## {proto}: {res['n_objects']} objects, missing {res['missing'] or '-'}",
            "",
            "| object | " + " | ".join(c for c, _ in METRIC_COLUMNS) + " |",
            "|---" * (len(METRIC_COLUMNS) + 1) + "|",
        ]
        out += [f"| {k} | " + " | ".join(v) + " |" for k, v in _rows(res)] + [""]
    return "\n".join(out)


def _print_table(doc: dict, protocols) -> None:
    from rich.console import Console
    from rich.table import Table

    for proto in protocols:
        res = doc[proto]
        t = Table(title=f"{proto}: {res['n_objects']} objects, missing {res['missing'] or '-'}")
        for col in ("object", *(c for c, _ in METRIC_COLUMNS)):
            t.add_column(col, justify="right")
        for k, v in _rows(res):
            t.add_row(k, *v)
        Console(stderr=True).print(t)
