"""What the benchmarks share: the machine record and the result writer of every results JSON,
and the trimesh ellipsoid that the GPU check and the scale run both take as ground truth."""

from __future__ import annotations

import json
import os
import platform
import sys
from pathlib import Path

import numpy as np


def _torch_version() -> str | None:
    """torch's version without importing it when it is not loaded yet (None: not installed)."""
    mod = sys.modules.get("torch")
    if mod is not None:
        return getattr(mod, "__version__", None)
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("torch")
    except PackageNotFoundError:
        return None


def machine() -> dict:
    """The machine a result was measured on: platform, CPU count, Python and torch versions, the
    1-, 5- and 15-minute load averages when the record is made."""
    return {
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "python": sys.version,
        "torch": _torch_version(),
        "load": list(os.getloadavg()),
    }


def write_result(path: str | Path, doc: dict, *, args=None, default=None) -> None:
    """Write the result ``doc`` to ``path`` as indented JSON, atomically (a reader sees the old
    file or the new one), its folder created. First comes a ``"machine"`` record
    (:func:`machine`) unless ``doc`` has one, then, given the parsed command line ``args``, an
    ``"args"`` record (every option as a string). ``default`` as in :func:`json.dumps`."""
    from online.atomic import write_text

    head = {"machine": doc["machine"] if "machine" in doc else machine()}
    if args is not None:
        head["args"] = {k: str(v) for k, v in vars(args).items()}
    write_text(path, json.dumps({**head, **doc}, indent=1, default=default))


def ellipsoid_mesh(center, radii):
    """A fine trimesh ellipsoid (icosphere of 5 subdivisions, scaled): the ground truth."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=5)
    return trimesh.Trimesh(m.vertices * np.asarray(radii) + np.asarray(center), m.faces)


def mesh_pieces(meshes: Path) -> dict[str, int]:
    """Connected pieces of each ``obj_*.ply`` in the folder ``meshes`` (a map's
    ``meshes/``), by object stem, in name order."""
    import trimesh

    return {
        f.stem: len(trimesh.load(f, process=False).split(only_watertight=False))
        for f in sorted(Path(meshes).glob("obj_*.ply"))
    }
