"""Check that an output can be written, and that there is plausibly room, before the work.

A read-only or full ``-o`` used to fail with a traceback after hours of work (or after the
mapping): commands call :func:`check_writable` on their outputs first, and turn a disk that
fills up during the work into one line (:func:`os_error_line`).
"""

from __future__ import annotations

import errno
import os
import shutil
from pathlib import Path

from online.errors import InputError

MIN_FREE = 16 << 20
"""Free bytes an output needs at least (16 MiB: a map's meshes, a small library)."""

DISK_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM)
"""OS errors that mean "this output cannot be written here" rather than a bug."""


def _existing(path: Path) -> Path:
    """``path`` or its nearest existing ancestor."""
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_writable(path: str | Path, need_bytes: int = MIN_FREE, inside: bool = False) -> None:
    """InputError naming ``path`` unless a file can be created where ``path``'s writer puts
    its temporary files — beside it (``path``'s folder, or the nearest folder above that
    exists), or in it with ``inside`` (a work directory) — and that filesystem has at least
    ``need_bytes`` free. Probes with a small file that it removes; creates nothing else."""
    path = Path(path).absolute()
    where = path if inside and path.is_dir() else _existing(path.parent)
    if not where.is_dir():
        raise InputError(path, f"cannot be written: {where} is a file, not a folder")
    probe = where / f".tmp-probe.{os.getpid()}"
    try:
        with open(probe, "wb") as f:
            f.write(b"\0")
            f.flush()
            os.fsync(f.fileno())
    except OSError as exc:
        raise InputError(path, f"cannot be written: {exc.strerror or exc} in {where}") from exc
    finally:
        try:
            probe.unlink()
        except OSError:
            pass
    free = shutil.disk_usage(where).free
    if free < need_bytes:
        raise InputError(
            path,
            f"no room: {free / 2**20:.1f} MiB free in {where}, at least "
            f"{need_bytes / 2**20:.0f} MiB needed",
        )


def os_error_line(exc: OSError) -> str | None:
    """The one-line message of a disk error during the work (full, read-only, no permission),
    naming the file; None for other OS errors (a bug: let it show)."""
    if exc.errno not in DISK_ERRNOS:
        return None
    where = exc.filename or ""
    return f"{where}: cannot be written: {exc.strerror or exc}" if where else str(exc)


def disk_error_exit(exc: OSError, prog: str) -> int:
    """A command's answer to an OSError during the work: a disk error (:func:`os_error_line`)
    is printed as ``PROG: error: LINE`` and gives exit 1; any other OSError is re-raised."""
    import sys

    line = os_error_line(exc)
    if line is None:
        raise exc
    print(f"{prog}: error: {line}", file=sys.stderr)
    return 1
