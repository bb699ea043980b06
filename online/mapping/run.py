"""One mapping run: :func:`map_run` takes a :class:`~online.mapping.config.RunConfig` (built by
:mod:`online.mapping.cli`, or by code), opens the sequence, feeds its frames to the method's
mapper, tries priors on keyframes and writes the output (:mod:`online.mapping.output`); with
``seeds`` > 1 it does so once per seed into ``OUT/seed_<k>/``.

The methods (:data:`METHODS`): ``neural`` (:class:`~online.mapping.mapper.ObjectMapper`),
``tsdf`` and ``tsdf-scene`` (:mod:`online.mapping.tsdf`); each says which config it takes and
how the generic settings of the command line land in it (:meth:`Method.config`).
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from online.atomic import atomic_dir, check_out_dir
from online.configs import from_dict
from online.errors import InputError
from online.ids import BACKGROUND, object_name
from online.mapping.config import MapperConfig, RunConfig
from online.mapping.labelling import Labelling, strip_files
from online.mapping.output import write_output
from online.mapping.runlog import RunObserver
from online.mapping.tsdf import SCENE, TSDFConfig
from online.outcheck import check_writable
from online.progress import progress
from online.sequences import open_sequence
from online.sequences.frame import eroded

__all__ = ["METHODS", "Mapper", "Method", "map_run"]


@runtime_checkable
class Mapper(Protocol):
    """What a run needs of a method's mapper (:class:`~online.mapping.mapper.ObjectMapper`,
    :class:`~online.mapping.tsdf.ObjectTSDF`, :class:`~online.mapping.tsdf.SceneTSDF`)."""

    maps_background: bool
    """Whether it maps the background (a warning when no frame had any)."""

    def add_frame(self, frame) -> dict:
        """Take one frame; a report with ``observed``, ``keyframes`` and ``restarts`` ids."""

    def run_mesh(self, iid: int, mc):
        """Track ``iid``'s mesh at a run's :class:`~online.mapping.config.MeshConfig`."""

    def why_empty(self, iid: int, o: dict) -> str:
        """Why track ``iid``'s mesh is empty (``o``: its log)."""

    def costs(self, iid: int) -> dict:
        """What track ``iid`` cost (steps ...), merged into its log."""

    def merge(self, keep: int, gone: int) -> None:
        """Track ``gone``'s map into track ``keep``'s (``--associate`` found them one object)."""

    def background_box(self):
        """The background's final box, or None."""

    def box(self, iid: int):
        """Track ``iid``'s box now: (min xyz, max xyz) in its frame and that frame's pose in the
        world (4, 4); what a run's rerun recording draws."""

    def takes_priors(self, iid: int) -> bool:
        """Whether priors are tried for track ``iid``."""


@dataclass(frozen=True)
class Method:
    """A mapping method: its config class, how generic setting keys are named in it (None:
    the method has no such setting), and its mapper."""

    name: str
    config_cls: type
    renames: dict
    """Dotted keys of the command line's settings → this config's (None: not this method's)."""

    def config(self, data: dict, where: str = "") -> object:
        """The method's config from a settings dict (a profile with overrides applied)."""
        return from_dict(self.config_cls, data, where)

    def key(self, key: str) -> str | None:
        """The method's name for a generic setting key (None: it has none)."""
        import dataclasses

        if key in self.renames:
            return self.renames[key]
        names = {f.name for f in dataclasses.fields(self.config_cls)}
        return key if key.split(".")[0] in names else None

    def make(self, cfg):
        """The mapper of settings ``cfg``."""
        if self.name == "neural":
            from online.mapping.mapper import ObjectMapper

            return ObjectMapper(cfg)
        from online.mapping.tsdf import ObjectTSDF, SceneTSDF

        return (ObjectTSDF if self.name == "tsdf" else SceneTSDF)(cfg)


_TSDF_KEYS = {
    "background.enabled": "background",
    "background.box": None,
    "background.kind": None,
    "fit.device": None,
}
METHODS = {
    "neural": Method("neural", MapperConfig, {}),
    "tsdf": Method("tsdf", TSDFConfig, _TSDF_KEYS),
    "tsdf-scene": Method("tsdf-scene", TSDFConfig, _TSDF_KEYS),
}
"""``--method`` → :class:`Method`."""


def map_run(cfg: RunConfig) -> int:
    """Map ``cfg.sequence`` into ``cfg.out`` (module docstring). Exit code: 0 ok, 1 no object
    has a surface (the output is still written and says why); InputError for bad input."""
    if cfg.seeds > 1:
        return _run_seeds(cfg)
    return _run_one(cfg)


