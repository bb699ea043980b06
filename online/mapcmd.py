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
from online.cliformat import finish_parser, version
from online.configs import dump_yaml, from_dict
from online.encoder import OnnxImageEncoder
from online.errors import InputError
from online.gltf import export_mesh
from online.ids import instance_arg, object_name
from online.library import Library, priorlib_version
from online.outcheck import check_writable
from online.priors import OraclePriors, PriorSearch
from online.progress import progress
from online.sequences import ScanNetSequence, VmapReplicaSequence
from online.sequences.frame import eroded
from online.sequences.niceslam import is_niceslam_replica, no_masks_error
from online.tsdf import (  # BACKGROUND == online.mapper's (tested), no torch
    BACKGROUND,
    SCENE,
    TSDFConfig,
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
    p.add_argument("--method", choices=["neural", "tsdf", "tsdf-scene"], default="neural",
                   help="neural: the object models (default); tsdf: the paper's baseline, "
                   "object-level TSDF fusion (Open3D) at --voxel; tsdf-scene: one TSDF volume "
                   "for the whole scene (Table 3's TSDF row, 1 cm)")  # fmt: skip
    p.add_argument("--intrinsics", type=float, nargs=4, default=None, metavar=("FX", "FY", "CX", "CY"),
                   help="camera intrinsics (default: Replica's 600 600 599.5 339.5)")  # fmt: skip
    p.add_argument("--config", type=Path, default=None,
                   help="mapper settings (YAML, e.g. a run's config.yaml); flags override it")  # fmt: skip
    p.add_argument("--erode", type=int, default=0, metavar="PX",
                   help="drop object depths within PX pixels of another id (the paper's mask "
                   "erosion for real sequences; 0 = off)")  # fmt: skip
    p.add_argument("--frames", type=int, default=0, help="use the first N frames (0 = all)")
    p.add_argument("--stride", type=int, default=1, help="use every k-th frame")
    p.add_argument("--rays", type=int, default=None, help="rays per object and step (9600)")
    p.add_argument("--keyframe-every", type=int, default=None, help="keyframe interval (25)")
    p.add_argument("--steps-per-frame", type=int, default=None, help="steps per frame (3)")
    p.add_argument("--pause", action=argparse.BooleanOptionalAction, default=None,
                   help="pause objects out of view once they have had MapperConfig.pause_steps "
                   "steps on their keyframes, until seen again (default: off, MapperConfig.pause)")  # fmt: skip
    g = p.add_mutually_exclusive_group()
    g.add_argument("--voxel", type=float, default=None,
                   help="mesh voxel size in metres (0.005; tsdf-scene: 0.01)")  # fmt: skip
    g.add_argument("--grid", type=int, default=None,
                   help="mesh grid points per axis over the object's box + 10 %% (RO-MAP: 64)")  # fmt: skip
    p.add_argument("--max-side", type=int, default=None, metavar="N",
                   help="at most N mesh points per axis at --voxel (the vMAP protocol: 256)")  # fmt: skip
    p.add_argument("--keep-cavities", action="store_true",
                   help="do not fill enclosed empty space before meshing (no post-processing)")  # fmt: skip
    p.add_argument("--seeds", type=int, default=1, metavar="N",
                   help="map N times with seeds s, s+1, ... into OUT/seed_<k>/ (default 1)")  # fmt: skip
    p.add_argument("--format", choices=["ply", "glb"], default="ply", help="mesh file format")
    p.add_argument("--background", action="store_true",
                   help="also map the background (ignored ids) into meshes/background.*")  # fmt: skip
    p.add_argument("--background-box", type=float, nargs=6, default=None,
                   metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
                   help="world box of the background model (a bound per scene, as vMAP's "
                   "configs); default: from its first observation, grown online")  # fmt: skip
    p.add_argument("--background-kind", choices=["hashgrid", "vmap_mlp"], default=None,
                   help="the background's model: hashgrid (default: the object model, larger "
                   "tables) or vmap_mlp (vMAP's MLP with positional encoding, its rays and "
                   "parameters: the paper's, set by workflows/paper-map*.yaml)")  # fmt: skip
    p.add_argument("--background-voxel", type=float, default=0.02,
                   help="background mesh voxel size in metres")  # fmt: skip
    p.add_argument("--library", type=Path, default=None, help="prior library (.h5)")
    p.add_argument("--encoder", type=Path, default=None, help="ONNX CLIP image encoder")
    p.add_argument("--retrieval", choices=["auto", "clip", "geometry"], default=None,
                   help="how --library objects are found: clip (--encoder, a library with "
                   "embeddings), geometry (box extents and colours, no weights needed), auto "
                   "(default: clip when both are there, else geometry)")  # fmt: skip
    p.add_argument("--prior-tries", type=int, default=3, help="keyframes tried per object")
    p.add_argument("--async-priors", action="store_true",
                   help="retrieve and register in a worker thread while mapping goes on "
                   "(the paper's suggestion); accepted priors start between frames")  # fmt: skip
    p.add_argument("--oracle-priors", action="store_true",
                   help="ground-truth retrieval and registration (the paper's tables): each "
                   "object starts from the library object of its instance id, in its stored "
                   "frame (a library built from this scene); no encoder needed")  # fmt: skip
    p.add_argument("--save-models", action="store_true",
                   help="also write each object's model, box, frame and keyframe poses into "
                   "OUT/models/ (priorlib build OUT -o LIB.h5 makes library entries of them)")  # fmt: skip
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


def _config(args):
    from dataclasses import replace

    from online.mapper import MapperConfig

    cfg = MapperConfig() if args.config is None else load_config(args.config)
    fit = cfg.fit
    if args.rays is not None:
        fit = replace(fit, rays=args.rays)
    if args.device is not None:
        fit = replace(fit, device=args.device)
    cfg = replace(cfg, fit=fit)
    if args.keyframe_every is not None:
        cfg = replace(cfg, keyframe_every=args.keyframe_every)
    if args.steps_per_frame is not None:
        cfg = replace(cfg, steps_per_frame=args.steps_per_frame)
    if args.ignore is not None:
        cfg = replace(cfg, ignore_ids=tuple(sorted({0, *args.ignore})))
    if args.background:
        cfg = replace(cfg, background=True)
    if args.pause is not None:
        cfg = replace(cfg, pause=args.pause)
    if args.keep_cavities:
        cfg = replace(cfg, fill_cavities=False)
    if getattr(args, "seed", None) is not None:
        cfg = replace(cfg, seed=args.seed)
    if args.background_box is not None:
        b = args.background_box
        cfg = replace(cfg, background_box=(tuple(b[:3]), tuple(b[3:])))
    if args.background_kind is not None:
        cfg = replace(cfg, background_kind=args.background_kind)
    return cfg


def _tsdf_config(args):
    """The :class:`online.tsdf.TSDFConfig` of ``--method tsdf``'s flags."""
    from dataclasses import replace


    for flag, v in (("--library", args.library), ("--grid", args.grid), ("--rays", args.rays),
                    ("--keyframe-every", args.keyframe_every), ("--device", args.device),
                    ("--steps-per-frame", args.steps_per_frame), ("--pause", args.pause),
                    ("--max-side", args.max_side),
                    ("--keep-cavities", args.keep_cavities or None),
                    ("--background-box", args.background_box),
                    ("--background-kind", args.background_kind)):  # fmt: skip
        if v is not None:
            raise InputError(None, f"{flag} is for --method neural, not {args.method}")
    if args.method == "tsdf-scene" and args.background:
        raise InputError(None, "--background: the tsdf-scene volume holds the background already")
    cfg = TSDFConfig() if args.config is None else load_config(args.config, TSDFConfig)
    cfg = replace(cfg, voxel=args.voxel, background=cfg.background or args.background,
                  background_voxel=args.background_voxel)  # fmt: skip
    if args.ignore is not None:
        cfg = replace(cfg, ignore_ids=tuple(sorted({0, *args.ignore})))
    return cfg


def load_config(path: Path, cls=None):
    """A config (default :class:`online.mapper.MapperConfig`) from YAML (strict keys);
    InputError names the file."""
    import yaml

    from online.mapper import MapperConfig

    try:
        data = yaml.safe_load(path.read_text())
        return from_dict(cls or MapperConfig, data if data is not None else {})
    except (OSError, yaml.YAMLError, ValueError, TypeError) as exc:
        raise InputError(path, f"not a mapper config ({' '.join(str(exc).split())})") from exc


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
    base = 0 if args.method != "neural" else _config(args).seed
    seeds = [base + k for k in range(args.seeds)]
    rc = 0
    with atomic_dir(args.out, "seeds.json") as tmp:
        for k, s in enumerate(seeds):
            sub = copy(args)
            sub.out, sub.seed, sub.seeds = tmp / f"seed_{k}", s, 1
            sub.shown = args.out / f"seed_{k}"  # the path once in place, for messages
            print(f"priorlib-map: run {k + 1}/{len(seeds)}, seed {s}", file=sys.stderr)
            rc = max(rc, _run_one(sub))  # 1 when a run had no surface: said by that run
        doc = {"seeds": seeds, "runs": [f"seed_{k}" for k in range(len(seeds))],
               "method": args.method}  # fmt: skip
        (tmp / "seeds.json").write_text(json.dumps(doc, indent=1))
    if args.method != "neural":
        print(f"priorlib-map: note: {args.method} is deterministic: the {len(seeds)} runs are "
              "the same", file=sys.stderr)  # fmt: skip
    print(f"{args.out}: {len(seeds)} runs (seeds {seeds})")
    return rc


def _run_one(args: argparse.Namespace) -> int:

    check_out_dir(args.out, "report.json")

    check_writable(args.out)  # read-only or full: said now, not after the mapping
    seq = _open_sequence(args)
    if getattr(seq, "has_labels", True) is False:
        print(f"priorlib-map: warning: {args.sequence / 'label-filt'} not found: ScanNet's walls "
              "and floors stay objects unless --ignore names their ids", file=sys.stderr)  # fmt: skip
    camera = seq.camera()  # the images must fit the camera: checked before any work
    idx = list(range(0, len(seq), max(1, args.stride)))
    if args.frames > 0:
        idx = idx[: args.frames]
    try:
        cfg, mapper = _make_mapper(args, seq, idx)
    except ValueError as exc:  # a setting out of range (the configs check themselves)
        if isinstance(exc, InputError):
            raise
        raise InputError(args.config, f"bad mapper settings: {exc}") from exc
    t0 = time.perf_counter()
    log, frame_s = _map_frames(args, seq, idx, mapper, cfg.ignore_ids)
    t_map = time.perf_counter() - t0
    run_info = {"camera": camera, "frame_numbers": [seq.number(i) for i in idx],
                "run": _run_record(args)}  # fmt: skip
    cam = None
    if args.save_models and idx:
        d0, K0, _ = seq.depth_frame(idx[0])
        cam = (d0.shape, K0)
    _write_output(args, mapper, cfg, log, len(idx), t_map, frame_s, run_info, cam)
    n_obj = len([k for k in log if k not in (BACKGROUND, SCENE)])
    empty = {k: o["no_surface"] for k, o in sorted(log.items()) if "no_surface" in o}
    extra = " and the background" if BACKGROUND in log else ""
    if args.method == "tsdf-scene":
        faces = log.get(SCENE, {}).get("faces", 0)
        if faces == 0:
            print(f"priorlib-map: error: the scene volume is empty ({len(idx)} frames, no "
                  "depth fused or no surface)", file=sys.stderr)  # fmt: skip
        shown = getattr(args, "shown", args.out)
        print(f"{shown}: one scene mesh ({faces} faces) from {len(idx)} frames")
        return 0 if faces else 1
    if n_obj == 0:
        print(f"priorlib-map: error: no object was observed in {len(idx)} frames (an object "
              f"needs >= {cfg.min_pixels} pixels with depth in its mask; ignored ids "
              f"{list(cfg.ignore_ids)})", file=sys.stderr)  # fmt: skip
    for k, why in empty.items():
        name = "background" if k == BACKGROUND else object_name(k)
        print(f"priorlib-map: warning: {name} has no surface: {why}", file=sys.stderr)
    if args.background and BACKGROUND not in log:
        print("priorlib-map: warning: --background, but no frame had background pixels with "
              "depth", file=sys.stderr)  # fmt: skip
    n_surf = n_obj - len([k for k in empty if k != BACKGROUND])
    shown = getattr(args, "shown", args.out)
    print(f"{shown}: {n_obj} objects{extra} from {len(idx)} frames, {n_surf} with a surface")
    if n_obj and not n_surf:
        print(f"priorlib-map: error: none of the {n_obj} objects has a surface (see "
              f"{shown / 'report.json'}: no_surface)", file=sys.stderr)  # fmt: skip
    return 0 if n_surf else 1


def _check_flags(args) -> None:
    """Flag combinations that cannot work: InputError before anything is read."""
    if args.erode < 0:
        raise InputError(None, f"--erode must be >= 0, got {args.erode}")
    for flag, v, lo in (("--voxel", args.voxel, 1e-6), ("--grid", args.grid, 2),
                        ("--rays", args.rays, 1), ("--keyframe-every", args.keyframe_every, 1),
                        ("--steps-per-frame", args.steps_per_frame, 0), ("--stride", args.stride, 1),
                        ("--frames", args.frames, 0), ("--background-voxel", args.background_voxel, 1e-6),
                        ("--prior-tries", args.prior_tries, 0), ("--seeds", args.seeds, 1),
                        ("--max-side", args.max_side, 2)):  # fmt: skip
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
            raise InputError(None, f"--background-box: need X0 Y0 Z0 < X1 Y1 Z1, finite, got "
                             f"{b.tolist()}")  # fmt: skip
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


def _open_sequence(args):
    """The sequence of ``args.sequence``: a ScanNet export (``--layout``) or vMAP's Replica."""

    scannet = args.layout == "scannet" or (
        args.layout == "auto" and (args.sequence / "intrinsic" / "intrinsic_depth.txt").is_file()
    )
    if scannet:
        return ScanNetSequence(args.sequence)

    if args.layout == "niceslam" or (args.layout == "auto" and is_niceslam_replica(args.sequence)):
        raise no_masks_error(args.sequence)
    K = None
    if args.intrinsics:
        fx, fy, cx, cy = args.intrinsics
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return VmapReplicaSequence(args.sequence, K=K)


def _make_mapper(args, seq, idx):
    """(config, mapper) of ``--method``: the neural :class:`ObjectMapper` or the TSDF."""
    if args.method in ("tsdf", "tsdf-scene"):
        from online.tsdf import ObjectTSDF, SceneTSDF

        cfg = _tsdf_config(args)
        return cfg, (ObjectTSDF if args.method == "tsdf" else SceneTSDF)(cfg)
    from online.mapper import ObjectMapper

    cfg = _config(args)
    return cfg, ObjectMapper(cfg)


def _map_frames(args, seq, idx, mapper, ignore) -> tuple[dict[int, dict], list[float]]:
    """Feed the frames (eroded with ``--erode``) to the mapper, trying priors on keyframes.
    Returns (per track id its frames, keyframes, restarts, prior tries, steps and frames
    paused; each frame's ``add_frame`` seconds)."""

    priors = _priors(args) if args.library else None
    args.prior_kind = getattr(priors, "kind", None)
    log: dict[int, dict] = {}
    n = -1
    frame_s: list[float] = []
    for i in _progress(idx, args.quiet):
        n = seq.number(i)  # the log names frames by file number (ScanNet skips some)
        frame = eroded(seq[i], args.erode, ignore)
        if priors is not None:
            priors.collect(mapper, n)
        t0 = time.perf_counter()
        rep = mapper.add_frame(frame)
        frame_s.append(time.perf_counter() - t0)
        for iid in rep["observed"]:
            o = log.setdefault(iid, {"frames": [], "keyframes": [], "restarts": 0, "prior": []})
            o["frames"].append(n)
            if iid in rep["keyframes"]:
                o["keyframes"].append(n)
                if priors is not None and iid != BACKGROUND:
                    priors.attempt(mapper, iid, frame, o["prior"], n)
            o["restarts"] += iid in rep["restarts"]
    if priors is not None:
        priors.close(mapper, n + 1)
    for iid, o in log.items():  # what each neural track cost (the TSDF has no steps)
        t = getattr(mapper, "tracks", {}).get(iid)
        if t is not None:
            o["steps"], o["frames_paused"] = t.steps, t.frames_paused
    return log, frame_s


def _run_record(args) -> dict:
    """What ran: priorlib's version, the command line, the library, stride, voxel ..."""

    def path(p):
        return None if p is None else str(Path(p).resolve())

    return {"priorlib_version": priorlib_version(), "command": [getattr(args, "prog", "priorlib-map"), *getattr(args, "argv", [])],
            "library": path(args.library), "encoder": path(args.encoder),
            "oracle_priors": bool(args.oracle_priors), "layout": args.layout,
            "stride": args.stride, "frames_limit": args.frames, "voxel": args.voxel,
            "grid": args.grid, "background_voxel": args.background_voxel,
            "format": args.format}  # fmt: skip


def _mesh(args, mapper, cfg, iid: int):
    if args.method != "neural":
        return mapper.mesh(iid)
    if iid == BACKGROUND:
        return mapper.mesh(iid, voxel=args.background_voxel, max_side=args.max_side)
    return mapper.mesh(iid, voxel=args.voxel, grid=args.grid, max_side=args.max_side,
                       fill_cavities=cfg.fill_cavities)  # fmt: skip


def _write_output(args, mapper, cfg, log: dict, n_frames: int, t_map: float,
                  frame_s: list[float], run_info: dict, cam=None) -> None:  # fmt: skip
    """meshes/, report.json, config.yaml (and models/ with ``--save-models``: ``cam`` =
    (image hw, K)) into ``args.out``, atomically; ``frame_s``: the seconds of each frame's
    ``add_frame`` (frame reading, erosion and prior tries left out)."""

    t0 = time.perf_counter()
    with atomic_dir(args.out, "report.json") as tmp:
        (tmp / "meshes").mkdir()
        for iid, o in sorted(log.items()):
            name = {BACKGROUND: "background", SCENE: "scene"}.get(iid) or object_name(iid)
            try:
                mesh = _mesh(args, mapper, cfg, iid)
            except ValueError as exc:  # e.g. a box too large for this voxel: report, go on
                o["faces"], o["mesh_error"] = 0, str(exc)
                o["no_surface"] = f"its mesh cannot be extracted: {exc}"
                continue
            o["faces"] = int(len(mesh.faces))
            if len(mesh.faces):
                export_mesh(mesh, tmp / "meshes" / f"{name}.{args.format}")  # GLB: Y-up
            else:
                o["no_surface"] = _why_empty(args, mapper, iid, o)
        timing = {"map_seconds": round(t_map, 3),
                  "seconds_per_frame": round(t_map / max(n_frames, 1), 4),
                  "frame_seconds_median": round(float(np.median(frame_s)), 4) if frame_s else None,
                  "frame_seconds_p95": round(float(np.percentile(frame_s, 95)), 4) if frame_s else None,
                  "mesh_seconds": round(time.perf_counter() - t0, 3),
                  "frame_seconds": [round(t, 4) for t in frame_s]}  # fmt: skip
        no_surface = {("background" if k == BACKGROUND else object_name(k)): o["no_surface"]
                      for k, o in sorted(log.items()) if "no_surface" in o}  # fmt: skip
        doc = {"sequence": str(args.sequence.resolve()), "method": args.method,
               "no_surface": no_surface,
               "erode": args.erode, "frames_used": n_frames, **run_info, "timing": timing,
               "objects": {object_name(k): v for k, v in sorted(log.items())
                           if k not in (BACKGROUND, SCENE)}}  # fmt: skip
        if getattr(args, "prior_kind", None):
            doc["priors"] = prior_report(args.prior_kind, log)
        if BACKGROUND in log:
            doc["background"] = {**log[BACKGROUND], "box": _background_box(mapper)}
        if SCENE in log:
            doc["scene"] = log[SCENE]
        if getattr(args, "seed", None) is not None:
            doc["seed"] = args.seed
        (tmp / "report.json").write_text(json.dumps(doc, indent=1, default=_jsonable))
        (tmp / "config.yaml").write_text(dump_yaml(cfg))
        if args.save_models and cam is not None:
            from online.savemodels import save_models

            save_models(tmp, mapper, log, cam[0], cam[1], str(args.sequence.resolve()),
                        BACKGROUND)  # fmt: skip


def _why_empty(args, mapper, iid: int, o: dict) -> str:
    """Why an observed object's surface is empty: the steps (neural) or frames (TSDF) it got."""
    n = len(o["frames"])
    if args.method == "tsdf":
        return (f"fused from {n} frame(s), its volume has no zero crossing with weight >= "
                f"{mapper.cfg.min_weight}")  # fmt: skip
    t = mapper.tracks[iid]
    return (f"its model had {t.steps} optimisation step(s) over {n} frame(s) seen, "
            f"{len(o['keyframes'])} keyframe(s): too few to learn its occupancy (map more "
            "frames or raise --steps-per-frame)")  # fmt: skip


def _background_box(mapper):
    """The background model's final (min xyz, max xyz) box (given, or grown online), None for
    the TSDF (no box)."""
    t = getattr(mapper, "tracks", {}).get(BACKGROUND)
    if t is None:
        return None
    return (np.asarray(t.model.box_min).tolist(), np.asarray(t.model.box_max).tolist())


def _priors(args):
    """The prior source of ``--library``: CLIP retrieval + registration, or the oracle."""

    library = Library(args.library)
    if args.oracle_priors:
        return OraclePriors(library)
    kind = args.retrieval or "auto"
    if kind == "auto":
        kind = "clip" if args.encoder is not None and library.has_embeddings else "geometry"
        if args.encoder is not None and kind == "geometry":
            print(f"priorlib-map: {args.library}: no embeddings, so geometric retrieval "
                  f"(--encoder unused)", file=sys.stderr)  # fmt: skip
    if kind == "geometry":
        return PriorSearch.from_geometry(library, args.prior_tries, args.async_priors)

    return PriorSearch.from_library(library, OnnxImageEncoder(args.encoder), args.prior_tries,
                                    asynchronous=args.async_priors)  # fmt: skip


def prior_report(kind: str, log: dict) -> dict:
    """report.json's ``priors``: the retrieval kind and every registration try per object
    (moved out of the objects' ``prior`` entries, with the frame of its keyframe), their count
    and mean seconds, and the accepted library object per object."""
    tries, accepted = {}, {}
    for iid, o in sorted(log.items()):
        if iid == BACKGROUND:
            continue
        for e in o.get("prior", []):
            for c in e.pop("candidates", []):
                tries.setdefault(object_name(iid), []).append({"frame": e["frame"], **c})
            if e.get("accepted"):
                accepted[object_name(iid)] = e.get("match")
    secs = [c["seconds"] for t in tries.values() for c in t]
    return {"retrieval": kind, "tries": tries, "n_tries": len(secs),
            "seconds_per_try": round(float(np.mean(secs)), 4) if secs else None,
            "accepted": accepted}  # fmt: skip


def _jsonable(v):
    if isinstance(v, (np.integer, np.floating)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"not JSON-able: {type(v).__name__}")


def _progress(it, quiet: bool):
    if quiet:
        return it

    return progress(it, desc="mapping", unit="frame")


if __name__ == "__main__":
    raise SystemExit(main())
