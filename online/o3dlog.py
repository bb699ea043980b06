"""Open3D's own messages go to Python's log, not stdout.

Open3D's logger prints ``[Open3D WARNING] ...`` lines, with terminal colour codes, through
Python's ``sys.stdout`` (its Python module sets a print function on the C++ logger), where they
mix into a command's results. While :func:`open3d_to_log` (a context manager, or the decorator
:func:`logged`) is active, ``sys.stdout`` is a filter: each ``[Open3D LEVEL]`` line, colour
codes removed, is logged on the ``open3d`` logger at that level (Python's default handler
prints warnings and errors on stderr, plainly); anything else goes on to stdout unchanged.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import re
import sys
import threading

LOG = logging.getLogger("open3d")
"""The logger Open3D's lines go to."""

_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")
_TAG = re.compile(r"^\[Open3D (DEBUG|INFO|WARNING|ERROR)\]\s*(.*)$")
_LEVELS = {"DEBUG": logging.DEBUG, "INFO": logging.INFO, "WARNING": logging.WARNING}
_BENIGN = re.compile(r"Too few correspondences \(\d+\) after mutual filter, fall back")
"""Warnings that say what Open3D did instead, not that anything went wrong (RANSAC on a small
or far object's few features, as every registration try of the pose search runs it): logged
at DEBUG."""
_lock = threading.Lock()
_state = {"depth": 0, "filter": None}


def forward(text: str, out=None) -> None:
    """Log each ``[Open3D LEVEL]`` line of ``text`` on :data:`LOG`; write the rest to ``out``
    (default: the current ``sys.stdout``)."""
    rest = []
    for raw in text.splitlines(keepends=True):
        line = _ANSI.sub("", raw).strip()
        m = _TAG.match(line)
        if m:
            level = _LEVELS.get(m.group(1), logging.ERROR)
            if _BENIGN.match(m.group(2)):
                level = logging.DEBUG
            LOG.log(level, "%s", m.group(2))
        else:
            rest.append(raw)
    if rest:
        out = out or sys.stdout
        out.write("".join(rest))


class _Filter:
    """``sys.stdout`` while Open3D runs: Open3D's lines to the log, the rest to ``out``."""

    def __init__(self, out):
        self.out, self._part = out, ""

    def write(self, s: str) -> int:
        text = self._part + s
        cut = text.rfind("\n") + 1
        self._part = text[cut:]
        if cut:
            forward(text[:cut], self.out)
        return len(s)

    def flush(self) -> None:
        if self._part:
            part, self._part = self._part, ""
            forward(part, self.out)
        self.out.flush()

    def __getattr__(self, name):  # isatty, fileno, encoding ... of the real stdout
        return getattr(self.out, name)


@contextlib.contextmanager
def open3d_to_log():
    """Filter ``sys.stdout`` for the block (nested and threaded uses share one filter, removed
    when the outermost ends): see the module docstring."""
    with _lock:
        if _state["depth"] == 0:
            _state["filter"] = _Filter(sys.stdout)
            sys.stdout = _state["filter"]
        _state["depth"] += 1
    try:
        yield
    finally:
        with _lock:
            _state["depth"] -= 1
            if _state["depth"] == 0:
                filt, _state["filter"] = _state["filter"], None
                filt.flush()
                if sys.stdout is filt:  # unless someone replaced it meanwhile
                    sys.stdout = filt.out


def logged(fn):
    """Decorator: run ``fn`` inside :func:`open3d_to_log`."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with open3d_to_log():
            return fn(*args, **kwargs)

    return wrapper
