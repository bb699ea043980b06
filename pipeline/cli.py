"""``priorlib``: the command line of the offline pipeline.

    priorlib clean SRC -o WORKDIR             ingest + clean (one report per scene)
    priorlib <stage> WORKDIR [--object ID]    run the pipeline up to <stage>
    priorlib build SRC -o LIBRARY             every stage, the library at the end
    priorlib status WORKDIR [--json]          which objects are at which stage, what is stale

Exit codes: 0 success, 1 a stage failed on an object (see the message), 2 bad input (the
message names the file and the problem), 3 the work directory is busy with another build.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from online.errors import BusyError, InputError, MissingExtraError
from online.ids import canonical_id
from pipeline.engine import registry


def _common(p: argparse.ArgumentParser, src: bool) -> None:
    if src:
        p.add_argument("src", type=Path, help="Replica scene folder, folder of mesh files, or a "
                       "recorded sequence folder (vMAP Replica layout or ScanNet export)")  # fmt: skip
        g = p.add_argument_group("sequence source (as priorlib-map reads it)")
        g.add_argument("--layout", choices=["auto", "replica", "scannet"], default=None,
                       help="sequence layout (auto: a sequence when traj_w_c.txt or "
                       "intrinsic/intrinsic_depth.txt exists)")  # fmt: skip
        g.add_argument("--intrinsics", type=float, nargs=4, default=None,
                       metavar=("FX", "FY", "CX", "CY"), help="camera intrinsics (default: "
                       "camera.json, else Replica's 600 600 599.5 339.5)")  # fmt: skip
        g.add_argument("--erode", type=int, default=None, metavar="PX",
                       help="drop object depths within PX pixels of another id (0 = off)")  # fmt: skip
        g.add_argument("--ignore", type=int, nargs="*", default=None, metavar="ID",
                       help="instance ids that are not objects (default: 0)")  # fmt: skip
    p.add_argument("--workflow", type=Path, default=None,
                   help="workflow YAML, or a shipped one by name: demo, paper, slurm")  # fmt: skip
    p.add_argument("--object", action="append", dest="objects", metavar="ID", type=canonical_id,
                   help="only this object: obj_0004 or its instance number 4 (repeatable)")  # fmt: skip
    p.add_argument("--executor", choices=["local", "dask"], default=None)
    p.add_argument("--scheduler", default=None, help="dask scheduler address (tcp://host:8786)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (0 = one per core)")
    p.add_argument("--quiet", action="store_true", help="no progress bars or tables")


def _add_stage_args(p: argparse.ArgumentParser, names) -> None:
    seen = set()
    for n in names:
        st = registry.stage(n)
        if hasattr(st, "add_cli_args") and type(st).__name__ not in seen:
            seen.add(type(st).__name__)
            st.add_cli_args(p)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="priorlib", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    per = list(registry.PER_OBJECT_STAGES)
    p = sub.add_parser("clean", help="ingest a source and clean every object")
    _common(p, src=True)
    p.add_argument("-o", "--out", dest="workdir", type=Path, required=True, help="work directory")
    _add_stage_args(p, ["clean"])
    p.set_defaults(func=cmd_stage, stage="clean")
    for name in per[1:] + list(registry.GLOBAL_STAGES):
        p = sub.add_parser(
            name, help=f"run the pipeline up to the {name} stage on a work directory"
        )
        p.add_argument("workdir", type=Path)
        _common(p, src=False)
        if name in registry.GLOBAL_STAGES:
            p.add_argument(
                "-o", "--out", dest="library", type=Path, default=None, help="library file"
            )
        _add_stage_args(p, [name])
        p.set_defaults(func=cmd_stage, stage=name)
    p = sub.add_parser("build", help="run every stage and write the library")
    _common(p, src=True)
    p.add_argument(
        "-o", "--out", dest="library", type=Path, required=True, help="library file (.h5)"
    )
    p.add_argument(
        "--workdir", type=Path, default=None, help="work directory (default: LIBRARY.work)"
    )
    _add_stage_args(p, per + list(registry.GLOBAL_STAGES))
    p.set_defaults(func=cmd_build)
    p = sub.add_parser("status", help="which objects are at which stage, what is stale and why")
    p.add_argument("workdir", type=Path)
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=cmd_status)
    p = sub.add_parser("make-scene", help="write a small Replica-format test scene (with traps)")
    p.add_argument("-o", "--out", dest="out_opt", type=Path, default=None, help="scene folder")
    p.add_argument("out", type=Path, nargs="?", default=None,
                   help="scene folder (deprecated: use -o)")  # fmt: skip
    p.add_argument("--objects", type=int, default=4, help="number of real objects")
    p.add_argument("--resolution", type=int, default=12, help="quads per side of each grid")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-traps", action="store_true", help="no tiny/flat/stray/class-less traps")
    p.set_defaults(func=cmd_make_scene)
    p = sub.add_parser(
        "make-sequence",
        help="render a Replica-format scene into an RGB-D sequence (vMAP layout) for priorlib-map",
    )
    p.add_argument("scene", type=Path, help="Replica-format scene folder")
    p.add_argument("-o", "--out", type=Path, required=True, help="sequence folder")
    p.add_argument("--frames", type=int, default=60, help="frames on one circle")
    p.add_argument("--width", type=int, default=600, help="image width (Replica's camera scaled)")
    p.add_argument("--elevation", type=float, default=30.0, help="camera elevation, degrees")
    p.add_argument("--azimuth", type=float, nargs=2, default=(0.0, 360.0),
                   metavar=("START", "SPAN"), help="arc of the poses, degrees (default 0 360)")  # fmt: skip
    p.set_defaults(func=cmd_make_sequence)
    for spec in registry.EXTRA_COMMANDS:
        registry.load(spec)(sub)
    sub.add_parser("map", help="map a sequence online: the same command as priorlib-map "
                   "(priorlib map --help)", add_help=False)  # fmt: skip
    from online.cliformat import finish_parser, version

    return finish_parser(parser, version())


def _workflow(args, workdir: Path | None):
    from online.configs import replace
    from pipeline.engine.workflow import load_workflow

    saved = workdir / "workflow.yaml" if workdir is not None else None
    if args.workflow is None and saved is not None and saved.is_file():
        wf = load_workflow(saved)
    else:
        wf = load_workflow(args.workflow)
    try:  # the configs check their values (ValueError) as a workflow file's are
        wf.execution = replace(wf.execution, executor=args.executor, scheduler=args.scheduler,
                               workers=args.workers)  # fmt: skip
        if hasattr(args, "layout"):  # commands that take a source
            ign = None if args.ignore is None else sorted({0, *args.ignore})
            seq = replace(wf.ingest.sequence, layout=args.layout, erode=args.erode,
                          intrinsics=args.intrinsics, ignore_ids=ign)  # fmt: skip
            wf.ingest = replace(wf.ingest, sequence=seq)
        for name, cfg in wf.stages.items():
            st = registry.stage(name)
            if hasattr(st, "cli_overrides"):
                wf.stages[name] = replace(cfg, **st.cli_overrides(args))
    except ValueError as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(None, f"bad option value: {exc}") from exc
    return wf


def _check_outputs(workdir: Path, library: Path | None) -> None:
    """The work directory and the library can be written, with room: before any work."""
    from online.outcheck import check_writable

    check_writable(workdir, inside=True)
    if library is not None:
        check_writable(library)


def _finish(result) -> int:
    failed = result.failed
    for e in failed:
        print(f"priorlib: error: {e['object']} ({e['stage']}): {e['message'].splitlines()[0]}",
              file=sys.stderr)  # fmt: skip
    if not failed:
        return 0
    return 2 if all(e.get("error") == "input" for e in failed) else 1


def cmd_stage(args) -> int:
    from pipeline.engine.build import recorded_source, run

    if args.stage == "clean":
        src, workdir = args.src, args.workdir
    else:
        workdir = args.workdir
        src = recorded_source(workdir)
    wf = _workflow(args, workdir)
    lib = getattr(args, "library", None)
    _check_outputs(workdir, lib)
    result = run(src, workdir, wf, upto=args.stage, only=args.objects, library=lib,
                 progress=not args.quiet)  # fmt: skip
    return _finish(result)


def cmd_build(args) -> int:
    from pipeline.engine.build import run

    lib = Path(args.library)
    if lib.is_dir():
        raise InputError(lib, "is a folder: -o names the library file (LIB.h5)")
    workdir = args.workdir or lib.with_name(lib.name + ".work")
    wf = _workflow(args, workdir)
    _check_outputs(workdir, lib)
    result = run(args.src, workdir, wf, upto=None, only=args.objects, library=lib,
                 progress=not args.quiet)  # fmt: skip
    code = _finish(result)
    if code == 0 and result.library:
        _say_skipped_embeddings(Path(workdir))
        if not args.quiet:
            print(f"library: {result.library}", file=sys.stderr)
    return code


def _say_skipped_embeddings(workdir: Path) -> None:
    """One warning line when the library was built without embeddings, with the reason."""
    from online.atomic import read_cached_json

    summary = (read_cached_json(workdir / "index" / "done.json") or {}).get("summary") or {}
    if summary.get("embeddings") is False and summary.get("objects"):
        why = summary.get("no_embeddings_reason") or "no CLIP weights"
        print(f"priorlib: warning: embed skipped (no weights), the library has no embeddings "
              f"(retrieval refused): {why}", file=sys.stderr)  # fmt: skip


def cmd_status(args) -> int:
    from pipeline.engine.status import print_status, status

    if not (Path(args.workdir) / "ingest" / "manifest.json").is_file():
        raise InputError(args.workdir, "not a priorlib work directory (no ingest/manifest.json)")
    doc = status(Path(args.workdir))
    if args.json:
        print(json.dumps(doc, indent=1, default=str))
    else:
        print_status(doc)
    return 0


def cmd_make_sequence(args) -> int:
    from pipeline.scenes.make_sequence import SequenceSpec, make_sequence

    spec = SequenceSpec(frames=args.frames, width=args.width, elevation=args.elevation,
                        azimuth_start=args.azimuth[0], azimuth_span=args.azimuth[1])  # fmt: skip
    summary = make_sequence(args.scene, args.out, spec)
    print(json.dumps(summary))
    return 0


def cmd_make_scene(args) -> int:
    from pipeline.scenes.synthetic import SceneSpec, write_scene

    if (args.out is None) == (args.out_opt is None):
        raise InputError(None, "make-scene: give the scene folder once, as -o OUT")
    if args.out is not None:
        print("priorlib: warning: make-scene OUT is deprecated, use make-scene -o OUT",
              file=sys.stderr)  # fmt: skip
    args.out = args.out if args.out is not None else args.out_opt
    spec = SceneSpec(n_objects=args.objects, resolution=args.resolution, seed=args.seed,
                     traps=not args.no_traps)  # fmt: skip
    truth = write_scene(args.out, spec)
    print(json.dumps({k: v for k, v in truth.items() if k != "path"}, default=str))
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["map"]:  # one tool: priorlib map == priorlib-map (online imports no pipeline)
        from online.mapcmd import main as map_main

        return map_main(argv[1:], prog="priorlib map")
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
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