def _run_seeds(cfg: RunConfig) -> int:
    """``seeds`` N: N complete runs into ``OUT/seed_<k>/`` with seeds s + k, and
    ``OUT/seeds.json`` = {"seeds": [s, ...], "runs": ["seed_0", ...]}, all atomically."""
    check_out_dir(cfg.out, "seeds.json")
    seeds = [getattr(cfg.mapper, "seed", 0) + k for k in range(cfg.seeds)]  # the TSDF: 0
    rc = 0
    with atomic_dir(cfg.out, "seeds.json") as tmp:
        for k, s in enumerate(seeds):
            mapper = replace(cfg.mapper, seed=s) if cfg.method == "neural" else cfg.mapper
            sub = replace(
                cfg, out=tmp / f"seed_{k}", mapper=mapper, seeds=1, seed=s,
                shown=cfg.out / f"seed_{k}", rerun=_seed_rerun(cfg, tmp, k),
            )  # fmt: skip
            print(f"priorlib-map: run {k + 1}/{len(seeds)}, seed {s}", file=sys.stderr)
            rc = max(rc, _run_one(sub))  # 1 when a run had no surface: said by that run
        doc = {
            "seeds": seeds,
            "runs": [f"seed_{k}" for k in range(len(seeds))],
            "method": cfg.method,
        }
        (tmp / "seeds.json").write_text(json.dumps(doc, indent=1))
    if cfg.method != "neural":
        print(
            f"priorlib-map: note: {cfg.method} is deterministic: the {len(seeds)} runs are "
            "the same",
            file=sys.stderr,
        )
    print(f"{cfg.out}: {len(seeds)} runs (seeds {seeds})")
    return rc


def _seed_rerun(cfg: RunConfig, tmp, k: int):
    """Seed ``k``'s recording: ``OUT/x.rrd`` → ``OUT/seed_<k>/x.rrd`` (``tmp``: the folder
    being written for OUT), any other ``x.rrd`` → ``x.seed_<k>.rrd``."""
    rc, path = cfg.rerun, cfg.rerun.path
    if path is None:
        return rc
    path = Path(path)
    out = Path(cfg.out).resolve()
    if path.resolve().is_relative_to(out):
        return replace(rc, path=tmp / f"seed_{k}" / path.resolve().relative_to(out))
    return replace(rc, path=path.with_name(f"{path.stem}.seed_{k}.rrd"))


def _run_one(cfg: RunConfig) -> int:
    check_out_dir(cfg.out, "report.json")
    check_writable(cfg.out)  # read-only or full: said now, not after the mapping
    seq = open_sequence(cfg.sequence, cfg.layout, K=cfg.K, options=cfg.recording)
    if getattr(seq, "has_labels", True) is False:
        print(
            f"priorlib-map: warning: {cfg.sequence / 'label-filt'} not found: ScanNet's walls "
            "and floors stay objects unless --ignore names their ids",
            file=sys.stderr,
        )
    camera = seq.camera()  # the images must fit the camera: checked before any work
    idx = list(range(0, len(seq), cfg.stride))
    if cfg.frames > 0:
        idx = idx[: cfg.frames]
    try:
        mapper = METHODS[cfg.method].make(cfg.mapper)
    except ValueError as exc:  # a setting out of range (the configs check themselves)
        if isinstance(exc, InputError):
            raise
        raise InputError(cfg.config_path, f"bad mapper settings: {exc}") from exc
    observer = open_observer(cfg)  # --rerun: the package and the path checked now
    try:
        observer.on_start(camera, len(idx))
        return _map_and_write(cfg, seq, idx, mapper, camera, observer)
    finally:
        observer.close()


def _map_and_write(cfg: RunConfig, seq, idx, mapper, camera, observer) -> int:
    t0 = time.perf_counter()
    seen: dict[int, int] = {}
    association: dict = {}
    log, frame_s, prior_kind = map_frames(cfg, seq, idx, mapper, observer, seen, association)
    t_map = time.perf_counter() - t0
    files = strip_files(association.pop("_strips", None), log, association)
    run_info = {
        "camera": camera,
        "frame_numbers": [seq.number(i) for i in idx],
        "poses": {**seq.pose_source, "layout": seq_layout(cfg, seq), "file": "trajectory.txt"},
        "recording": cfg.recording.as_record(),
        "not_mapped": not_mapped(cfg, mapper, log, seen, association.get("dropped")),
    }
    if association:
        run_info["association"] = association
    trajectory = ([seq.stamp(i) for i in idx], [seq.poses[i] for i in idx])
    cam = None
    if cfg.save_models and idx:
        d0, K0, _ = seq.depth_frame(idx[0])
        cam = (d0.shape, K0)
    write_output(
        cfg,
        mapper,
        log,
        len(idx),
        t_map,
        frame_s,
        run_info,
        prior_kind,
        cam,
        trajectory,
        observer,
        files,
    )
    return _summary(cfg, mapper, log, len(idx), run_info["not_mapped"])


