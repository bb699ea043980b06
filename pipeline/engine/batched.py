"""Batched stages: one stage run for a group of objects at once (the fit stage on a GPU).

A stage that can do several objects in one go defines ``run_batch(ctxs) -> [summary, ...]`` and
names the config field holding the group size in ``batch_field``. When that size is above 1,
a build runs in phases (:func:`phases`): every object's chain up to the batched stage, then the
batched stage over groups of objects (:class:`BatchTask`), then the rest of each chain. Each
object of a group still gets its own output folder, content key and ``done.json``, exactly as
when run alone, so caching, ``status`` and reruns see no difference; the group size itself is
in the stage's ``key_ignores`` (a batch computes what one-by-one runs compute, up to float
rounding). If the batched call fails, each half of the group is tried on its own (bisection),
so one bad object fails alone, with its own error, and the others still run batched.
"""

from __future__ import annotations

import time
from contextlib import ExitStack
from dataclasses import asdict, dataclass
from pathlib import Path

from online.atomic import atomic_dir
from online.configs import from_dict
from pipeline.engine import registry
from pipeline.engine.dag import Event, Pending, finish_output, plan_stage, stage_context
from pipeline.engine.stage import ObjectInfo
from pipeline.engine.tasks import ObjectTask, limit_threads, run_stage, stage_event


@dataclass
class BatchTask:
    """One batched stage for a group of objects, as sent to a worker (picklable)."""

    workdir: str
    objs: list[dict]
    raw_paths: list[str]
    raw_digests: list[str]
    stage: str
    configs: dict[str, dict]
    threads: int = 0

    @property
    def name(self) -> str:
        """A unique task name (dask key)."""
        return f"{self.stage}-batch-{self.objs[0]['id']}-{len(self.objs)}"

    def run(self) -> list[dict]:
        """The batched stage, in this process (:func:`run_batch_task`)."""
        return run_batch_task(self)


def batch_size(stage, cfg) -> int:
    """The group size of a stage's config: its ``batch_field``, resolved by the stage's
    ``resolve_batch`` when it has one (e.g. 0 = auto). 1 for stages that cannot batch."""
    field = getattr(stage, "batch_field", None)
    if field is None or not hasattr(stage, "run_batch"):
        return 1
    n = getattr(cfg, field)
    resolve = getattr(stage, "resolve_batch", None)
    return max(1, int(resolve(cfg) if resolve is not None else n))


def phases(stages: list[str], wf) -> list[tuple[list[str], int]]:
    """Split a chain into phases: [(stages, 1)] when nothing batches, else (before, 1),
    ([batched], size), (after, 1), leaving out empty phases."""
    for i, name in enumerate(stages):
        stage = registry.stage(name)
        size = batch_size(stage, wf.stages[name])
        if size > 1:
            out = [(stages[:i], 1), ([name], size), (stages[i + 1 :], 1)]
            return [(s, n) for s, n in out if s]
    return [(stages, 1)]


def batch_tasks(chain_tasks: list[ObjectTask], stage: str, size: int) -> list[BatchTask]:
    """Groups of ``size`` objects (in order) for one batched stage."""
    out = []
    for a in range(0, len(chain_tasks), size):
        group = chain_tasks[a : a + size]
        t0 = group[0]
        out.append(
            BatchTask(
                t0.workdir,
                [t.obj for t in group],
                [t.raw_path for t in group],
                [t.raw_digest for t in group],
                stage,
                t0.configs,
                t0.threads,
            )
        )
    return out


def run_batch_task(task: BatchTask) -> list[dict]:
    """Worker entry point: the batched stage for a group. Returns events as dicts."""
    limit_threads(task.threads)
    workdir = Path(task.workdir)
    stage = registry.stage(task.stage)
    cfg = from_dict(stage.config_cls, task.configs.get(task.stage), task.stage)
    objs = [ObjectInfo(**o) for o in task.objs]
    events: dict[str, Event] = {}
    todo: list[tuple[int, Pending]] = []
    for i, obj in enumerate(objs):
        job = stage_event(
            obj.id,
            stage.name,
            plan_stage,
            workdir,
            obj,
            stage,
            cfg,
            task.raw_paths[i],
            task.raw_digests[i],
        )
        if isinstance(job, Pending):
            todo.append((i, job))
        else:
            events[obj.id] = job
    ctx = (workdir, stage, cfg, task.configs)
    for ev in _run_group(ctx, [j for _, j in todo], {j.obj.id: i for i, j in todo}, task):
        events[ev.object] = ev
    return [asdict(events[o.id]) for o in objs]


def _run_group(ctx, jobs: list[Pending], index: dict[str, int], task: BatchTask) -> list[Event]:
    """The pending outputs of a group: together, or, if that fails, each half on its own
    (bisection), down to single objects run as usual, which fail alone with their own error."""
    workdir, stage, cfg, configs = ctx
    if len(jobs) == 1:
        j = jobs[0]
        i = index[j.obj.id]
        return [
            stage_event(
                j.obj.id,
                stage.name,
                run_stage,
                workdir,
                j.obj,
                stage,
                cfg,
                task.raw_paths[i],
                task.raw_digests[i],
                configs,
            )
        ]
    if not jobs:
        return []
    try:
        return _run_together(workdir, stage, cfg, jobs, configs)
    except Exception:  # noqa: BLE001 - each half is retried, and a single object reports its error
        half = len(jobs) // 2
        return _run_group(ctx, jobs[:half], index, task) + _run_group(ctx, jobs[half:], index, task)


def _run_together(workdir: Path, stage, cfg, jobs: list[Pending], configs: dict) -> list[Event]:
    """``stage.run_batch`` on the pending outputs; all are renamed into place only if every one
    succeeded (any exception leaves none)."""
    t0 = time.perf_counter()
    with ExitStack() as stack:
        tmps = [stack.enter_context(atomic_dir(j.final)) for j in jobs]
        ctxs = [stage_context(j, t, cfg, workdir, configs) for j, t in zip(jobs, tmps)]
        summaries = stage.run_batch(ctxs)
        seconds = (time.perf_counter() - t0) / len(jobs)
        events = []
        for j, t, summ in zip(jobs, tmps, summaries):
            summ = dict(summ or {}, batched_with=len(jobs))
            ev = finish_output(t, stage, cfg, j, "ok", "", summ, seconds)
            ev.message = f"batched with {len(jobs) - 1} other object(s)"
            events.append(ev)
    return events
