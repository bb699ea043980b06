"""Write files and folders under a temporary name, then rename them into place.

A reader (or a rerun after ``kill -9``) sees either the old complete output or the new complete
output, never a half-written one. Temporary names start with ``.tmp-`` so that a runner can
sweep the leftovers of a killed process.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import uuid
from pathlib import Path

from online.errors import InputError

TMP_PREFIX = ".tmp-"


def make_parent(path: str | Path) -> None:
    """Create the folder ``path`` goes in; InputError (naming ``path``) when a file is in the way."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError) as exc:
        blocker = next((p for p in path.parents if p.exists() and not p.is_dir()), path.parent)
        raise InputError(path, f"cannot be written: {blocker} is a file, not a folder") from exc


def tmp_sibling(path: str | Path) -> Path:
    """A unique temporary path in the same folder as ``path`` (same filesystem, so rename is atomic)."""
    path = Path(path)
    return path.with_name(f"{TMP_PREFIX}{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}")


@contextlib.contextmanager
def atomic_path(path: str | Path):
    """Yield a temporary file path; on success rename it onto ``path``, on error delete it.

    The suffix of ``path`` is kept (``.tmp-x.h5.1234.ab12cd34.h5``) for libraries that pick a
    format from the extension.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(path, "is a folder: give a file name")
    make_parent(path)
    tmp = tmp_sibling(path)
    tmp = tmp.with_name(tmp.name + path.suffix)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def read_json(path: str | Path, kind: type = dict, what: str = "file"):
    """The JSON document of ``path``, which must be a ``kind`` (dict or list); InputError naming
    the file when it is unreadable, not JSON or of another shape (``what`` says what it is)."""
    import json

    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(path, f"{what} is not valid JSON ({exc})") from exc
    if not isinstance(doc, kind):
        raise InputError(path, f"{what} holds a {type(doc).__name__}, not a {kind.__name__}")
    return doc


def read_cached_json(path: str | Path) -> dict | None:
    """A cache or record file's JSON object, or None when it is missing, corrupt or not an
    object: the caller then redoes what it records."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        return read_json(path)
    except InputError:
        return None


def write_bytes(path: str | Path, data: bytes) -> None:
    """Atomically write ``data`` to ``path``."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())


def write_text(path: str | Path, text: str) -> None:
    """Atomically write UTF-8 ``text`` to ``path``."""
    write_bytes(path, text.encode("utf-8"))


def check_out_dir(path: str | Path, owner_file: str | None = None) -> None:
    """Refuse (InputError) an output folder :func:`atomic_dir` must not replace — a file, a
    non-empty folder without ``owner_file`` — and create its parent. Commands call it before
    their work so that a bad ``-o`` fails at once."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(path, "exists and is a file, not an output folder")
    if owner_file and path.is_dir() and any(path.iterdir()) and not (path / owner_file).exists():
        raise InputError(path, f"exists and is not an output of this command (no {owner_file}): "
                         "remove it or choose another folder")  # fmt: skip
    make_parent(path)


@contextlib.contextmanager
def atomic_dir(path: str | Path, owner_file: str | None = None):
    """Yield a temporary folder; on success it replaces ``path`` whole, on error it is deleted.

    Replacing: the old folder is renamed aside, the new one renamed into place, the old one
    removed. A crash between the two renames leaves ``path`` missing (never half written), which
    a rerun treats as "not done". With ``owner_file`` (the file every output of this kind
    holds, e.g. ``report.json``) an existing non-empty folder without it is someone else's and
    is refused (InputError) before anything is written, as is a ``path`` that is a file.
    """
    path = Path(path)
    check_out_dir(path, owner_file)
    tmp = tmp_sibling(path)
    tmp.mkdir()
    try:
        yield tmp
        old = None
        if path.exists():
            old = tmp_sibling(path)
            os.replace(path, old)
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def sweep_tmp(root: str | Path) -> int:
    """Delete leftovers of killed writers (names starting with ``.tmp-``) under ``root``."""
    n = 0
    root = Path(root)
    if not root.exists():
        return 0
    for p in sorted(root.rglob(f"{TMP_PREFIX}*"), key=lambda q: len(q.parts), reverse=True):
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
        n += 1
    return n
