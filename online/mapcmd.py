"""``priorlib-map SEQUENCE -o OUT [--library LIB.h5 --encoder CLIP.onnx]``: map a sequence.

Reads a posed RGB-D sequence with instance masks (vMAP's Replica layout or a ScanNet export,
:mod:`online.sequence`; ScanNet depth gets the paper's outlier filter), maps every object (:class:`online.mapper.ObjectMapper`) and writes,
atomically (a temporary folder renamed into place):

* ``OUT/meshes/obj_<id>.ply`` (``obj_0004``: :mod:`online.ids`) (or ``.glb``, Y-up as glTF: :mod:`online.gltf`): each object's
  surface, world frame, coloured;
* ``OUT/report.json``: per object the frames it was seen in, keyframes, restarts, prior tries;
  the wall-clock seconds of mapping (reading frames included; per frame in
  ``timing.frame_seconds``) and of mesh extraction;
* ``OUT/config.yaml``: the mapper settings used.

``--method tsdf`` maps the same frames with the paper's baseline instead, object-level TSDF
fusion (:mod:`online.tsdf`, one Open3D volume per object at ``--voxel``), into the same output.

With ``--library`` and ``--encoder`` (the ONNX image tower the library was embedded with:
``priorlib export-clip``), each new object's first ``--prior-tries`` keyframes are matched to the
library (CLIP cosine ≥ the library's threshold, :class:`online.retrieval.Retriever`) and the best
match is registered (:meth:`ObjectMapper.try_prior`); an accepted prior is mapped from then on.
With ``--async-priors`` that runs in a worker thread while mapping goes on (the paper's
suggestion; :class:`online.priors.PriorSearch`). With ``--library`` and ``--oracle-priors``
retrieval and registration are ground truth, as in the paper's tables: an object starts from
the library object built from its own instance.
Exit codes: 0 ok, 2 bad input (the message names the file and the problem).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from online.errors import InputError
from online.ids import instance_arg
from online.tsdf import BACKGROUND  # == online.mapper.BACKGROUND (tested), without torch


def build_parser(prog: str = "priorlib-map") -> argparse.ArgumentParser:
    """The parser of ``priorlib-map`` (also ``priorlib map``: ``prog``)."""
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    p.add_argument(
        "sequence", type=Path, help="sequence folder (vMAP Replica layout or a ScanNet export)"
    )
    p.add_argument(
        "--layout",
        choices=["auto", "replica", "scannet"],
        default="auto",
        help="sequence layout (auto: ScanNet when intrinsic/intrinsic_depth.txt exists)",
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
    p.add_argument("--method", choices=["neural", "tsdf"], default="neural",
                   help="neural: the object models (default); tsdf: the paper's baseline, "
                   "object-level TSDF fusion (Open3D) at --voxel")  # fmt: skip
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
    g = p.add_mutually_exclusive_group()
    g.add_argument("--voxel", type=float, default=0.005, help="mesh voxel size in metres")
    g.add_argument("--grid", type=int, default=None, help="mesh grid points per axis (RO-MAP: 64)")
    p.add_argument("--format", choices=["ply", "glb"], default="ply", help="mesh file format")
    p.add_argument("--background", action="store_true",
                   help="also map the background (ignored ids) into meshes/background.*")  # fmt: skip
    p.add_argument("--background-voxel", type=float, default=0.02,
                   help="background mesh voxel size in metres")  # fmt: skip
    p.add_argument("--library", type=Path, default=None, help="prior library (.h5)")
    p.add_argument("--encoder", type=Path, default=None, help="ONNX CLIP image encoder")
    p.add_argument("--prior-tries", type=int, default=3, help="keyframes tried per object")
    p.add_argument("--async-priors", action="store_true",
                   help="retrieve and register in a worker thread while mapping goes on "
                   "(the paper's suggestion); accepted priors start between frames")  # fmt: skip
    p.add_argument("--oracle-priors", action="store_true",
                   help="ground-truth retrieval and registration (the paper's tables): each "
                   "object starts from the library object of its instance id, in its stored "
                   "frame (a library built from this scene); no encoder needed")  # fmt: skip
    p.add_argument("--device", default=None, help="torch device: auto, cpu, cuda")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    from online.cliformat import finish_parser, version

    return finish_parser(p, version())


def main(argv: list[str] | None = None, prog: str = "priorlib-map") -> int:
    args = build_parser(prog).parse_args(argv)
    try:
        return run(args)
    except InputError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2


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
    return cfg


def _tsdf_config(args):
    """The :class:`online.tsdf.TSDFConfig` of ``--method tsdf``'s flags."""
    from dataclasses import replace

    from online.tsdf import TSDFConfig

    for flag, v in (("--library", args.library), ("--grid", args.grid), ("--rays", args.rays),
                    ("--keyframe-every", args.keyframe_every), ("--device", args.device),
                    ("--steps-per-frame", args.steps_per_frame)):  # fmt: skip
        if v is not None:
            raise InputError(None, f"{flag} is for --method neural, not tsdf")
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

    from online.configs import from_dict
    from online.mapper import MapperConfig

    try:
        data = yaml.safe_load(path.read_text())
        return from_dict(cls or MapperConfig, data if data is not None else {})
    except (OSError, yaml.YAMLError, ValueError, TypeError) as exc:
        raise InputError(path, f"not a mapper config ({' '.join(str(exc).split())})") from exc


