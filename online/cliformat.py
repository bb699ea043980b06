"""What every ``--help`` of ``priorlib`` and ``priorlib-map`` shares: defaults shown, a version,
one vocabulary (docs/cli.md).

:class:`DefaultsFormatter` appends ``(default: X)`` to an option's help unless the help already
says its default or there is none to say (None, False, empty); descriptions keep their line
breaks. :func:`old_spelling` keeps an earlier flag name working as a hidden alias that prints
one deprecation line naming the new one; :func:`plain` turns a docstring paragraph into the
plain text a ``--help`` shows.
"""

from __future__ import annotations

import argparse
import re
import sys


class DefaultsFormatter(argparse.RawDescriptionHelpFormatter):
    """Help with each option's default (module docstring)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        if (
            "default" in text
            or "%(default)" in text
            or d is None
            or d is False
            or d == argparse.SUPPRESS
            or d == []
            or d == ""
            or isinstance(action, (argparse._HelpAction, argparse._VersionAction))
        ):
            return text
        if not action.option_strings and action.nargs not in ("?", "*"):
            return text  # a required positional has no default
        return f"{text} (default: %(default)s)" if text else "default: %(default)s"


class _Aliased:
    """Mixin of an action with hidden old spellings (:func:`old_spelling`): using one prints a
    deprecation line, then acts as the new spelling does."""

    old_spellings: dict[str, str]

    def __call__(self, parser, namespace, values, option_string=None):
        if option_string in self.old_spellings:
            deprecated(parser.prog, option_string, self.old_spellings[option_string])
        super().__call__(parser, namespace, values, option_string)


def deprecated(prog: str, old: str, new: str) -> None:
    """The one deprecation line (stderr) of an old spelling."""
    print(f"{prog}: warning: {old} is deprecated, use {new}", file=sys.stderr)


def old_spelling(container, action: argparse.Action, *old: str) -> argparse.Action:
    """Keep the flags ``old`` working as hidden aliases of ``action`` (added to ``container``,
    the parser or group it was added to): the same action and dest, never in ``--help``, the
    usage or error messages; using one prints ``PROG: warning: OLD is deprecated, use NEW``
    (NEW: the action's long spelling) on stderr. Returns ``action``."""
    if not isinstance(action, _Aliased):
        action.__class__ = type(f"Aliased{type(action).__name__}", (_Aliased, type(action)), {})
        action.old_spellings = {}
    new = next((s for s in action.option_strings if s.startswith("--")), action.option_strings[0])
    for flag in old:
        if flag in container._option_string_actions:
            raise ValueError(f"{flag} is already an option of {container}")
        container._option_string_actions[flag] = action
        action.old_spellings[flag] = new
    return action


def hidden_aliases(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    """Old spelling → its action, of ``parser`` (not its subcommands)."""
    return {flag: a for a in parser._actions if isinstance(a, _Aliased) for flag in a.old_spellings}


_ROLE = re.compile(r":(?:mod|func|class|meth|data|attr|ref|doc):`~?([^`]+)`")


def plain(text: str) -> str:
    """``text`` (a docstring's reStructuredText) as plain ``--help`` text: no double
    backticks, ``:mod:`x``` → ``x``."""
    return _ROLE.sub(r"\1", text).replace("``", "")


def finish_parser(parser: argparse.ArgumentParser, prog_version: str) -> argparse.ArgumentParser:
    """``--version`` on ``parser``, :class:`DefaultsFormatter` on it and every subcommand."""
    parser.add_argument("--version", action="version", version=f"%(prog)s {prog_version}")
    todo = [parser]
    while todo:
        p = todo.pop()
        p.formatter_class = DefaultsFormatter
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                todo.extend(a.choices.values())
    return parser


def version() -> str:
    """The installed priorlib version (``0+unknown`` when run from a source tree without an
    install), as :func:`online.library.priorlib_version` records it in libraries."""
    try:
        from importlib.metadata import version as _v

        return _v("priorlib")
    except Exception:
        return "0+unknown"


def add_intrinsics(
    p, help: str = "camera intrinsics (default: Replica's 600 600 599.5 339.5)"
) -> None:
    """``--intrinsics FX FY CX CY`` (pixels), the same flag on every command that reads frames."""
    p.add_argument(
        "--intrinsics",
        type=float,
        nargs=4,
        default=None,
        metavar=("FX", "FY", "CX", "CY"),
        help=help,
    )


def intrinsics_arg(values):
    """The (3, 3) K of ``--intrinsics FX FY CX CY``; InputError (exit 2) when it is not a
    pinhole camera's (:func:`online.camera.K_from_intrinsics`)."""
    from online.camera import K_from_intrinsics
    from online.errors import InputError

    try:
        return K_from_intrinsics(*(float(v) for v in values))
    except ValueError as exc:
        raise InputError(None, str(exc)) from exc


def add_out(p, help: str, dest: str = "out", required: bool = True, type=None):
    """``-o OUT`` (``--out``), the one spelling of every command's output path; ``help`` says
    what OUT is. Returns the action (to add old spellings to: :func:`old_spelling`)."""
    from pathlib import Path

    return p.add_argument(
        "-o",
        "--out",
        dest=dest,
        type=type or Path,
        required=required,
        default=None,
        metavar="OUT",
        help=help,
    )


def add_objects(p, type, help: str, dest: str = "objects"):
    """``--object ID [ID ...]`` (repeatable too), the one spelling of "these objects": an id
    is ``obj_0004`` or its instance number ``4`` (``type``: how it is read). Returns the
    action."""
    return p.add_argument(
        "--object",
        dest=dest,
        action="extend",
        nargs="+",
        type=type,
        default=None,
        metavar="ID",
        help=f"{help}: obj_0004 or its instance number 4 (several, or the flag repeated)",
    )


def add_fit_backend(p, default=None, help: str = "hash-grid implementation", of: str = "config"):
    """``--fit-backend`` (the config's ``fit.backend``), the one spelling of the object
    model's hash-grid implementation: auto (cuda on a GPU, else the fast CPU path), torch,
    cpu, cuda. Returns the action."""
    from typing import get_args

    from online.model.config import Backend

    return p.add_argument(
        "--fit-backend",
        dest="fit_backend",
        choices=list(get_args(Backend)),
        default=default,
        help=help if default is not None else f"{help} (default: the {of}'s, else auto)",
    )


def add_device(p, of: str = "config"):
    """``--device`` (the config's ``fit.device``), its default said. Returns the action."""
    return p.add_argument(
        "--device",
        default=None,
        help=f"torch device: auto (cuda when there is one), cpu, cuda, cuda:1 (default: the "
        f"{of}'s, else auto)",
    )


def add_max_frames(p):
    """``--max-frames N``: read only the first N frames of a sequence (``--frames``, its old
    spelling, is kept hidden). Returns the action."""
    a = p.add_argument(
        "--max-frames",
        type=int,
        default=0,
        metavar="N",
        help="read only the first N frames (0 = all)",
    )
    return old_spelling(p, a, "--frames")
