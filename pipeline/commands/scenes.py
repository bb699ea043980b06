"""``priorlib make-scene -o SCENE`` (a small Replica-format test scene with traps,
:mod:`pipeline.scenes.synthetic`) and ``priorlib make-sequence SCENE -o SEQ`` (an RGB-D
sequence of it, :mod:`pipeline.scenes.make_sequence`)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from online.errors import InputError
from pipeline.scenes.make_sequence import SequenceSpec, make_sequence
from pipeline.scenes.synthetic import SceneSpec, write_scene


def cmd_make_sequence(args) -> int:

    spec = SequenceSpec(
        frames=args.frames,
        width=args.width,
        elevation=args.elevation,
        azimuth_start=args.azimuth[0],
        azimuth_span=args.azimuth[1],
    )
    summary = make_sequence(args.scene, args.out, spec)
    print(json.dumps(summary))
    return 0


def cmd_make_scene(args) -> int:

    if (args.out is None) == (args.out_opt is None):
        raise InputError(None, "make-scene: give the scene folder once, as -o OUT")
    if args.out is not None:
        print(
            "priorlib: warning: make-scene OUT is deprecated, use make-scene -o OUT",
            file=sys.stderr,
        )
    args.out = args.out if args.out is not None else args.out_opt
    spec = SceneSpec(
        n_objects=args.objects, resolution=args.resolution, seed=args.seed, traps=not args.no_traps
    )
    truth = write_scene(args.out, spec)
    print(json.dumps({k: v for k, v in truth.items() if k != "path"}, default=str))
    return 0


def register(sub) -> None:
    """``make-scene`` and ``make-sequence``."""
    p = sub.add_parser("make-scene", help="write a small Replica-format test scene (with traps)")
    p.add_argument("-o", "--out", dest="out_opt", type=Path, default=None, help="scene folder")
    p.add_argument(
        "out", type=Path, nargs="?", default=None, help="scene folder (deprecated: use -o)"
    )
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
    p.add_argument(
        "--azimuth",
        type=float,
        nargs=2,
        default=(0.0, 360.0),
        metavar=("START", "SPAN"),
        help="arc of the poses, degrees (default 0 360)",
    )
    p.set_defaults(func=cmd_make_sequence)