def open_observer(cfg) -> RunObserver:
    """The observer run ``cfg`` asks for (``cfg.rerun``), the no-op one without a recording.
    MissingExtraError when rerun is asked for but not installed; InputError for a recording
    path that cannot be written; both before any frame is read."""
    rc = cfg.rerun
    if not rc.enabled:
        return RunObserver()
    from online.mapping.rerunlog import RerunLog

    return RerunLog(cfg)


def seq_layout(cfg: RunConfig, seq) -> str:
    """The layout a sequence was read in (``auto`` resolved)."""
    from online.sequences import detect_layout

    if cfg.layout != "auto":
        return cfg.layout
    return detect_layout(cfg.sequence) or "replica"


def not_mapped(
    cfg: RunConfig, mapper, log: dict, seen: dict[int, int], left_out: dict | None = None
) -> dict[str, str]:
    """Every instance id seen in the frames (but 0) that has no track, and why (report.json's
    ``not_mapped``; ``seen``: the most pixels with depth each id had in one frame;
    ``left_out``: track id (str) → why ``--associate`` left it out)."""
    left_out = left_out or {}
    if cfg.method == "tsdf-scene":
        return {}
    ignored, need = set(cfg.mapper.ignore_ids), cfg.mapper.min_pixels
    out = {}
    for iid, n in sorted(seen.items()):
        if iid == 0 or iid in log:
            continue
        if str(iid) in left_out:
            why = f"--associate: {left_out[str(iid)]}"
        elif iid in ignored:
            why = "ignored (--ignore)" + (
                ", mapped as background" if mapper.maps_background else ""
            )
        else:
            why = f"at most {n} pixels with depth in a frame, under min_pixels {need}"
        out[object_name(iid)] = why
    return out


def count_seen(frame, seen: dict[int, int], max_depth: float | None = None) -> None:
    """Raise ``seen[id]`` to the pixels with depth (> 0, ≤ ``max_depth``) id has in ``frame``."""
    d = np.asarray(frame.depth).ravel()
    valid = np.isfinite(d) & (d > 0)
    if max_depth:
        valid &= d <= max_depth
    inst = np.asarray(frame.instances).ravel()
    if inst.dtype.kind in "iu" and inst.size and 0 <= inst.min() and inst.max() < 1 << 16:
        ids = np.flatnonzero(np.bincount(inst))  # small ids (all but odd recordings): fast
        counts = np.bincount(inst[valid], minlength=int(ids[-1]) + 1)[ids]
    else:
        ids, inv = np.unique(inst, return_inverse=True)
        counts = np.bincount(inv.ravel()[valid], minlength=len(ids))
    for i, c in zip(ids.tolist(), counts.tolist()):
        seen[int(i)] = max(seen.get(int(i), 0), int(c))


def _summary(cfg: RunConfig, mapper, log: dict, n_frames: int, dropped=None) -> int:
    """The run's last lines (objects, surfaces, the instances not mapped and why, what is
    missing) and its exit code."""
    n_obj = len([k for k in log if k not in (BACKGROUND, SCENE)])
    empty = {k: o["no_surface"] for k, o in sorted(log.items()) if "no_surface" in o}
    extra = " and the background" if BACKGROUND in log else ""
    shown = cfg.where
    if cfg.method == "tsdf-scene":
        faces = log.get(SCENE, {}).get("faces", 0)
        if faces == 0:
            print(
                f"priorlib-map: error: the scene volume is empty ({n_frames} frames, no "
                "depth fused or no surface)",
                file=sys.stderr,
            )
        print(f"{shown}: one scene mesh ({faces} faces) from {n_frames} frames")
        return 0 if faces else 1
    if n_obj == 0:
        print(
            f"priorlib-map: error: no object was observed in {n_frames} frames (an object "
            f"needs >= {cfg.mapper.min_pixels} pixels with depth in its mask; ignored ids "
            f"{list(cfg.mapper.ignore_ids)})",
            file=sys.stderr,
        )
    for k, why in empty.items():
        name = "background" if k == BACKGROUND else object_name(k)
        print(f"priorlib-map: warning: {name} has no surface: {why}", file=sys.stderr)
    if mapper.maps_background and BACKGROUND not in log:
        print(
            "priorlib-map: warning: --background, but no frame had background pixels with depth",
            file=sys.stderr,
        )
    n_surf = n_obj - len([k for k in empty if k != BACKGROUND])
    print(f"{shown}: {n_obj} objects{extra} from {n_frames} frames, {n_surf} with a surface")
    if dropped:
        print(f"{len(dropped)} instances seen but not mapped:")
        for name, why in dropped.items():
            print(f"  {name}: {why}")
    if n_obj and not n_surf:
        print(
            f"priorlib-map: error: none of the {n_obj} objects has a surface (see "
            f"{shown / 'report.json'}: no_surface)",
            file=sys.stderr,
        )
    return 0 if n_surf else 1


