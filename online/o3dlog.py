"""Open3D's own messages go to Python's log, not stdout.

Open3D's C++ logger prints ``[Open3D WARNING] ...`` lines, with terminal colour codes, straight
to file descriptor 1, where they mix into a command's results. :func:`open3d_to_log` (a context
manager, or the decorator :func:`logged`) sends file descriptor 1 to a temporary file while
Open3D runs; afterwards each ``[Open3D LEVEL]`` line, colour codes removed, is logged on the
``open3d`` logger at that level (Python's default handler prints warnings and errors on stderr,
plainly), and any other output written meanwhile goes on to stdout unchanged.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import re
import sys
import tempfile
import threading

LOG = logging.getLogger("open3d")
"""The logger Open3D's lines go to."""

_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")
_TAG = re.compile(r"^\[Open3D (DEBUG|INFO|WARNING|ERROR)\]\s*(.*)$")
_LEVELS = {"DEBUG": logging.DEBUG, "INFO": logging.INFO, "WARNING": logging.WARNING}
_lock = threading.Lock()
_state = {"depth": 0, "saved": None, "file": None}


def forward(text: str, out=None) -> None:
    """Log each ``[Open3D LEVEL]`` line of ``text`` on :data:`LOG`; write the rest to ``out``
    (default: the current ``sys.stdout``)."""
    rest = []
    for raw in text.splitlines(keepends=True):
        line = _ANSI.sub("", raw).rstrip("\r\n")
        m = _TAG.match(line.strip())
        if m:
            LOG.log(_LEVELS.get(m.group(1), logging.ERROR), "%s", m.group(2))
        elif line.strip():
            rest.append(raw)
    if rest:
        out = out or sys.stdout
        out.write("".join(rest))
        out.flush()


@contextlib.contextmanager
def open3d_to_log():
    """Capture file descriptor 1 for the block (nested and threaded uses share one capture,
    forwarded when the outermost ends): see the module docstring."""
    with _lock:
        if _state["depth"] == 0:
            sys.stdout.flush()
            tmp = tempfile.TemporaryFile(mode="w+b")
            _state["saved"], _state["file"] = os.dup(1), tmp
            os.dup2(tmp.fileno(), 1)
        _state["depth"] += 1
    try:
        yield
    finally:
        with _lock:
            _state["depth"] -= 1
            if _state["depth"] == 0:
                saved, tmp = _state["saved"], _state["file"]
                os.dup2(saved, 1)
                os.close(saved)
                tmp.seek(0)
                text = tmp.read().decode("utf-8", "replace")
                tmp.close()
                _state["saved"] = _state["file"] = None
                forward(text)


def logged(fn):
    """Decorator: run ``fn`` inside :func:`open3d_to_log`."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with open3d_to_log():
            return fn(*args, **kwargs)

    return wrapper
