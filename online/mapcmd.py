"""``priorlib-map SEQUENCE -o OUT [--library LIB.h5 --encoder CLIP.onnx]``: map a sequence.

Reads a posed RGB-D sequence with instance masks (vMAP's Replica layout or a ScanNet export,
:mod:`online.sequence`; ScanNet depth gets the paper's outlier filter), maps every object (:class:`online.mapper.ObjectMapper`) and writes,
atomically (a temporary folder renamed into place):

* ``OUT/meshes/obj_<id>.ply`` (or ``.glb``): each object's surface, world frame, coloured;
* ``OUT/report.json``: per object the frames it was seen in, keyframes, restarts, prior tries;
* ``OUT/config.yaml``: the mapper settings used.

With ``--library`` and ``--encoder`` (the ONNX image tower the library was embedded with:
``priorlib export-clip``), each new object's first ``--prior-tries`` keyframes are matched to the
library (CLIP cosine ≥ the library's threshold, :class:`online.retrieval.Retriever`) and the best
match is registered (:meth:`ObjectMapper.try_prior`); an accepted prior is mapped from then on.
Exit codes: 0 ok, 2 bad input (the message names the file and the problem).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from online.errors import InputError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="priorlib-map", description=__doc__.split("\n\n")[0])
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
        type=int,
        nargs="*",
        default=None,
        metavar="ID",
        help="instance ids that are not objects (default: 0)",
    )
    p.add_argument("-o", "--out", type=Path, required=True, help="output folder")
    p.add_argument("--intrinsics", type=float, nargs=4, default=None, metavar=("FX", "FY", "CX", "CY"),
                   help="camera intrinsics (default: Replica's 600 600 599.5 339.5)")  # fmt: skip
    p.add_argument("--frames", type=int, default=0, help="use the first N frames (0 = all)")
    p.add_argument("--stride", type=int, default=1, help="use every k-th frame")
    p.add_argument("--rays", type=int, default=None, help="rays per object and step (9600)")
    p.add_argument("--keyframe-every", type=int, default=None, help="keyframe interval (25)")
    p.add_argument("--steps-per-frame", type=int, default=None, help="steps per frame (3)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--voxel", type=float, default=0.005, help="mesh voxel size in metres")
    g.add_argument("--grid", type=int, default=None, help="mesh grid points per axis (RO-MAP: 64)")
    p.add_argument("--format", choices=["ply", "glb"], default="ply", help="mesh file format")
    p.add_argument("--library", type=Path, default=None, help="prior library (.h5)")
    p.add_argument("--encoder", type=Path, default=None, help="ONNX CLIP image encoder")
    p.add_argument("--prior-tries", type=int, default=3, help="keyframes tried per object")
    p.add_argument("--device", default=None, help="torch device: auto, cpu, cuda")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return run(args)
    except InputError as exc:
        print(f"priorlib-map: {exc}", file=sys.stderr)
        return 2


def _config(args):
    from dataclasses import replace

    from online.mapper import MapperConfig

    cfg = MapperConfig()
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
    return cfg


def run(args: argparse.Namespace) -> int:
    from online.atomic import atomic_dir
    from online.configs import dump_yaml
    from online.mapper import ObjectMapper
    from online.sequence import VmapReplicaSequence

    if (args.library is None) != (args.encoder is None):
        raise InputError(args.library or args.encoder, "--library and --encoder go together")
    K = None
    if args.intrinsics:
        fx, fy, cx, cy = args.intrinsics
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    scannet = args.layout == "scannet" or (
        args.layout == "auto" and (args.sequence / "intrinsic" / "intrinsic_depth.txt").is_file()
    )
    if scannet:
        from online.sequence import ScanNetSequence

        seq = ScanNetSequence(args.sequence)
    else:
        seq = VmapReplicaSequence(args.sequence, K=K)
    idx = list(range(0, len(seq), max(1, args.stride)))
    if args.frames > 0:
        idx = idx[: args.frames]
    cfg = _config(args)
    mapper = ObjectMapper(cfg)
    priors = _Priors(args) if args.library else None
    log: dict[int, dict] = {}
    for i in _progress(idx, args.quiet):
        frame = seq[i].astuple()
        rep = mapper.add_frame(*frame)
        for iid in rep["observed"]:
            o = log.setdefault(iid, {"frames": [], "keyframes": [], "restarts": 0, "prior": []})
            o["frames"].append(i)
            if iid in rep["keyframes"]:
                o["keyframes"].append(i)
                if priors is not None:
                    priors.attempt(mapper, iid, frame, o["prior"], i)
            o["restarts"] += iid in rep["restarts"]
    with atomic_dir(args.out) as tmp:
        (tmp / "meshes").mkdir()
        for iid, o in sorted(log.items()):
            try:
                mesh = mapper.mesh(iid, voxel=args.voxel, grid=args.grid)
            except ValueError as exc:  # e.g. a box too large for this voxel: report, go on
                o["faces"], o["mesh_error"] = 0, str(exc)
                continue
            o["faces"] = int(len(mesh.faces))
            if len(mesh.faces):
                mesh.export(tmp / "meshes" / f"obj_{iid}.{args.format}", file_type=args.format)
        doc = {"sequence": str(args.sequence), "frames_used": len(idx),
               "objects": {str(k): v for k, v in sorted(log.items())}}  # fmt: skip
        (tmp / "report.json").write_text(json.dumps(doc, indent=1, default=_jsonable))
        (tmp / "config.yaml").write_text(dump_yaml(cfg))
    print(f"{args.out}: {len(log)} objects from {len(idx)} frames")
    return 0


class _Priors:
    """Retrieval + registration of new objects against a library (see the module docstring)."""

    def __init__(self, args):
        from online.encoder import OnnxImageEncoder
        from online.library import Library
        from online.retrieval import Retriever

        self.library = Library(args.library)
        self.retriever = Retriever(self.library, OnnxImageEncoder(args.encoder))
        self.tries = args.prior_tries

    def attempt(self, mapper, iid: int, frame, tries: list, frame_index: int) -> None:
        from online.model.keyframes import library_prior

        if mapper.tracks[iid].synthetic or len(tries) >= self.tries:
            return
        color, _, inst, _, _ = frame
        m = self.retriever.match(color, np.asarray(inst) == iid)
        entry = {"frame": frame_index, "match": None, "accepted": False}
        if m is not None:
            entry.update(match=m.object_id, score=round(m.score, 4))
            if m.accepted:
                res = mapper.try_prior(iid, *library_prior(self.library, m.object_id), frame)
                entry.update(accepted=res["accepted"], fitness=res["fitness"],
                             mask_ratio=res["mask_ratio"])  # fmt: skip
        tries.append(entry)


def _jsonable(v):
    if isinstance(v, (np.integer, np.floating)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"not JSON-able: {type(v).__name__}")


def _progress(it, quiet: bool):
    if quiet:
        return it
    from tqdm import tqdm

    return tqdm(it, desc="mapping", unit="frame")


if __name__ == "__main__":
    raise SystemExit(main())
