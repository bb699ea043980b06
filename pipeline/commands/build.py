"""The build commands: ``priorlib clean SRC -o WORKDIR``, ``priorlib <stage> WORKDIR``,
``priorlib build SRC -o LIBRARY`` and ``priorlib status WORKDIR``.

Exit codes: 0 success, 1 a stage failed on an object (see the message), 2 bad input (the
message names the file and the problem), 3 the work directory is busy with another build.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from online.atomic import check_name_length
from online.cliformat import add_intrinsics, add_objects, add_out
from online.configs import replace
from online.errors import InputError
from online.ids import canonical_id
from online.mapping.cliargs import add_association_args, add_recording_args
from online.outcheck import check_writable
from online.outfile import check_out_file
from online.sequences import LAYOUTS
from pipeline.engine import registry
from pipeline.engine.build import recorded_source, run
from pipeline.engine.dag import read_done
from pipeline.engine.status import print_status, status
from pipeline.engine.workdir import WorkDir
from pipeline.engine.workflow import load_workflow


def _common(p: argparse.ArgumentParser, src: bool) -> None:
    if src:
        p.add_argument(
            "src",
            type=Path,
            metavar="SRC",
            help="Replica scene folder, folder of mesh files, or a recorded sequence (vMAP "
            "Replica layout, ScanNet export, TUM RGB-D folder, ROS bag: docs/recordings.md)",
        )
        g = p.add_argument_group("sequence source (as priorlib-map reads it)")
        g.add_argument(
            "--layout",
            choices=["auto", *LAYOUTS],
            default=None,
            help="sequence layout (auto: the one the folder's files show: vMAP Replica's "
            "traj_w_c.txt, a ScanNet export's intrinsic/intrinsic_depth.txt, ...)",
        )
        add_intrinsics(
            g, "camera intrinsics (default: camera.json, else Replica's 600 600 599.5 339.5)"
        )
        g.add_argument(
            "--erode",
            type=int,
            default=None,
            metavar="PX",
            help="drop object depths within PX pixels of another id (0 = off)",
        )
        g.add_argument(
            "--ignore",
            type=int,
            nargs="*",
            default=None,
            metavar="ID",
            help="instance ids that are not objects (default: 0)",
        )
        add_recording_args(p)
        add_association_args(g)
    p.add_argument(
        "--workflow",
        type=Path,
        default=None,
        help="workflow YAML, or a shipped one by name: demo, paper, slurm",
    )
    add_objects(p, canonical_id, "only these objects")
    p.add_argument(
        "--executor",
        choices=["local", "dask"],
        default=None,
        help="where the per-object work runs: local processes or a dask cluster "
        "(default: the workflow's, else local)",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="dask scheduler address (tcp://host:8786)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="worker processes (0 = one per core; default: the workflow's)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars or tables")


def _add_stage_args(p: argparse.ArgumentParser, names) -> None:
    seen = set()
    for n in names:
        st = registry.stage(n)
        if hasattr(st, "add_cli_args") and type(st).__name__ not in seen:
            seen.add(type(st).__name__)
            st.add_cli_args(p)


def _workflow(args, workdir: Path | None):

    saved = WorkDir(workdir).workflow if workdir is not None else None
    if args.workflow is None and saved is not None and saved.is_file():
        wf = load_workflow(saved)
    else:
        wf = load_workflow(args.workflow)
    try:  # the configs check their values (ValueError) as a workflow file's are
        wf.execution = replace(
            wf.execution, executor=args.executor, scheduler=args.scheduler, workers=args.workers
        )
        if hasattr(args, "layout"):  # commands that take a source
            ign = None if args.ignore is None else sorted({0, *args.ignore})
            seq = replace(
                wf.ingest.sequence,
                layout=args.layout,
                erode=args.erode,
                intrinsics=args.intrinsics,
                ignore_ids=ign,
                associate=getattr(args, "associate", False) or None,
                segment=getattr(args, "segment", None),
            )
            seq = replace(seq, recording=_recording(args, seq.recording))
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


def _recording(args, rec):
    """The workflow's recording options with the flags given over them (paths absolute: the
    stages may run elsewhere)."""
    from online.sequences.recording import RecordingOptions

    def path(p):
        return None if p is None else str(Path(p).resolve())

    flags = {
        "masks": path(args.masks),
        "poses": path(args.poses),
        "odometry": args.odometry or None,
        "max_dt": None if args.max_dt == RecordingOptions.max_dt else args.max_dt,
        "depth_scale": args.depth_scale,
        "rgb_topic": args.rgb_topic,
        "depth_topic": args.depth_topic,
        "info_topic": args.info_topic,
        "pose_topic": args.pose_topic,
        "world_frame": args.world_frame,
    }
    return replace(rec, **flags)


def _check_outputs(workdir: Path, library: Path | None, args=None, src=None) -> None:
    """The work directory and the library can be written, with room, and the library path
    holds nothing but an earlier priorlib library (``--force`` overrules; never the source):
    before any work."""

    if library is not None:
        check_out_file(library, "library", inputs=[src], force=getattr(args, "force", False))
    check_writable(workdir, inside=True)
    if library is not None:
        check_writable(library)


def _finish(result) -> int:
    failed = result.failed
    for e in failed:
        print(
            f"priorlib: error: {e['object']} ({e['stage']}): {e['message'].splitlines()[0]}",
            file=sys.stderr,
        )
    if not failed:
        return 0
    return 2 if all(e.get("error") == "input" for e in failed) else 1


def cmd_stage(args) -> int:

    check_name_length(args.workdir)  # before anything looks inside it
    if args.stage == "clean":
        src, workdir = args.src, args.workdir
    else:
        workdir = args.workdir
        src = recorded_source(workdir)
    wf = _workflow(args, workdir)
    lib = getattr(args, "library", None)
    check = lib
    if check is None and args.stage in registry.GLOBAL_STAGES:
        check = WorkDir(workdir).default_library
    _check_outputs(workdir, check, args, src)
    result = run(
        src, workdir, wf, upto=args.stage, only=args.objects, library=lib, progress=not args.quiet
    )
    return _finish(result)


def cmd_build(args) -> int:

    lib = Path(args.library)
    if lib.is_dir():
        raise InputError(lib, "is a folder: -o names the library file (LIB.h5)")
    workdir = args.workdir or WorkDir.for_library(lib).root
    check_name_length(lib)
    check_name_length(workdir)  # LIB.h5.work: 5 bytes longer than the library's name
    wf = _workflow(args, workdir)
    _check_outputs(workdir, lib, args, args.src)
    result = run(
        args.src, workdir, wf, upto=None, only=args.objects, library=lib, progress=not args.quiet
    )
    code = _finish(result)
    if code == 0 and result.library:
        _say_skipped_embeddings(Path(workdir), result.library)
        if not args.quiet:
            print(f"library: {result.library}", file=sys.stderr)
    return code


def _say_skipped_embeddings(workdir: Path, library) -> None:
    """One warning line when the library was built without embeddings, with the reason."""

    from pipeline.clipnotes import warn_no_embeddings

    summary = (read_done(WorkDir(workdir).global_stage("index")) or {}).get("summary") or {}
    if summary.get("embeddings") is False and summary.get("objects"):
        warn_no_embeddings(library, summary.get("no_embeddings_reason"))


def cmd_status(args) -> int:

    check_name_length(args.workdir)
    if not WorkDir(args.workdir).is_built():
        raise InputError(args.workdir, WorkDir(args.workdir).not_one())
    doc = status(Path(args.workdir))
    if args.json:
        print(json.dumps(doc, indent=1, default=str))
    else:
        print_status(doc)
    return 0


def _add_force(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--force",
        action="store_true",
        help="replace the library file even when it is not a priorlib library (never the source)",
    )


def register(sub) -> None:
    """``clean``, one command per stage, ``build`` and ``status``."""
    per = list(registry.PER_OBJECT_STAGES)
    p = sub.add_parser("clean", help="ingest a source and clean every object")
    _common(p, src=True)
    add_out(p, "the work directory to write", dest="workdir")
    _add_stage_args(p, ["clean"])
    p.set_defaults(func=cmd_stage, stage="clean")
    for name in per[1:] + list(registry.GLOBAL_STAGES):
        p = sub.add_parser(
            name, help=f"run the pipeline up to the {name} stage on a work directory"
        )
        p.add_argument("workdir", type=Path, metavar="WORKDIR", help="work directory")
        _common(p, src=False)
        if name in registry.GLOBAL_STAGES:
            add_out(
                p,
                "the library file to write (default: WORKDIR/library.h5)",
                dest="library",
                required=False,
            )
            _add_force(p)
        _add_stage_args(p, [name])
        p.set_defaults(func=cmd_stage, stage=name)
    p = sub.add_parser("build", help="run every stage and write the library")
    _common(p, src=True)
    add_out(p, "the library file to write (.h5)", dest="library")
    p.add_argument("--workdir", type=Path, default=None, help="work directory (default: OUT.work)")
    _add_force(p)
    _add_stage_args(p, per + list(registry.GLOBAL_STAGES))
    p.set_defaults(func=cmd_build)
    p = sub.add_parser("status", help="which objects are at which stage, what is stale and why")
    p.add_argument("workdir", type=Path, metavar="WORKDIR", help="work directory (LIB.h5.work)")
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=cmd_status)
