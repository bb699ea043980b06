"""One run of the pipeline on a work directory: lock, ingest, per-object chains, global stages.

Used by every CLI subcommand (``priorlib clean`` runs up to clean, ``priorlib render`` up to
render, ``priorlib build`` everything). The run's events are saved as ``WORKDIR/last_run.json``
(which object's which stage ran, was cached, dropped or failed, and why).
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

from online.atomic import read_json, recover_leftovers, resolve_output, write_text
from online.errors import InputError
from online.progress import progress
from pipeline.engine import registry
from pipeline.engine.batched import batch_tasks, phases
from pipeline.engine.dag import BuildResult, run_global
from pipeline.engine.executors import default_workers, executor_for, executor_session
from pipeline.engine.lock import WorkdirLock
from pipeline.engine.status import write_clean_report
from pipeline.engine.tasks import tasks_for
from pipeline.engine.workdir import WorkDir
from pipeline.engine.workflow import Workflow, save_workflow


def chain_upto(stage: str | None) -> tuple[list[str], list[str]]:
    """(per-object stages, global stages) to run for a command that ends at ``stage``."""
    per = list(registry.PER_OBJECT_STAGES)
    glob = list(registry.GLOBAL_STAGES)
    if stage is None:
        return per, glob
    if stage in per:
        return per[: per.index(stage) + 1], []
    if stage in glob:
        return per, glob[: glob.index(stage) + 1]
    raise ValueError(f"unknown stage {stage!r}")


def recorded_source(workdir: Path) -> Path:
    """The source a work directory was built from."""
    p = WorkDir(workdir).source
    if not p.is_file():
        raise InputError(
            workdir, "not a priorlib work directory (run 'priorlib clean SRC -o WORKDIR' first)"
        )

    doc = read_json(p, what="the work directory's source record")
    if not isinstance(doc.get("source"), str):
        raise InputError(p, "the work directory's source record names no 'source'")
    return Path(doc["source"])


def run(
    src: str | Path,
    workdir: str | Path,
    wf: Workflow,
    upto: str | None = None,
    only: list[str] | None = None,
    library: str | Path | None = None,
    progress: bool = True,
) -> BuildResult:
    """Run the pipeline; see the module docstring. Raises InputError/BusyError."""
    workdir = Path(workdir).resolve()
    fresh = not workdir.exists()
    _check_workdir(workdir)
    try:
        with WorkdirLock(workdir):
            return _run_locked(Path(src), workdir, wf, upto, only, library, progress)
    except InputError:
        if fresh:  # bad input on a new work directory: leave nothing behind
            shutil.rmtree(workdir, ignore_errors=True)
        raise


def _check_workdir(workdir: Path) -> None:
    """A work directory is new, empty, or one of ours: never write among someone's files."""
    if workdir.exists() and not workdir.is_dir():
        raise InputError(workdir, "exists and is a file, not a work directory")
    if workdir.is_dir() and any(workdir.iterdir()):
        if not WorkDir(workdir).is_ours():
            raise InputError(
                workdir,
                "exists and is not a priorlib work directory: remove it or choose another folder",
            )


def _run_locked(src, workdir, wf, upto, only, library, progress) -> BuildResult:
    wd = WorkDir(workdir)
    wd.sweep()
    # temp files of a killed index beside the library
    recover_leftovers(resolve_output(library or wd.default_library))
    objects = registry.load(registry.INGEST)(src, workdir, wf.ingest)
    write_text(wd.source, json.dumps({"source": str(Path(src).resolve())}))
    save_workflow(wf, wd.workflow)
    per, glob = chain_upto(upto)
    ex = wf.execution
    tasks = tasks_for(workdir, objects, per, wf, only, ex.threads_per_worker)
    result = BuildResult()
    for events in _progress(_run_phases(tasks, per, wf), len(tasks), progress, per):
        result.events.extend(events)
    result.failed = [e for e in result.events if e["action"] == "failed"]

    report = write_clean_report(workdir, objects, print_table=progress)
    if "index" in glob and not result.failed and not only and report["n_kept"] == 0:
        why = [f"{r['id']} by {r['stage']}: {r['reason']}" for r in report["instances"]]
        more = f" (+{len(why) - 3} more)" if len(why) > 3 else ""
        raise InputError(src, f"no object kept, no library written: {'; '.join(why[:3])}{more}")
    if glob and not result.failed and not only:
        out = Path(library) if library else wd.default_library
        meta = {"workflow": wf.to_dict(), "source": str(src)}
        for name in glob:
            result.global_events.append(
                run_global(workdir, name, wf.stages[name], objects, out, meta)
            )
        result.library = str(out)
    doc = {
        "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
        "upto": upto,
        "only": only,
        "workers": default_workers(len(tasks), ex.workers),
        "executor": ex.executor,
        "events": result.events,
        "global_events": result.global_events,
    }
    write_text(wd.last_run, json.dumps(doc, indent=1))
    return result


def _run_phases(tasks: list, per: list[str], wf):
    """Run the per-object stages: each object's whole chain, or, when a stage batches
    (:mod:`pipeline.engine.batched`), in phases — objects whose previous phase did not end "ran" or
    "cached" are left out of the later ones. Yields one list of events per object."""

    plan = phases(per, wf)
    ex = wf.execution
    if len(plan) == 1:
        yield from executor_for(ex, len(tasks))(tasks)
        return
    alive = {t.obj["id"]: [] for t in tasks}
    with executor_session(ex, len(tasks)) as run:  # one dask cluster for all phases
        yield from _phases_on(run, plan, tasks, alive)
    yield from alive.values()


def _phases_on(run, plan, tasks: list, alive: dict):
    """The phases of :func:`_run_phases` through ``run``; finished objects' events yielded."""
    from dataclasses import replace

    for stages, size in plan:
        todo = [
            replace(t, stages=[s for s in stages if s in registry.chain_of(t.obj)])
            for t in tasks
            if t.obj["id"] in alive
        ]
        todo = [t for t in todo if t.stages]  # an object whose chain has none of this phase's
        want = {t.obj["id"]: len(t.stages) for t in todo}
        if size > 1:
            todo = batch_tasks(todo, stages[0], size)
        for events in run(todo):
            by_obj: dict[str, list] = {}
            for e in events:
                by_obj.setdefault(e["object"], []).append(e)
            for oid, evs in by_obj.items():
                alive[oid].extend(evs)
                if any(e["action"] not in ("ran", "cached") for e in evs) or len(evs) < want[oid]:
                    yield alive.pop(oid)


def _progress(it, total: int, show: bool, stages: list[str]):
    if not show or total == 0:
        yield from it
        return

    with progress(total=total, desc=" → ".join(stages), unit="object") as bar:
        for events in it:
            bar.update(1)
            yield events