def map_frames(
    cfg: RunConfig,
    seq,
    idx,
    mapper,
    observer: RunObserver | None = None,
    seen: dict[int, int] | None = None,
    association: dict | None = None,
) -> tuple[dict[int, dict], list[float], str]:
    """Feed the frames (eroded with ``erode``) to the mapper, trying priors on keyframes, and
    tell ``observer`` (:mod:`online.mapping.runlog`) each frame and each finished try.
    Returns (per track id its frames, keyframes, restarts, prior tries, steps and frames
    paused; each frame's ``add_frame`` seconds; the prior search's kind or None); ``seen``, if
    given, gets every instance id's most pixels with depth in a frame (:func:`count_seen`);
    ``association``, if given, gets ``--associate``'s record (:meth:`Associator.summary`)."""
    observer = observer or RunObserver()
    told: dict[int, int] = {}  # per track the prior tries told to the observer

    priors = prior_search(cfg) if cfg.priors.library else None
    log: dict[int, dict] = {}
    n = -1
    frame_s: list[float] = []
    ignore = cfg.mapper.ignore_ids
    frames = idx if cfg.quiet else progress(idx, desc="mapping", unit="frame")
    labels = Labelling(cfg.segment, cfg.associate, ignore)
    for i in frames:
        n = seq.number(i)  # the log names frames by file number (ScanNet skips some)
        frame = labels(n, seq[i])
        for keep, gone in labels.merge(mapper, log):  # tracks found to be one object
            told[keep] = told.get(keep, 0) + told.pop(gone, 0)
        frame = eroded(frame, cfg.erode, ignore)
        if seen is not None:
            count_seen(frame, seen, getattr(cfg.mapper, "max_depth", None))
        if priors is not None:
            priors.collect(mapper, n)
        t0 = time.perf_counter()
        rep = mapper.add_frame(frame)
        frame_s.append(time.perf_counter() - t0)
        for iid in rep["observed"]:
            o = log.setdefault(iid, {"frames": [], "keyframes": [], "restarts": 0, "prior": []})
            o["frames"].append(n)
            key = iid in rep["keyframes"]
            if key:
                o["keyframes"].append(n)
            if (key or labels.just_confirmed(iid)) and priors is not None:
                if mapper.takes_priors(iid) and labels.confirmed(iid):
                    priors.attempt(mapper, iid, frame, o["prior"], n)
            o["restarts"] += iid in rep["restarts"]
        observer.on_frame(n, frame, rep, mapper, frame_s[-1])
        _tell_tries(observer, priors, log, told, n, mapper)
    if priors is not None:
        priors.close(mapper, n + 1)
        _tell_tries(observer, priors, log, told, n, mapper)
        for iid, moves in getattr(priors, "moves", {}).items():  # refined prior poses
            log[iid]["prior_moves"] = moves
    for iid, o in log.items():  # what each track cost (the TSDF has no steps)
        o.update(mapper.costs(iid))
    labels.finish(log, association, [seq.number(i) for i in idx])
    return log, frame_s, getattr(priors, "kind", None)


def _tell_tries(observer, priors, log: dict, told: dict, n: int, mapper) -> None:
    """Tell the observer the prior tries finished since the last call (an asynchronous one
    once it was applied: ``applied_frame``), at frame ``n``."""
    if priors is None:
        return
    pending = getattr(priors, "pool", None) is not None
    for iid, o in log.items():
        for e in o["prior"][told.get(iid, 0) :]:
            if pending and "applied_frame" not in e:
                break
            observer.on_prior_try(n, iid, e, mapper)
            told[iid] = told.get(iid, 0) + 1


def prior_search(cfg: RunConfig):
    """The prior source of ``priors.library``: CLIP retrieval or geometry + registration, or
    the oracle."""
    from online.library import Library
    from online.mapping.priors import OraclePriors, PriorSearch

    pc = cfg.priors
    library = Library(pc.library)
    if pc.oracle:
        return OraclePriors(library)
    kind = pc.retrieval or "auto"
    if kind == "auto":
        kind = "clip" if pc.encoder is not None and library.has_embeddings else "geometry"
        if pc.encoder is not None and kind == "geometry":
            print(
                f"priorlib-map: {pc.library}: no embeddings, so geometric retrieval "
                f"(--encoder unused)",
                file=sys.stderr,
            )
    if kind == "geometry":
        return PriorSearch.from_geometry(library, pc.tries, pc.asynchronous)
    from online.encoder import OnnxImageEncoder

    return PriorSearch.from_library(
        library, OnnxImageEncoder(pc.encoder), pc.tries, asynchronous=pc.asynchronous
    )
