"""The local process pool: workers that die with their driver, a dead worker named, not a traceback.

Parent death. Each worker asks the kernel for ``SIGKILL`` when its parent dies
(``prctl(PR_SET_PDEATHSIG, SIGKILL)``, Linux) and runs a watchdog thread that kills the worker
once its parent pid changes (any OS: an orphan is re-parented). So a ``kill -9`` of the build
driver alone takes its workers with it within about a second; they never go on writing into
a work directory whose lock is gone. (The work they had in flight was in ``.tmp-*`` folders,
swept by the next run.)

A worker that dies (the out-of-memory killer's ``SIGKILL``, a segfault) breaks a
``ProcessPoolExecutor``: every pending future raises ``BrokenProcessPool``. Each worker reports
``(pid, object ids)`` on a queue when it starts a task, so the driver knows which objects were in
flight on the dead worker: those get a "failed" event that names the worker and its signal
(the build ends with exit 1, ``last_run.json`` written, one line per object); the other tasks —
in flight on the workers the broken pool terminated, or not started — run again on a fresh pool.
"""

from __future__ import annotations

import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Iterator

from pipeline.engine.dag import Event
from pipeline.engine.tasks import run_task
from pipeline.engine.workdir import WorkDir

_PR_SET_PDEATHSIG = 1
_started = None  # the worker's end of the driver's "task started" queue


def init_worker(threads: int, parent_pid: int, started) -> None:
    """Pool initializer: thread limits, death with the parent, the "task started" queue."""
    global _started
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ[var] = str(threads)
    die_with_parent(parent_pid)
    _started = started
    # tqdm's default lock is a multiprocessing semaphore of this process alone (not shared with
    # the other workers); a worker killed with one makes the resource tracker warn at the end.
    from tqdm import tqdm

    tqdm.set_lock(threading.RLock())


def die_with_parent(parent_pid: int, poll: float = 0.5) -> None:
    """Make this process die when ``parent_pid`` (its parent) does: the kernel's parent-death
    signal where there is one, and a watchdog thread polling ``os.getppid()`` every ``poll``
    seconds everywhere."""
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - no prctl: the watchdog remains
            pass
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll)
        os.kill(os.getpid(), signal.SIGKILL)

    threading.Thread(target=watch, name="priorlib-parent-watchdog", daemon=True).start()


def task_objects(task) -> list[str]:
    """The object ids of a task (an object's chain, or a batched stage's group)."""
    return [task.obj["id"]] if hasattr(task, "obj") else [o["id"] for o in task.objs]


def run_tracked(task) -> list[dict]:
    """Worker entry point: say which objects this process starts, then run the task."""
    if _started is not None:
        _started.put((os.getpid(), task_objects(task)))
    return run_task(task)


def run_pool(tasks: list, workers: int, threads: int) -> Iterator[list[dict]]:
    """Every task on a pool of ``workers`` spawned processes (spawn: no inherited threads or GPU
    state); event lists in completion order. A worker that dies fails its objects (see the
    module docstring) and the pool is started again for the rest."""
    todo = list(tasks)
    while todo:
        lost, todo = yield from _one_pool(todo, workers, threads)
        yield from lost


def _one_pool(tasks: list, workers: int, threads: int):
    """Run ``tasks`` until they are done or the pool breaks. Yields finished tasks' events;
    returns (the failed events of the objects on the dead worker, the tasks to run again)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    ctx = mp.get_context("spawn")
    started = ctx.SimpleQueue()
    running: dict[str, int] = {}  # object id -> pid of the worker that started it
    consumed: set = set()
    n = max(1, min(workers, len(tasks)))
    with ProcessPoolExecutor(
        n, mp_context=ctx, initializer=init_worker, initargs=(threads, os.getpid(), started)
    ) as pool:
        futures = {pool.submit(run_tracked, t): t for t in tasks}
        procs = dict(getattr(pool, "_processes", None) or {})  # pid -> Process, for exit codes
        try:
            for fut in as_completed(futures):
                events = fut.result()
                consumed.add(fut)
                _drain(started, running)  # each loop: the queue's pipe never fills up
                yield events
            return [], []
        except BrokenProcessPool:
            pass
    _drain(started, running)
    for fut in consumed:
        for oid in task_objects(futures[fut]):
            running.pop(oid, None)
    again, unknown = [], []
    for fut, task in futures.items():
        if fut in consumed:
            continue
        if fut.exception() is None:  # finished before the pool broke
            yield fut.result()
            for oid in task_objects(task):
                running.pop(oid, None)
        elif any(oid in running for oid in task_objects(task)):
            unknown.append(task)
        else:
            again.append(task)
    codes = {pid: _exit_code(procs.get(pid)) for pid in set(running.values())}
    dead = {pid for pid, c in codes.items() if c != -signal.SIGTERM}  # the pool SIGTERMs the rest
    if not dead:  # cannot tell which worker died: every object in flight is suspect
        dead = set(codes)
    lost = []
    for task in unknown:
        pids = {running[o] for o in task_objects(task) if o in running}
        if pids & dead:
            pid = min(pids & dead)
            lost.append([_lost_event(task, oid, pid, codes.get(pid)) for oid in task_objects(task)])
        else:
            again.append(task)
    if not lost:  # no task was started (a worker died at start-up): do not loop
        msg = "the worker processes died before starting any object; see the log above"
        lost = [
            [
                Event(o, "*", "failed", message=msg, error="internal").__dict__
                for o in task_objects(t)
            ]
            for t in again
        ]
        again = []
    return lost, again


def _drain(started, running: dict[str, int]) -> None:
    while not started.empty():
        pid, oids = started.get()
        for oid in oids:
            running[oid] = pid


def _exit_code(proc) -> int | None:
    if proc is None:
        return None
    proc.join(5)
    return proc.exitcode


def _lost_event(task, oid: str, pid: int, code: int | None) -> dict:
    """The "failed" event of an object that was in flight on worker ``pid`` when it died."""
    if code is not None and code < 0:
        sig = signal.Signals(-code).name
        how = f"was killed by {sig}" + (" (the out-of-memory killer?)" if sig == "SIGKILL" else "")
    else:
        how = "died" if code is None else f"exited with code {code}"
    stage = _stage_in_flight(task, oid, pid)
    msg = f"the worker process (pid {pid}) {how} while running this object; rerun to resume"
    return Event(
        oid, stage, "failed", message=msg, error="internal", worker=f"{socket.gethostname()}:{pid}"
    ).__dict__


def _stage_in_flight(task, oid: str, pid: int) -> str:
    """The stage whose temporary folder (``objects/<id>/.tmp-<stage>.<pid>.*``) the worker left."""
    stages = task.stages if hasattr(task, "stages") else [task.stage]
    d = WorkDir(task.workdir).object(oid)
    for name in stages:
        if any(d.glob(f".tmp-{name}.{pid}.*")):
            return name
    return stages[0] if len(stages) == 1 else "/".join(stages)
