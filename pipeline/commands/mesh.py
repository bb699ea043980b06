"""``priorlib mesh SOURCE --object ID -o OUT.ply|.glb [--voxel 0.005 | --grid 64]``.

Extracts a coloured mesh (marching cubes, :func:`online.model.extract.extract_mesh`) from an
object model in the scene's world frame. SOURCE is a work directory (model at
``SOURCE/objects/<id>/fit/model.safetensors``) or a library file (through
``online.Library(path).load_model(id)`` once the index provides it).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from online.atomic import atomic_path
from online.cliformat import add_fit_backend, add_out, deprecated, old_spelling
from online.errors import InputError
from online.gltf import export_mesh
from online.ids import canonical_id
from online.model.store import load_model
from online.outfile import check_out_file
from pipeline.engine.workdir import WorkDir


def register(subparsers) -> None:
    """Add the ``mesh`` subcommand."""
    p = subparsers.add_parser(
        "mesh",
        help="extract a mesh from a fitted object model",
        description="Extract an object's coloured mesh (marching cubes) from its model in a\n"
        "work directory or a library file, in the scene's world frame.",
    )
    p.add_argument("source", type=Path, metavar="SOURCE", help="work directory or library file")
    p.add_argument(
        "object_pos", type=canonical_id, nargs="?", default=None, help=argparse.SUPPRESS
    )  # the old spelling: mesh SOURCE OBJECT
    p.add_argument(
        "--object",
        dest="object_id",
        type=canonical_id,
        default=None,
        metavar="ID",
        help="the object: obj_0042 or its instance number 42 (required)",
    )
    out = add_out(p, "the mesh file to write: OUT.ply or OUT.glb")
    old_spelling(p, out, "--output")
    p.add_argument(
        "--force",
        action="store_true",
        help="replace OUT even when it is not a mesh priorlib wrote (never an input)",
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--voxel",
        type=float,
        default=None,
        metavar="M",
        help="voxel size in metres (default: 0.005)",
    )
    g.add_argument(
        "--grid", type=int, default=None, metavar="N", help="grid points per axis (e.g. 64)"
    )
    p.add_argument("--no-color", action="store_true", help="skip vertex colours")
    p.add_argument("--keep-cavities", action="store_true", help="do not fill inner cavities")
    old_spelling(p, add_fit_backend(p, default="auto"), "--backend")
    p.set_defaults(func=run)


def _object_arg(args: argparse.Namespace) -> str:
    """The object of ``--object ID`` (or of the old ``mesh SOURCE ID``, with a deprecation
    line); InputError when it is given twice or not at all."""
    if args.object_pos is not None and args.object_id is not None:
        raise InputError(None, "mesh: give the object once, as --object ID")
    if args.object_pos is not None:
        deprecated("priorlib mesh", "SOURCE OBJECT", "SOURCE --object OBJECT")
        return args.object_pos
    if args.object_id is None:
        raise InputError(None, "mesh: name the object: --object ID (obj_0004 or 4)")
    return args.object_id


def load_source_model(source: Path, object_id: str, backend: str = "auto"):
    """The single-object model of ``object_id`` in a work directory or a library file."""

    if source.is_dir():
        path = WorkDir(source).fitted_model(object_id)
        if not path.is_file():
            raise InputError(path, f"no fitted model for object {object_id!r} (run `priorlib fit`)")
        return load_model(path, backend=backend)[0]
    if source.is_file():
        return _load_from_library(source, object_id, backend)
    raise InputError(source, "no such work directory or library file")


def _load_from_library(path: Path, object_id: str, backend: str):
    """Hook for library files: ``online.Library(path).load_model(id)`` (added by the index)."""
    try:
        from online import Library  # type: ignore[attr-defined]
    except ImportError as exc:
        raise InputError(path, "library files are not supported yet (no online.Library)") from exc
    lib = Library(path)
    try:
        return lib.load_model(object_id)
    except KeyError as exc:
        raise InputError(path, f"object {object_id!r} is not in the library") from exc


MAX_GRID_POINTS = 512**3
"""Most grid points a mesh is extracted on (512³ float32 occupancies: 0.5 GiB, and as much
again for the padded copy and the cavity fill)."""


def grid_points(lo, hi, voxel: float | None, grid: int | None) -> list[int]:
    """Points per axis of the extraction grid (``online.model.extract.grid_layout``'s
    voxel or grid mode) in Python integers: no overflow for any box."""
    if grid is not None:
        return [int(grid)] * 3
    out = []
    for a, b in zip(np.asarray(lo, np.float64), np.asarray(hi, np.float64)):
        q = (b - a) / voxel
        out.append(max(math.ceil(q - 1e-9) + 1, 2) if math.isfinite(q) and q < 1e15 else 10**15)
    return out


def check_grid(source: Path, object_id: str, lo, hi, voxel, grid) -> None:
    """InputError naming the object and the grid it would need when that grid has more than
    :data:`MAX_GRID_POINTS` points (issue 27: a huge box allocated gigabytes)."""
    n = grid_points(lo, hi, voxel, grid)
    if math.prod(n) > MAX_GRID_POINTS:
        size = " × ".join(f"{float(b - a):.3g}" for a, b in zip(lo, hi))
        how = f"a {voxel:g} m voxel" if grid is None else f"--grid {grid}"
        raise InputError(
            source,
            f"object {object_id!r}: its {size} m box at {how} needs a "
            f"{n[0]} × {n[1]} × {n[2]} grid ({math.prod(n):.3g} points, at most 512³): "
            "use a larger --voxel or a smaller --grid",
        )


def run(args: argparse.Namespace) -> int:
    from online.model.extract import extract_mesh

    args.object_id = _object_arg(args)
    out: Path = args.out
    suffix = out.suffix.lower()
    if suffix not in (".ply", ".glb"):
        raise InputError(out, "output must end in .ply or .glb")
    if args.voxel is not None and not (math.isfinite(args.voxel) and args.voxel > 0):
        raise InputError(None, f"--voxel must be > 0, got {args.voxel}")
    if args.grid is not None and not 2 <= args.grid <= 1024:
        raise InputError(None, f"--grid must be in 2..1024, got {args.grid}")
    src = args.source
    inputs = [src, WorkDir(src).fitted_model(args.object_id) if src.is_dir() else None]
    out = check_out_file(out, "mesh", inputs=inputs, force=args.force)
    model = load_source_model(args.source, args.object_id, args.fit_backend)
    voxel = args.voxel if args.voxel is not None else (None if args.grid else 0.005)
    check_grid(args.source, args.object_id, model.box_min, model.box_max, voxel, args.grid)
    mesh = extract_mesh(
        model,
        voxel=voxel,
        grid=args.grid,
        color=not args.no_color,
        fill_cavities=not args.keep_cavities,
        desc=f"mesh {args.object_id}",
    )
    if len(mesh.faces) == 0:
        raise InputError(args.source, f"object {args.object_id!r}: the model's surface is empty")
    with atomic_path(out) as tmp:
        export_mesh(mesh, tmp, file_type=suffix[1:])  # GLB: Y-up (online.gltf)
    print(f"{args.out}: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces")
    return 0
