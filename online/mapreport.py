"""The output of a ``priorlib-map`` run: ``meshes/``, ``report.json`` and ``config.yaml``,
written atomically (schema in :mod:`online.mapcmd`'s docstring)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from online.atomic import atomic_dir
from online.configs import dump_yaml
from online.gltf import export_mesh
from online.ids import BACKGROUND, object_name
from online.library import priorlib_version
from online.tsdf import SCENE


def run_record(args) -> dict:
    """What ran: priorlib's version, the command line, the library, stride, voxel ..."""

    def path(p):
        return None if p is None else str(Path(p).resolve())

    return {
        "priorlib_version": priorlib_version(),
        "command": [getattr(args, "prog", "priorlib-map"), *getattr(args, "argv", [])],
        "library": path(args.library),
        "encoder": path(args.encoder),
        "oracle_priors": bool(args.oracle_priors),
        "layout": args.layout,
        "stride": args.stride,
        "frames_limit": args.frames,
        "voxel": args.voxel,
        "grid": args.grid,
        "background_voxel": args.background_voxel,
        "format": args.format,
    }


def object_mesh(args, mapper, cfg, iid: int):
    if args.method != "neural":
        return mapper.mesh(iid)
    if iid == BACKGROUND:
        return mapper.mesh(iid, voxel=args.background_voxel, max_side=args.max_side)
    return mapper.mesh(
        iid,
        voxel=args.voxel,
        grid=args.grid,
        max_side=args.max_side,
        fill_cavities=cfg.fill_cavities,
    )


def write_output(
    args,
    mapper,
    cfg,
    log: dict,
    n_frames: int,
    t_map: float,
    frame_s: list[float],
    run_info: dict,
    cam=None,
) -> None:
    """meshes/, report.json, config.yaml (and models/ with ``--save-models``: ``cam`` =
    (image hw, K)) into ``args.out``, atomically; ``frame_s``: the seconds of each frame's
    ``add_frame`` (frame reading, erosion and prior tries left out)."""

    t0 = time.perf_counter()
    with atomic_dir(args.out, "report.json") as tmp:
        (tmp / "meshes").mkdir()
        for iid, o in sorted(log.items()):
            name = {BACKGROUND: "background", SCENE: "scene"}.get(iid) or object_name(iid)
            try:
                mesh = object_mesh(args, mapper, cfg, iid)
            except ValueError as exc:  # e.g. a box too large for this voxel: report, go on
                o["faces"], o["mesh_error"] = 0, str(exc)
                o["no_surface"] = f"its mesh cannot be extracted: {exc}"
                continue
            o["faces"] = int(len(mesh.faces))
            if len(mesh.faces):
                export_mesh(mesh, tmp / "meshes" / f"{name}.{args.format}")  # GLB: Y-up
            else:
                o["no_surface"] = why_empty(args, mapper, iid, o)
        timing = {
            "map_seconds": round(t_map, 3),
            "seconds_per_frame": round(t_map / max(n_frames, 1), 4),
            "frame_seconds_median": round(float(np.median(frame_s)), 4) if frame_s else None,
            "frame_seconds_p95": round(float(np.percentile(frame_s, 95)), 4) if frame_s else None,
            "mesh_seconds": round(time.perf_counter() - t0, 3),
            "frame_seconds": [round(t, 4) for t in frame_s],
        }
        no_surface = {
            ("background" if k == BACKGROUND else object_name(k)): o["no_surface"]
            for k, o in sorted(log.items())
            if "no_surface" in o
        }
        doc = {
            "sequence": str(args.sequence.resolve()),
            "method": args.method,
            "no_surface": no_surface,
            "erode": args.erode,
            "frames_used": n_frames,
            **run_info,
            "timing": timing,
            "objects": {
                object_name(k): v for k, v in sorted(log.items()) if k not in (BACKGROUND, SCENE)
            },
        }
        if getattr(args, "prior_kind", None):
            doc["priors"] = prior_report(args.prior_kind, log)
        if BACKGROUND in log:
            doc["background"] = {**log[BACKGROUND], "box": background_box(mapper)}
        if SCENE in log:
            doc["scene"] = log[SCENE]
        if getattr(args, "seed", None) is not None:
            doc["seed"] = args.seed
        (tmp / "report.json").write_text(json.dumps(doc, indent=1, default=jsonable))
        (tmp / "config.yaml").write_text(dump_yaml(cfg))
        if args.save_models and cam is not None:
            from online.savemodels import save_models

            save_models(tmp, mapper, log, cam[0], cam[1], str(args.sequence.resolve()), BACKGROUND)


def why_empty(args, mapper, iid: int, o: dict) -> str:
    """Why an observed object's surface is empty: the steps (neural) or frames (TSDF) it got."""
    n = len(o["frames"])
    if args.method == "tsdf":
        return (
            f"fused from {n} frame(s), its volume has no zero crossing with weight >= "
            f"{mapper.cfg.min_weight}"
        )
    t = mapper.tracks[iid]
    return (
        f"its model had {t.steps} optimisation step(s) over {n} frame(s) seen, "
        f"{len(o['keyframes'])} keyframe(s): too few to learn its occupancy (map more "
        "frames or raise --steps-per-frame)"
    )


def background_box(mapper):
    """The background model's final (min xyz, max xyz) box (given, or grown online), None for
    the TSDF (no box)."""
    t = getattr(mapper, "tracks", {}).get(BACKGROUND)
    if t is None:
        return None
    return (np.asarray(t.model.box_min).tolist(), np.asarray(t.model.box_max).tolist())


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
    return {
        "retrieval": kind,
        "tries": tries,
        "n_tries": len(secs),
        "seconds_per_try": round(float(np.mean(secs)), 4) if secs else None,
        "accepted": accepted,
    }


def jsonable(v):
    if isinstance(v, (np.integer, np.floating)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"not JSON-able: {type(v).__name__}")