def background_box(seq, idx: list[int], ignore_ids, every: int = 10, q: float = 0.5,
                   margin: float = 0.05) -> tuple[tuple, tuple]:  # fmt: skip
    """A box for the background model from the sequence itself (vMAP sets one per scene): the
    ``q`` / 100 − ``q`` percentiles of the background points of every ``every``-th frame, each
    side widened by ``margin`` of the extent. Returns (min xyz, max xyz)."""
    from online.camera import backproject_depth

    pts = []
    for i in idx[::every]:
        f = seq[i]
        bg = np.isin(f.instances, list(ignore_ids)) & (f.depth > 0)
        p = backproject_depth(np.where(bg, f.depth, 0.0), f.K, f.T_world_cam)
        pts.append(p[:: max(1, len(p) // 20000)])
    pts = np.concatenate(pts) if pts else np.zeros((0, 3))
    if len(pts) < 100:
        raise InputError(seq.root, "too few background pixels with depth for --background")
    lo, hi = np.percentile(pts, q, axis=0), np.percentile(pts, 100 - q, axis=0)
    pad = (hi - lo) * margin + 0.01
    return tuple((lo - pad).tolist()), tuple((hi + pad).tolist())


def run(args: argparse.Namespace) -> int:
    from online.atomic import check_out_dir

    _check_flags(args)
    check_out_dir(args.out, "report.json")
    seq = _open_sequence(args)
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
    frame_s: list[float] = []
    log = _map_frames(args, seq, idx, mapper, cfg.ignore_ids, frame_s)
    t_map = time.perf_counter() - t0
    _write_output(args, mapper, cfg, log, len(idx), t_map, frame_s)
    n_obj = len([k for k in log if k != BACKGROUND])
    extra = " and the background" if BACKGROUND in log else ""
    if n_obj == 0:
        print(f"priorlib-map: warning: no object was observed in {len(idx)} frames (an object "
              f"needs >= {cfg.min_pixels} pixels with depth in its mask; ignored ids "
              f"{list(cfg.ignore_ids)})", file=sys.stderr)  # fmt: skip
    if args.background and BACKGROUND not in log:
        print("priorlib-map: warning: --background, but no frame had background pixels with "
              "depth", file=sys.stderr)  # fmt: skip
    print(f"{args.out}: {n_obj} objects{extra} from {len(idx)} frames")
    return 0


def _check_flags(args) -> None:
    """Flag combinations that cannot work: InputError before anything is read."""
    if args.erode < 0:
        raise InputError(None, f"--erode must be >= 0, got {args.erode}")
    for flag, v, lo in (("--voxel", args.voxel, 1e-6), ("--grid", args.grid, 2),
                        ("--rays", args.rays, 1), ("--keyframe-every", args.keyframe_every, 1),
                        ("--steps-per-frame", args.steps_per_frame, 0), ("--stride", args.stride, 1),
                        ("--frames", args.frames, 0), ("--background-voxel", args.background_voxel, 1e-6),
                        ("--prior-tries", args.prior_tries, 0)):  # fmt: skip
        if v is not None and v < lo:
            raise InputError(None, f"{flag} must be >= {lo:g}, got {v}")
    if args.device is not None:
        from online.model.config import check_device_name
        from online.model.fit import resolve_device

        try:
            check_device_name(args.device)
            resolve_device(args.device)
        except ValueError as exc:
            raise InputError(None, f"--device: {exc}") from exc
    if args.intrinsics and not (args.intrinsics[0] > 0 and args.intrinsics[1] > 0):
        raise InputError(None, f"--intrinsics: FX and FY must be > 0, got {args.intrinsics[:2]}")
    if args.oracle_priors and args.library is None:
        raise InputError(None, "--oracle-priors needs --library")
    if args.async_priors and (args.encoder is None or args.oracle_priors):
        raise InputError(None, "--async-priors goes with --library and --encoder")
    if not args.oracle_priors and (args.library is None) != (args.encoder is None):
        raise InputError(args.library or args.encoder, "--library and --encoder go together")


def _open_sequence(args):
    """The sequence of ``args.sequence``: a ScanNet export (``--layout``) or vMAP's Replica."""
    from online.sequence import ScanNetSequence, VmapReplicaSequence

    scannet = args.layout == "scannet" or (
        args.layout == "auto" and (args.sequence / "intrinsic" / "intrinsic_depth.txt").is_file()
    )
    if scannet:
        return ScanNetSequence(args.sequence)
    K = None
    if args.intrinsics:
        fx, fy, cx, cy = args.intrinsics
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return VmapReplicaSequence(args.sequence, K=K)


def _make_mapper(args, seq, idx):
    """(config, mapper) of ``--method``: the neural :class:`ObjectMapper` or the TSDF."""
    if args.method == "tsdf":
        from online.tsdf import ObjectTSDF

        cfg = _tsdf_config(args)
        return cfg, ObjectTSDF(cfg)
    from dataclasses import replace

    from online.mapper import ObjectMapper

    cfg = _config(args)
    if cfg.background and cfg.background_box is None:
        cfg = replace(cfg, background_box=background_box(seq, idx, cfg.ignore_ids))
    return cfg, ObjectMapper(cfg)


def _map_frames(args, seq, idx, mapper, ignore, frame_s: list | None = None) -> dict[int, dict]:
    """Feed the frames (eroded with ``--erode``) to the mapper, trying priors on keyframes.
    Returns per track id its frames, keyframes, restarts and prior tries; appends each frame's
    wall-clock seconds (reading it included) to ``frame_s``."""
    from online.sequence import erode_object_depth

    priors = _priors(args) if args.library else None
    log: dict[int, dict] = {}
    for i in _progress(idx, args.quiet):
        t0 = time.perf_counter()
        frame = seq[i].astuple()
        if args.erode:
            frame = (frame[0], erode_object_depth(frame[1], frame[2], args.erode, ignore),
                     *frame[2:])  # fmt: skip
        if priors is not None:
            priors.collect(mapper, i)
        rep = mapper.add_frame(*frame)
        for iid in rep["observed"]:
            o = log.setdefault(iid, {"frames": [], "keyframes": [], "restarts": 0, "prior": []})
            o["frames"].append(i)
            if iid in rep["keyframes"]:
                o["keyframes"].append(i)
                if priors is not None and iid != BACKGROUND:
                    priors.attempt(mapper, iid, frame, o["prior"], i)
            o["restarts"] += iid in rep["restarts"]
        if frame_s is not None:
            frame_s.append(time.perf_counter() - t0)
    if priors is not None:
        priors.close(mapper, len(seq))
    return log


def _mesh(args, mapper, iid: int):
    if args.method == "tsdf":
        return mapper.mesh(iid)
    if iid == BACKGROUND:
        return mapper.mesh(iid, voxel=args.background_voxel)
    return mapper.mesh(iid, voxel=args.voxel, grid=args.grid)


def _write_output(args, mapper, cfg, log: dict, n_frames: int, t_map: float,
                  frame_s: list | None = None) -> None:  # fmt: skip
    """meshes/, report.json and config.yaml into ``args.out``, atomically."""
    from online.atomic import atomic_dir
    from online.configs import dump_yaml
    from online.gltf import export_mesh
    from online.ids import object_name

    t0 = time.perf_counter()
    with atomic_dir(args.out, "report.json") as tmp:
        (tmp / "meshes").mkdir()
        for iid, o in sorted(log.items()):
            name = "background" if iid == BACKGROUND else object_name(iid)
            try:
                mesh = _mesh(args, mapper, iid)
            except ValueError as exc:  # e.g. a box too large for this voxel: report, go on
                o["faces"], o["mesh_error"] = 0, str(exc)
                continue
            o["faces"] = int(len(mesh.faces))
            if len(mesh.faces):
                export_mesh(mesh, tmp / "meshes" / f"{name}.{args.format}")  # GLB: Y-up
        timing = {"map_seconds": round(t_map, 3),
                  "seconds_per_frame": round(t_map / max(n_frames, 1), 4),
                  "mesh_seconds": round(time.perf_counter() - t0, 3),
                  "frame_seconds": [round(t, 4) for t in frame_s or []]}  # fmt: skip
        doc = {"sequence": str(args.sequence.resolve()), "method": args.method,
               "erode": args.erode, "frames_used": n_frames, "timing": timing,
               "objects": {object_name(k): v for k, v in sorted(log.items()) if k != BACKGROUND}}  # fmt: skip
        if BACKGROUND in log:
            doc["background"] = {**log[BACKGROUND], "box": getattr(cfg, "background_box", None)}
        (tmp / "report.json").write_text(json.dumps(doc, indent=1, default=_jsonable))
        (tmp / "config.yaml").write_text(dump_yaml(cfg))


def _priors(args):
    """The prior source of ``--library``: CLIP retrieval + registration, or the oracle."""
    from online.library import Library
    from online.priors import OraclePriors, PriorSearch

    library = Library(args.library)
    if args.oracle_priors:
        return OraclePriors(library)
    from online.encoder import OnnxImageEncoder

    return PriorSearch.from_library(library, OnnxImageEncoder(args.encoder), args.prior_tries,
                                    asynchronous=args.async_priors)  # fmt: skip


def _jsonable(v):
    if isinstance(v, (np.integer, np.floating)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"not JSON-able: {type(v).__name__}")


def _progress(it, quiet: bool):
    if quiet:
        return it
    from online.progress import progress

    return progress(it, desc="mapping", unit="frame")


if __name__ == "__main__":
    raise SystemExit(main())
