"""Run per-object tasks: inline, on a local process pool, or on a dask.distributed cluster.

Every executor runs the same function, :func:`pipeline.engine.tasks.run_task`, on the same picklable
tasks (an object's chain, or a batched stage over a group of objects), so a build gives identical outputs whichever executor ran it.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator

from online.errors import require
from pipeline.engine.tasks import ObjectTask, run_task
from pipeline.engine.workers import run_pool


def default_workers(n_tasks: int, workers: int) -> int:
    """``workers`` or one per core, never more than the tasks."""
    n = workers if workers > 0 else (os.cpu_count() or 1)
    return max(1, min(n, n_tasks))


def run_inline(tasks: list[ObjectTask]) -> Iterator[list[dict]]:
    """In this process, one after the other."""
    for t in tasks:
        yield run_task(t)


def run_local(tasks: list[ObjectTask], workers: int, threads: int) -> Iterator[list[dict]]:
    """On a pool of ``workers`` spawned processes that die with this one; a worker that dies
    (the out-of-memory killer) fails the objects it had in flight, not the build
    (:mod:`pipeline.engine.workers`)."""

    yield from run_pool(tasks, workers, threads)


def make_jobqueue_cluster(kind: str, options: dict, jobs: int):
    """A dask-jobqueue cluster (``slurm``, ``pbs``, ``sge``, ``lsf``) asking for ``jobs`` jobs."""

    jq = require("dask_jobqueue", "cluster", f"the '{kind}' cluster profile")
    classes = {
        "slurm": jq.SLURMCluster,
        "pbs": jq.PBSCluster,
        "sge": jq.SGECluster,
        "lsf": jq.LSFCluster,
    }
    if kind not in classes:
        raise ValueError(f"unknown cluster kind {kind!r}; known: {sorted(classes)}")
    cluster = classes[kind](**options)
    if jobs > 0:
        cluster.scale(jobs=jobs)
    return cluster


def _dask_client(
    scheduler: str | None,
    workers: int,
    cluster_kind: str | None = None,
    cluster_options: dict | None = None,
    jobs: int = 1,
):
    """(client, cluster or None): a client of the scheduler at ``scheduler``, of a new jobqueue
    cluster (``cluster_kind``), or of a new LocalCluster of ``workers`` processes."""
    from distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler), None
    if cluster_kind:
        cluster = make_jobqueue_cluster(cluster_kind, cluster_options or {}, jobs)
    else:
        cluster = LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
        )
    return Client(cluster), cluster


def _run_on(client, tasks: list) -> Iterator[list[dict]]:
    """Every task on the client's workers; event lists in completion order."""
    from distributed import as_completed

    keys = [getattr(t, "name", None) or f"priorlib-{t.obj['id']}" for t in tasks]
    futures = client.map(run_task, tasks, pure=False, key=keys)
    for fut in as_completed(futures):
        yield fut.result()


def run_dask(
    tasks: list[ObjectTask],
    scheduler: str | None,
    workers: int,
    threads: int,
    cluster_kind: str | None = None,
    cluster_options: dict | None = None,
    jobs: int = 1,
) -> Iterator[list[dict]]:
    """On a dask.distributed cluster at ``scheduler``, a jobqueue cluster, or a LocalCluster."""
    client, cluster = _dask_client(scheduler, workers, cluster_kind, cluster_options, jobs)
    try:
        yield from _run_on(client, tasks)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


@contextlib.contextmanager
def executor_session(ex, n_tasks: int):
    """A run function ``run(tasks) -> iterator of event lists`` for several calls (a build's
    phases). With dask, one client — and one cluster, when it starts one — serves them all, so
    a jobqueue build waits in the batch queue once; locally each call gets
    :func:`executor_for` (its worker count fitted to that call's tasks)."""
    if ex.executor != "dask":
        yield lambda ts: executor_for(ex, len(ts))(ts)
        return
    n = default_workers(n_tasks, ex.workers)
    thr = _threads(ex, n)
    client, cluster = _dask_client(ex.scheduler, n, ex.cluster, ex.cluster_options, ex.jobs)
    try:
        yield lambda ts: _run_on(client, [_with_threads(t, thr) for t in ts])
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def executor_for(ex, n_tasks: int) -> Callable[[list[ObjectTask]], Iterator[list[dict]]]:
    """The run function for a :class:`pipeline.engine.workflow.ExecutionConfig`."""
    kind = ex.executor
    n = default_workers(n_tasks, ex.workers)
    thr = _threads(ex, n)
    if kind == "dask":
        return lambda ts: run_dask(
            [_with_threads(t, thr) for t in ts],
            ex.scheduler,
            n,
            thr,
            ex.cluster,
            ex.cluster_options,
            ex.jobs,
        )
    if kind != "local":
        raise ValueError(f"unknown executor {kind!r} (local or dask)")
    if n == 1:
        return lambda ts: run_inline([_with_threads(t, thr) for t in ts])
    return lambda ts: run_local([_with_threads(t, thr) for t in ts], n, thr)


def _threads(ex, n_workers: int) -> int:
    """Threads per worker: the workflow's, or the cores shared among the workers."""
    if ex.threads_per_worker > 0:
        return ex.threads_per_worker
    return max(1, (os.cpu_count() or 1) // n_workers)


def _with_threads(t: ObjectTask, n: int) -> ObjectTask:
    t.threads = n
    return t
