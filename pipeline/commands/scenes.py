"""``priorlib make-scene -o SCENE`` (a small Replica-format test scene with traps,
:mod:`pipeline.scenes.synthetic`) and ``priorlib make-sequence SCENE -o SEQ`` (an RGB-D
sequence of it, :mod:`pipeline.scenes.make_sequence`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from online.cliformat import add_out, deprecated, old_spelling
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
        deprecated("priorlib", "make-scene OUT", "make-scene -o OUT")
    args.out = args.out if args.out is not None else args.out_opt
    spec = SceneSpec(
        n_objects=args.num_objects, resolution=args.quads, seed=args.seed, traps=not args.no_traps
    )
    truth = write_scene(args.out, spec)
    print(json.dumps({k: v for k, v in truth.items() if k != "path"}, default=str))
    return 0


def register(sub) -> None:
    """``make-scene`` and ``make-sequence``."""
    p = sub.add_parser("make-scene", help="write a small Replica-format test scene (with traps)")
    add_out(p, "the scene folder to write", dest="out_opt", required=False)
    p.add_argument("out", type=Path, nargs="?", default=None, help=argparse.SUPPRESS)  # old: -o
    n = p.add_argument(
        "--num-objects", type=int, default=4, metavar="N", help="number of real objects"
    )
    old_spelling(p, n, "--objects")
    q = p.add_argument(
        "--quads", type=int, default=12, metavar="N", help="quads per side of each object's grid"
    )
    old_spelling(p, q, "--resolution")
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        metavar="N",
        help="random seed of the shapes, colours and places",
    )
    p.add_argument("--no-traps", action="store_true", help="no tiny/flat/stray/class-less traps")
    p.set_defaults(func=cmd_make_scene)
    p = sub.add_parser(
        "make-sequence",
        help="render a Replica-format scene into an RGB-D sequence (vMAP layout) for priorlib-map",
    )
    p.add_argument("scene", type=Path, metavar="SCENE", help="Replica-format scene folder")
    add_out(p, "the sequence folder to write")
    p.add_argument(
        "--frames", type=int, default=60, metavar="N", help="frames to write, on one circle"
    )
    p.add_argument(
        "--width", type=int, default=600, metavar="PX", help="image width (Replica's camera scaled)"
    )
    p.add_argument(
        "--elevation", type=float, default=30.0, metavar="DEG", help="camera elevation, degrees"
    )
    p.add_argument(
        "--azimuth",
        type=float,
        nargs=2,
        default=(0.0, 360.0),
        metavar=("START", "SPAN"),
        help="arc of the poses, degrees (default: 0 360)",
    )
    p.set_defaults(func=cmd_make_sequence)
