"""One build at a time per work directory: an advisory ``flock`` on ``WORKDIR/.lock``.

The kernel releases the lock when the holding process ends, however it ends (``kill -9``
included), so a crashed build never leaves a stale lock behind.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import time
from pathlib import Path

from online.atomic import make_parent
from online.errors import BusyError
from pipeline.engine.workdir import WorkDir


class WorkdirLock:
    """Context manager holding the work directory's lock; raises :class:`BusyError` if taken."""

    def __init__(self, workdir: str | Path):
        self.path = WorkDir(workdir).lock
        self._fd: int | None = None

    def __enter__(self) -> WorkdirLock:
        make_parent(self.path)  # InputError when a file stands in the way
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 4096).decode(errors="replace").strip()
            os.close(fd)
            try:
                h = json.loads(holder)
                who = f"pid {h['pid']} on {h['host']}, since {h['started']}"
            except (ValueError, KeyError):
                who = "another process"
            raise BusyError(
                f"{self.path.parent}: another priorlib build is running on this work directory "
                f"({who}); wait for it to finish or use another -o/--workdir"
            ) from None
        os.ftruncate(fd, 0)
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": time.strftime("%Y-%m-%d %H:%M:%S"),
        }
        os.write(fd, json.dumps(info).encode())
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None
