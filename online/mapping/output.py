"""The output of a ``priorlib-map`` run: ``meshes/``, ``report.json`` and ``config.yaml``,
written atomically (schema in :mod:`online.mapping.cli`'s docstring). What differs between
methods is the mapper's (``run_mesh``, ``why_empty``, ``background_box``)."""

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
from online.mapping.runlog import RunObserver
from online.mapping.tsdf import SCENE
from online.progress import progress


def run_record(cfg) -> dict:
    """What ran: priorlib's version, the command line, the library, stride, voxel ..."""

    def path(p):
        return None if p is None else str(Path(p).resolve())

    return {
        "priorlib_version": priorlib_version(),
        "command": list(cfg.command),
        "library": path(cfg.priors.library),
        "encoder": path(cfg.priors.encoder),
        "oracle_priors": bool(cfg.priors.oracle),
        "layout": cfg.layout,
        "stride": cfg.stride,
        "frames_limit": cfg.frames,
        "voxel": cfg.mesh.voxel,
        "grid": cfg.mesh.grid,
        "background_voxel": cfg.mesh.background_voxel,
        "format": cfg.mesh.format,
        "associate": cfg.associate is not None,
        "segment": None if cfg.segment is None else "geometric",
    }


def write_output(
    cfg,
    mapper,
    log: dict,
    n_frames: int,
    t_map: float,
    frame_s: list[float],
    run_info: dict,
    prior_kind: str | None = None,
    cam=None,
    trajectory=None,
    observer=None,
    files: dict[str, bytes] | None = None,
) -> None:
    """meshes/, report.json, config.yaml (and models/ with ``save_models``: ``cam`` = (image
    hw, K)) of run ``cfg`` (a :class:`~online.mapping.config.RunConfig`) into ``cfg.out``,
    atomically; ``frame_s``: the seconds of each frame's ``add_frame`` (frame reading, erosion
    and prior tries left out); ``trajectory`` (stamps, poses): the poses the run used, written
    to ``trajectory.txt`` in TUM's format. ``observer`` (:mod:`online.mapping.runlog`) is told
    each mesh and, last, that the output is complete. ``files``: more files to write, by their
    path in the output folder (the association's mask strips)."""
    from online.sequences.recording import write_tum_trajectory

    observer = observer or RunObserver()
    t0 = time.perf_counter()
    with atomic_dir(cfg.out, "report.json") as tmp:
        (tmp / "meshes").mkdir()
        items = sorted(log.items())
        bar = not cfg.quiet and items
        for iid, o in progress(items, desc="meshes", unit="object") if bar else items:
            name = {BACKGROUND: "background", SCENE: "scene"}.get(iid) or object_name(iid)
            try:
                mesh = mapper.run_mesh(iid, cfg.mesh)
            except ValueError as exc:  # e.g. a box too large for this voxel: report, go on
                o["faces"], o["mesh_error"] = 0, str(exc)
                o["no_surface"] = f"its mesh cannot be extracted: {exc}"
                continue
            o["faces"] = int(len(mesh.faces))
            observer.on_mesh(iid, mesh)
            if len(mesh.faces):
                export_mesh(mesh, tmp / "meshes" / f"{name}.{cfg.mesh.format}")  # GLB: Y-up
            else:
                o["no_surface"] = mapper.why_empty(iid, o)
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
            "sequence": str(cfg.sequence.resolve()),
            "method": cfg.method,
            "no_surface": no_surface,
            "erode": cfg.erode,
            "frames_used": n_frames,
            **run_info,
            "run": run_record(cfg),
            "timing": timing,
            "objects": {
                object_name(k): v for k, v in sorted(log.items()) if k not in (BACKGROUND, SCENE)
            },
        }
        if prior_kind:
            doc["priors"] = prior_report(prior_kind, log)
        if BACKGROUND in log:
            doc["background"] = {**log[BACKGROUND], "box": mapper.background_box()}
        if SCENE in log:
            doc["scene"] = log[SCENE]
        if cfg.seed is not None:
            doc["seed"] = cfg.seed
        (tmp / "report.json").write_text(json.dumps(doc, indent=1, default=jsonable))
        (tmp / "config.yaml").write_text(dump_yaml(cfg.mapper))
        if trajectory is not None:
            write_tum_trajectory(tmp / "trajectory.txt", *trajectory)
        for rel, data in (files or {}).items():
            (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
            (tmp / rel).write_bytes(data)
        if cfg.save_models and cam is not None:
            from online.mapping.save import save_models

            save_models(tmp, mapper, log, cam[0], cam[1], str(cfg.sequence.resolve()), BACKGROUND)
        observer.on_end(tmp)


def prior_report(kind: str, log: dict) -> dict:
    """report.json's ``priors``: the retrieval kind and every registration try per object
    (moved out of the objects' ``prior`` entries, with the frame of its keyframe), their count
    and mean seconds, the accepted library object per object, and ``dropped``: per object the
    priors that later views contradicted (frame, prior, the view's explained / violated)."""
    tries, accepted, dropped = {}, {}, {}
    for iid, o in sorted(log.items()):
        if iid == BACKGROUND:
            continue
        for e in o.get("prior", []):
            for c in e.pop("candidates", []):
                tries.setdefault(object_name(iid), []).append({"frame": e["frame"], **c})
            if e.get("accepted"):
                accepted[object_name(iid)] = e.get("match")
            if "dropped" in e:  # later views contradicted it: mapped from the real ones
                name = object_name(iid)
                dropped.setdefault(name, []).append(
                    {"frame": e["frame"], "prior": accepted.pop(name, None), **e["dropped"]}
                )
    secs = [c["seconds"] for t in tries.values() for c in t]
    return {
        "retrieval": kind,
        "tries": tries,
        "n_tries": len(secs),
        "seconds_per_try": round(float(np.mean(secs)), 4) if secs else None,
        "accepted": accepted,
        **({"dropped": dropped} if dropped else {}),
    }


def jsonable(v):
    if isinstance(v, (np.integer, np.floating)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"not JSON-able: {type(v).__name__}")
