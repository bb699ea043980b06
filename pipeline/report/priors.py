"""The learned prior itself on the report page: its mesh, rendered beside the source mesh.

A library object's prior is its fitted model; its mesh is extracted as ``priorlib mesh`` does
(:func:`online.model.extract.extract_mesh`: marching cubes at level 0.5, vertex colours from the
appearance head) at 5 mm but at most :data:`PRIOR_SIDE` points per axis, so that a page of many
objects stays quick. Both the prior's mesh and the cleaned source mesh (the work directory's
``clean/mesh.ply``, when there) are ray-cast from the same four turntable cameras
(:func:`pipeline.report.turntable.turntable`, framed on the source's box), so the two pictures
compare pixel for pixel.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.report.cells import e
from pipeline.report.plots import img, png_data_uri
from pipeline.report.turntable import turntable
from pipeline.report.viewer import viewer_row

PRIOR_VOXEL = 0.005
"""Extraction voxel of the prior's mesh, metres (``priorlib mesh``'s default)."""

PRIOR_SIDE = 96
"""The most grid points per axis of the prior's mesh extraction."""

_CACHE: dict = {}


def prior_mesh(lib, oid: str):
    """The prior's mesh (trimesh, scene frame; empty when the field has no surface), extracted
    once per library file and object."""
    key = (str(Path(lib.path).resolve()), oid)
    if key not in _CACHE:
        from online.model.extract import extract_mesh

        model = lib.load_model(oid)
        _CACHE[key] = extract_mesh(model, voxel=PRIOR_VOXEL, max_side=PRIOR_SIDE)
        if len(_CACHE) > 64:  # a long page: keep memory bounded
            _CACHE.pop(next(iter(_CACHE)))
    return _CACHE[key]


def source_mesh(work: Path | None, oid: str):
    """The cleaned source mesh of the work directory (None without one)."""
    if work is None:
        return None
    from pipeline.engine.workdir import WorkDir

    path = WorkDir(work).stage(oid, "clean") / "mesh.ply"
    if not path.is_file():
        return None
    import trimesh

    return trimesh.load(path, force="mesh", process=False)


def prior_figures(lib, oid: str, work: Path | None, size: int, faces: int) -> tuple[str, str]:
    """``(figures, one-line summary)``: the prior's and the source's turntable renders (same
    cameras) and, with ``faces`` > 0, their interactive views."""
    prior = prior_mesh(lib, oid)
    src = source_mesh(work, oid)
    if len(prior.faces) == 0:
        return "", '<span class="bad">the prior has no surface (occupancy never crosses 0.5)</span>'
    frame = (src if src is not None and len(src.faces) else prior).bounds
    rows = [("prior (learned field)", prior)]
    if src is not None and len(src.faces):
        rows.append(("source mesh (cleaned)", src))
    figs = []
    for label, mesh in rows:
        what = "prior render" if label.startswith("prior") else "source render"
        figs.append(
            f"<figure>{img(png_data_uri(turntable(mesh, size, bounds=frame)), f'{oid} {what}', 'turn')}"
            f"<figcaption>{e(label)}, four sides (same cameras)</figcaption></figure>"
        )
    row = '<div class="figs">' + "".join(figs) + "</div>"
    if faces > 0:
        items = [("prior", prior)] + ([("source", src)] if len(rows) > 1 else [])
        row += viewer_row(items, faces, oid)
    summary = (
        f"{len(prior.vertices):,} vertices, {len(prior.faces):,} faces (marching cubes, "
        f"{PRIOR_VOXEL * 1000:g} mm, at most {PRIOR_SIDE} points per side)"
    )
    return row, summary
