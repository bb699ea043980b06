"""Running one task in a worker: an object's chain of stages (:class:`ObjectTask`) or a batched
stage over a group of objects (:class:`pipeline.engine.batched.BatchTask`).

Every executor (:mod:`pipeline.engine.executors`) sends tasks to :func:`run_task`; a task runs
itself (``task.run()``), so this module knows no task kind but its own.
"""

from __future__ import annotations

import os
import socket
import sys
import time
import traceback
from dataclasses import asdict, dataclass
from pathlib import Path

from online.atomic import atomic_dir
from online.configs import from_dict, to_dict
from online.errors import InputError
from pipeline.engine import registry
from pipeline.engine.dag import Event, finish_output, plan_stage, stage_context
from pipeline.engine.stage import Dropped, ObjectInfo


@dataclass
class ObjectTask:
    """One object's chain, as sent to a worker (picklable)."""

    workdir: str
    obj: dict
    raw_path: str
    raw_digest: str
    stages: list[str]
    configs: dict[str, dict]
    threads: int = 0

    def run(self) -> list[dict]:
        """The chain, in this process (:func:`run_object_chain`)."""
        return run_object_chain(self)


def run_stage(
    workdir: Path, obj: ObjectInfo, stage, cfg, raw_path: str, raw_digest: str, configs: dict
) -> Event:
    """Run (or skip, when its key matches) one stage of one object."""
    job = plan_stage(workdir, obj, stage, cfg, raw_path, raw_digest)
    if isinstance(job, Event):
        return job
    t0 = time.perf_counter()
    with atomic_dir(job.final) as tmp:
        status, reason, summary = "ok", "", {}
        try:
            summary = stage.run(stage_context(job, tmp, cfg, workdir, configs)) or {}
        except Dropped as d:
            status, reason, summary = "dropped", d.reason, d.detail
            for p in tmp.iterdir():
                p.unlink() if p.is_file() else None
        ev = finish_output(tmp, stage, cfg, job, status, reason, summary, time.perf_counter() - t0)
    return ev


def stage_event(obj_id: str, name: str, fn, *args):
    """``fn(*args)`` (an Event, or a plan), with bad input and stage bugs turned into "failed"
    events (a bug in one object's stage must not kill the other objects' work)."""
    try:
        return fn(*args)
    except InputError as exc:
        return Event(obj_id, name, "failed", message=str(exc), error="input")
    except Exception as exc:
        tb = traceback.format_exc(limit=4)
        return Event(
            obj_id, name, "failed", message=f"{type(exc).__name__}: {exc}\n{tb}", error="internal"
        )


def run_object_chain(task: ObjectTask) -> list[dict]:
    """Worker entry point: one object's stages in order. Returns events as dicts."""
    limit_threads(task.threads)
    workdir = Path(task.workdir)
    obj = ObjectInfo(**task.obj)
    events = []
    for name in task.stages:
        stage = registry.stage(name)
        cfg = from_dict(stage.config_cls, task.configs.get(name), name)
        ev = stage_event(
            obj.id,
            name,
            run_stage,
            workdir,
            obj,
            stage,
            cfg,
            task.raw_path,
            task.raw_digest,
            task.configs,
        )
        events.append(asdict(ev))
        if ev.action in ("dropped", "failed", "blocked"):
            break
    return events


def run_task(task) -> list[dict]:
    """Worker entry point of every executor: ``task.run()`` (an :class:`ObjectTask` or a
    :class:`pipeline.engine.batched.BatchTask`), each event stamped with the ``host:pid`` that
    ran it (Open3D's warnings go to the log, not the build's stdout)."""
    from online.o3dlog import open3d_to_log

    with open3d_to_log():
        events = task.run()
    where = f"{socket.gethostname()}:{os.getpid()}"
    return [{**e, "worker": where} for e in events]


def limit_threads(n: int) -> None:
    """At most ``n`` threads in the native libraries of this process (0: no limit)."""
    if n <= 0:
        return

    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ.setdefault(var, str(n))
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(n)


def run_config(name: str, wf):
    """Stage ``name``'s config as its outputs are keyed and made: the workflow's, resolved by
    the stage's ``run_config(cfg, execution)`` where it has one (the fit's thread count)."""
    cfg = wf.stages[name]
    resolve = getattr(registry.stage(name), "run_config", None)
    return resolve(cfg, wf.execution) if resolve is not None else cfg


def tasks_for(workdir: Path, objects, stages: list[str], wf, only: list[str] | None, threads: int):
    """The per-object tasks of a run."""
    ids = {o.info.id for o in objects}
    if only:
        missing = sorted(set(only) - ids)
        if missing:
            raise InputError(workdir, f"unknown object id(s) {missing}; known: {sorted(ids)}")
    configs = {n: to_dict(run_config(n, wf)) for n in stages}
    return [
        ObjectTask(
            str(workdir),
            to_dict(o.info),
            o.path,
            o.digest,
            [s for s in stages if s in registry.chain_of(o.info)],
            configs,
            threads,
        )
        for o in objects
        if o.keep and (not only or o.info.id in only)
    ]
