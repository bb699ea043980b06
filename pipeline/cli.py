"""``priorlib``: the command line of the offline pipeline.

Every command is a module function ``register(subparsers)`` listed in
:data:`pipeline.engine.registry.COMMANDS` (the build commands in :mod:`pipeline.commands.build`);
``priorlib map`` is ``priorlib-map``. Exit codes: 0 success, 1 a stage failed on an object (see
the message), 2 bad input (the message names the file and the problem), 3 the work directory is
busy with another build, 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys

from online.cliformat import finish_parser, plain, version
from online.errors import BusyError, InputError, MissingExtraError
from online.o3dlog import open3d_to_log
from pipeline.engine import registry


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="priorlib",
        description=plain(__doc__.split("\n\n")[0]),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for spec in registry.COMMANDS:
        registry.load(spec)(sub)
    sub.add_parser(
        "map",
        help="map a sequence online: the same command as priorlib-map (priorlib map --help)",
        add_help=False,
    )

    return finish_parser(parser, version())


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["map"]:  # one tool: priorlib map == priorlib-map (online imports no pipeline)
        from online.mapping.cli import main as map_main

        return map_main(argv[1:], prog="priorlib map")
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with open3d_to_log():  # Open3D's warnings to the log, not into stdout's results
            return int(args.func(args) or 0)
    except InputError as exc:
        print(f"priorlib: error: {exc}", file=sys.stderr)
        return 2
    except MissingExtraError as exc:
        print(f"priorlib: error: {exc}", file=sys.stderr)
        return 2
    except BusyError as exc:
        print(f"priorlib: error: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print("priorlib: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:  # the disk filled up, or turned read-only, during the work
        from online.outcheck import disk_error_exit

        return disk_error_exit(exc, "priorlib")


if __name__ == "__main__":
    sys.exit(main())
