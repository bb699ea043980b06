"""Errors that name the file and the problem.

The CLI turns :class:`InputError` into a one-line message and exit code 2, and
:class:`BusyError` (another build holds the work directory) into exit code 3.
"""

from __future__ import annotations

from pathlib import Path


class PriorlibError(Exception):
    """Base class of priorlib's own errors."""


class InputError(PriorlibError, ValueError):
    """Bad input data: a corrupt or empty file, a missing property, a wrong version.

    ``str(err)`` reads ``"<path>: <problem>"``.
    """

    def __init__(self, path: str | Path | None, problem: str):
        self.path = None if path is None else Path(path)
        self.problem = problem
        super().__init__(problem if path is None else f"{path}: {problem}")


class BusyError(PriorlibError):
    """A work directory is locked by another running build."""


class MissingExtraError(PriorlibError, ImportError):
    """An optional backend is not installed; the message names the extra to install."""

    def __init__(self, package: str, extra: str, what: str):
        super().__init__(
            f"{what} needs the '{package}' package, which is not installed: "
            f"pip install 'priorlib[{extra}]'"
        )
        self.package = package
        self.extra = extra


def require(module: str, extra: str, what: str):
    """Import an optional heavy module lazily, or raise :class:`MissingExtraError`."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:  # pragma: no cover - exercised when an extra is missing
        raise MissingExtraError(module.split(".")[0], extra, what) from exc
