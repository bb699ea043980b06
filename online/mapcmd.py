"""``priorlib-map SEQUENCE -o OUT [--library LIB.h5 --encoder CLIP.onnx]``: map a sequence.

Reads a posed RGB-D sequence with instance masks (vMAP's Replica layout or a ScanNet export,
:mod:`online.sequences`; ScanNet depth gets the paper's outlier filter), maps every object (:class:`online.mapper.ObjectMapper`) and writes,
atomically (a temporary folder renamed into place):

* ``OUT/meshes/obj_<id>.ply`` (``obj_0004``: :mod:`online.ids`) (or ``.glb``, Y-up as glTF: :mod:`online.gltf`): each object's
  surface, world frame, coloured;
* ``OUT/report.json``: per object the frames it was seen in, keyframes, restarts, prior tries,
  steps taken and frames paused (``--pause``);
  the wall-clock seconds of mapping (reading frames included), each frame's ``add_frame`` seconds
  (``timing.frame_seconds``, with their median and 95th percentile) and of mesh extraction;
* ``OUT/config.yaml``: the mapper settings used.

``--method tsdf`` maps the same frames with the paper's baseline instead, object-level TSDF
fusion (:mod:`online.tsdf`, one Open3D volume per object at ``--voxel``), into the same output;
``--method tsdf-scene`` fuses every pixel into one scene volume (the paper's scene-level TSDF
row, Table 3: 1 cm by default) into ``OUT/meshes/scene.ply``.

Meshes: marching cubes at ``--voxel`` (5 mm; ``--max-side 256``: at most 256 points per axis,
the paper's vMAP protocol) over each model's box, or on ``--grid`` points per axis over the
object's own box with the paper's 10 % margin (RO-MAP's 64³); ``--keep-cavities`` (or
``fill_cavities: false`` in ``--config``) turns the one mesh post-processing off.

``--seeds N`` maps the sequence N times with the mapper seeds s, s + 1, ... (s: the config's
``seed``) into ``OUT/seed_<k>/`` (each a complete output as above) and lists them in
``OUT/seeds.json``; ``priorlib evaluate`` and ``priorlib compare`` then give the mean and
spread over the runs (the paper averages its scene-level results over 5 runs).

With ``--library``, each new object's first ``--prior-tries`` keyframes are matched to the
library and registered (:func:`online.register.check_prior`); an accepted prior is mapped from
then on. ``--retrieval clip`` (with ``--encoder``, the ONNX image tower the library was
embedded with: ``priorlib export-clip``): CLIP cosine ≥ the library's threshold
(:class:`online.retrieval.Retriever`), the best match registered. ``--retrieval geometry`` (no
weights): a shortlist by box extents and colours, the best few registered
(:mod:`online.geometry_retrieval`). ``auto`` (default): clip when an encoder is given and the
library has embeddings, else geometry. ``report.json``'s ``priors`` lists every registration
try (candidate, shortlist score, fitness, reprojection ratio, accepted, seconds).
With ``--async-priors`` that runs in a worker thread while mapping goes on (the paper's
suggestion; :class:`online.priors.PriorSearch`). With ``--library`` and ``--oracle-priors``
retrieval and registration are ground truth, as in the paper's tables: an object starts from
the library object built from its own instance.
Objects whose mesh comes out empty (too few optimisation steps, a mesh that cannot be
extracted) are named on stderr and listed in ``report.json``'s ``no_surface`` with the reason.
Exit codes: 0 ok, 1 no object has a surface (or none was observed; the output is still written
and says why), 2 bad input (the message names the file and the problem).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from online.atomic import atomic_dir, check_out_dir
from online.cliformat import add_intrinsics, finish_parser, version
from online.errors import InputError
from online.ids import instance_arg, object_name
from online.mapreport import run_record, write_output
from online.maprun import make_mapper, map_frames, mapper_config, open_sequence
from online.outcheck import check_writable
from online.tsdf import (  # BACKGROUND == online.mapper's (tested), no torch
    BACKGROUND,
    SCENE,
)


def build_parser(prog: str = "priorlib-map") -> argparse.ArgumentParser:
    """The parser of ``priorlib-map`` (also ``priorlib map``: ``prog``)."""
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    p.add_argument(
        "sequence", type=Path, help="sequence folder (vMAP Replica layout or a ScanNet export)"
    )
    p.add_argument(
        "--layout",
        choices=["auto", "replica", "scannet", "niceslam"],
        default="auto",
        help="sequence layout (auto: ScanNet when intrinsic/intrinsic_depth.txt exists, "
        "NICE-SLAM's Replica when traj.txt and results/ do: refused, it has no instance masks)",
    )
    p.add_argument(
        "--ignore",
        type=instance_arg,
        nargs="*",
        default=None,
        metavar="ID",
        help="instance ids that are not objects, 4 or obj_0004 (default: 0)",
    )
    p.add_argument("-o", "--out", type=Path, required=True, help="output folder")
    p.add_argument(
        "--method",
        choices=["neural", "tsdf", "tsdf-scene"],
        default="neural",
        help="neural: the object models (default); tsdf: the paper's baseline, "
        "object-level TSDF fusion (Open3D) at --voxel; tsdf-scene: one TSDF volume "
        "for the whole scene (Table 3's TSDF row, 1 cm)",
    )
    add_intrinsics(p, "camera intrinsics (default: Replica's 600 600 599.5 339.5)")
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        help="mapper settings (YAML, e.g. a run's config.yaml); flags override it",
    )
    p.add_argument(
        "--erode",
        type=int,
        default=0,
        metavar="PX",
        help="drop object depths within PX pixels of another id (the paper's mask "
        "erosion for real sequences; 0 = off)",
    )
    p.add_argument("--frames", type=int, default=0, help="use the first N frames (0 = all)")
    p.add_argument("--stride", type=int, default=1, help="use every k-th frame")
    p.add_argument("--rays", type=int, default=None, help="rays per object and step (9600)")
    p.add_argument("--keyframe-every", type=int, default=None, help="keyframe interval (25)")
    p.add_argument("--steps-per-frame", type=int, default=None, help="steps per frame (3)")
    p.add_argument(
        "--pause",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="pause objects out of view once they have had MapperConfig.pause_steps "
        "steps on their keyframes, until seen again (default: on, MapperConfig.pause; "
        "--no-pause steps every object every frame, as the paper)",
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--voxel",
        type=float,
        default=None,
        help="mesh voxel size in metres (0.005; tsdf-scene: 0.01)",
    )
    g.add_argument(
        "--grid",
        type=int,
        default=None,
        help="mesh grid points per axis over the object's box + 10 %% (RO-MAP: 64)",
    )
    p.add_argument(
        "--max-side",
        type=int,
        default=None,
        metavar="N",
        help="at most N mesh points per axis at --voxel (the vMAP protocol: 256)",
    )
    p.add_argument(
        "--keep-cavities",
        action="store_true",
        help="do not fill enclosed empty space before meshing (no post-processing)",
    )
    p.add_argument(
        "--seeds",
        type=int,
        default=1,
        metavar="N",
        help="map N times with seeds s, s+1, ... into OUT/seed_<k>/ (default 1)",
    )
    p.add_argument("--format", choices=["ply", "glb"], default="ply", help="mesh file format")
    p.add_argument(
        "--background",
        action="store_true",
        help="also map the background (ignored ids) into meshes/background.*",
    )
    p.add_argument(
        "--background-box",
        type=float,
        nargs=6,
        default=None,
        metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
        help="world box of the background model (a bound per scene, as vMAP's "
        "configs); default: from its first observation, grown online",
    )
    p.add_argument(
        "--background-kind",
        choices=["hashgrid", "vmap_mlp"],
        default=None,
        help="the background's model: hashgrid (default: the object model, larger "
        "tables) or vmap_mlp (vMAP's MLP with positional encoding, its rays and "
        "parameters: the paper's, set by workflows/paper-map*.yaml)",
    )
    p.add_argument(
        "--background-voxel", type=float, default=0.02, help="background mesh voxel size in metres"
    )
    p.add_argument("--library", type=Path, default=None, help="prior library (.h5)")
    p.add_argument("--encoder", type=Path, default=None, help="ONNX CLIP image encoder")
    p.add_argument(
        "--retrieval",
        choices=["auto", "clip", "geometry"],
        default=None,
        help="how --library objects are found: clip (--encoder, a library with "
        "embeddings), geometry (box extents and colours, no weights needed), auto "
        "(default: clip when both are there, else geometry)",
    )
    p.add_argument("--prior-tries", type=int, default=3, help="keyframes tried per object")
    p.add_argument(
        "--async-priors",
        action="store_true",
        help="retrieve and register in a worker thread while mapping goes on "
        "(the paper's suggestion); accepted priors start between frames",
    )
    p.add_argument(
        "--oracle-priors",
        action="store_true",
        help="ground-truth retrieval and registration (the paper's tables): each "
        "object starts from the library object of its instance id, in its stored "
        "frame (a library built from this scene); no encoder needed",
    )
    p.add_argument(
        "--save-models",
        action="store_true",
        help="also write each object's model, box, frame and keyframe poses into "
        "OUT/models/ (priorlib build OUT -o LIB.h5 makes library entries of them)",
    )
    p.add_argument("--device", default=None, help="torch device: auto, cpu, cuda")
    p.add_argument("--quiet", action="store_true", help="no progress bar")

    return finish_parser(p, version())


def main(argv: list[str] | None = None, prog: str = "priorlib-map") -> int:
    args = build_parser(prog).parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    args.prog = prog
    try:
        return run(args)
    except InputError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the disk filled up, or turned read-only, during the work
        from online.outcheck import disk_error_exit

        return disk_error_exit(exc, prog)


def run(args: argparse.Namespace) -> int:
    _check_flags(args)
    if args.voxel is None and args.grid is None:
        args.voxel = 0.01 if args.method == "tsdf-scene" else 0.005
    if args.seeds > 1:
        return _run_seeds(args)
    return _run_one(args)


def _run_seeds(args: argparse.Namespace) -> int:
    """``--seeds N``: N complete runs into ``OUT/seed_<k>/`` with seeds s + k, and
    ``OUT/seeds.json`` = {"seeds": [s, ...], "runs": ["seed_0", ...]}, all atomically."""
    from copy import copy

    check_out_dir(args.out, "seeds.json")
    base = 0 if args.method != "neural" else mapper_config(args).seed
    seeds = [base + k for k in range(args.seeds)]
    rc = 0
    with atomic_dir(args.out, "seeds.json") as tmp:
        for k, s in enumerate(seeds):
            sub = copy(args)
            sub.out, sub.seed, sub.seeds = tmp / f"seed_{k}", s, 1
            sub.shown = args.out / f"seed_{k}"  # the path once in place, for messages
            print(f"priorlib-map: run {k + 1}/{len(seeds)}, seed {s}", file=sys.stderr)
            rc = max(rc, _run_one(sub))  # 1 when a run had no surface: said by that run
        doc = {
            "seeds": seeds,
            "runs": [f"seed_{k}" for k in range(len(seeds))],
            "method": args.method,
        }
        (tmp / "seeds.json").write_text(json.dumps(doc, indent=1))
    if args.method != "neural":
        print(
            f"priorlib-map: note: {args.method} is deterministic: the {len(seeds)} runs are "
            "the same",
            file=sys.stderr,
        )
    print(f"{args.out}: {len(seeds)} runs (seeds {seeds})")
    return rc


def _run_one(args: argparse.Namespace) -> int:

    check_out_dir(args.out, "report.json")

    check_writable(args.out)  # read-only or full: said now, not after the mapping
    seq = open_sequence(args)
    if getattr(seq, "has_labels", True) is False:
        print(
            f"priorlib-map: warning: {args.sequence / 'label-filt'} not found: ScanNet's walls "
            "and floors stay objects unless --ignore names their ids",
            file=sys.stderr,
        )
    camera = seq.camera()  # the images must fit the camera: checked before any work
    idx = list(range(0, len(seq), max(1, args.stride)))
    if args.frames > 0:
        idx = idx[: args.frames]
    try:
        cfg, mapper = make_mapper(args, seq, idx)
    except ValueError as exc:  # a setting out of range (the configs check themselves)
        if isinstance(exc, InputError):
            raise
        raise InputError(args.config, f"bad mapper settings: {exc}") from exc
    t0 = time.perf_counter()
    log, frame_s = map_frames(args, seq, idx, mapper, cfg.ignore_ids)
    t_map = time.perf_counter() - t0
    run_info = {
        "camera": camera,
        "frame_numbers": [seq.number(i) for i in idx],
        "run": run_record(args),
    }
    cam = None
    if args.save_models and idx:
        d0, K0, _ = seq.depth_frame(idx[0])
        cam = (d0.shape, K0)
    write_output(args, mapper, cfg, log, len(idx), t_map, frame_s, run_info, cam)
    n_obj = len([k for k in log if k not in (BACKGROUND, SCENE)])
    empty = {k: o["no_surface"] for k, o in sorted(log.items()) if "no_surface" in o}
    extra = " and the background" if BACKGROUND in log else ""
    if args.method == "tsdf-scene":
        faces = log.get(SCENE, {}).get("faces", 0)
        if faces == 0:
            print(
                f"priorlib-map: error: the scene volume is empty ({len(idx)} frames, no "
                "depth fused or no surface)",
                file=sys.stderr,
            )
        shown = getattr(args, "shown", args.out)
        print(f"{shown}: one scene mesh ({faces} faces) from {len(idx)} frames")
        return 0 if faces else 1
    if n_obj == 0:
        print(
            f"priorlib-map: error: no object was observed in {len(idx)} frames (an object "
            f"needs >= {cfg.min_pixels} pixels with depth in its mask; ignored ids "
            f"{list(cfg.ignore_ids)})",
            file=sys.stderr,
        )
    for k, why in empty.items():
        name = "background" if k == BACKGROUND else object_name(k)
        print(f"priorlib-map: warning: {name} has no surface: {why}", file=sys.stderr)
    if args.background and BACKGROUND not in log:
        print(
            "priorlib-map: warning: --background, but no frame had background pixels with depth",
            file=sys.stderr,
        )
    n_surf = n_obj - len([k for k in empty if k != BACKGROUND])
    shown = getattr(args, "shown", args.out)
    print(f"{shown}: {n_obj} objects{extra} from {len(idx)} frames, {n_surf} with a surface")
    if n_obj and not n_surf:
        print(
            f"priorlib-map: error: none of the {n_obj} objects has a surface (see "
            f"{shown / 'report.json'}: no_surface)",
            file=sys.stderr,
        )
    return 0 if n_surf else 1


def _check_flags(args) -> None:
    """Flag combinations that cannot work: InputError before anything is read."""
    if args.erode < 0:
        raise InputError(None, f"--erode must be >= 0, got {args.erode}")
    for flag, v, lo in (
        ("--voxel", args.voxel, 1e-6),
        ("--grid", args.grid, 2),
        ("--rays", args.rays, 1),
        ("--keyframe-every", args.keyframe_every, 1),
        ("--steps-per-frame", args.steps_per_frame, 0),
        ("--stride", args.stride, 1),
        ("--frames", args.frames, 0),
        ("--background-voxel", args.background_voxel, 1e-6),
        ("--prior-tries", args.prior_tries, 0),
        ("--seeds", args.seeds, 1),
        ("--max-side", args.max_side, 2),
    ):
        if v is not None and v < lo:
            raise InputError(None, f"{flag} must be >= {lo:g}, got {v}")
    if args.device is not None:
        from online.model.config import check_device_name
        from online.model.fitting import resolve_device

        try:
            check_device_name(args.device)
            resolve_device(args.device)
        except ValueError as exc:
            raise InputError(None, f"--device: {exc}") from exc
    if args.intrinsics and not (args.intrinsics[0] > 0 and args.intrinsics[1] > 0):
        raise InputError(None, f"--intrinsics: FX and FY must be > 0, got {args.intrinsics[:2]}")
    if args.save_models and args.method != "neural":
        raise InputError(None, "--save-models saves the neural object models (--method neural)")
    if args.background_box is not None:
        b = np.asarray(args.background_box)
        if not (np.isfinite(b).all() and (b[3:] > b[:3]).all()):
            raise InputError(
                None, f"--background-box: need X0 Y0 Z0 < X1 Y1 Z1, finite, got {b.tolist()}"
            )
    if args.oracle_priors and args.library is None:
        raise InputError(None, "--oracle-priors needs --library")
    if args.async_priors and (args.library is None or args.oracle_priors):
        raise InputError(None, "--async-priors goes with --library (without --oracle-priors)")
    if args.library is None and (args.encoder is not None or args.retrieval is not None):
        raise InputError(args.encoder, "--encoder and --retrieval go with --library")
    if args.oracle_priors and args.retrieval is not None:
        raise InputError(None, "--oracle-priors is ground-truth retrieval: no --retrieval")
    if args.retrieval == "clip" and args.encoder is None:
        raise InputError(args.library, "--retrieval clip needs --encoder (priorlib export-clip)")
    if args.retrieval == "geometry" and args.encoder is not None:
        raise InputError(args.encoder, "--retrieval geometry uses no --encoder")


if __name__ == "__main__":
    raise SystemExit(main())
