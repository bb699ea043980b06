"""The report's section of a ``priorlib-map`` output: its run, the time per frame, and per
object its counts, priors, four turntable views of its mesh and, for an associated run, the
strip of the masks it took (the project's ray caster,
:func:`online.raycast.render_mesh`). ``report.json`` is read through the one checked reader
(:func:`pipeline.evaluation.mapdoc.read_map_report`: a damaged one is exit 2 naming it, as in
``priorlib evaluate``); every value from it is escaped (:mod:`pipeline.report.cells`)."""

from __future__ import annotations

import re
from pathlib import Path

from online.atomic import read_json
from online.ids import instance_number
from online.library import Library
from pipeline.evaluation.groundtruth import ground_truth, load_reconstructions
from pipeline.evaluation.mapdoc import read_map_report
from pipeline.report.cells import e as _e
from pipeline.report.cells import num
from pipeline.report.cells import table as _table
from pipeline.report.plots import file_data_uri, img, line_plot, png_data_uri
from pipeline.report.priors import prior_mesh
from pipeline.report.rerunlink import rerun_links
from pipeline.report.turntable import turntable
from pipeline.report.viewer import viewer_row


def map_section(path: Path, size: int = 160, faces: int = 0) -> str:
    """The section of a ``priorlib-map`` output; with ``faces`` > 0 a row of 3D views per
    object (:func:`object_viewers`)."""

    rep = read_map_report(path / "report.json")
    meshes = load_reconstructions(path)
    t = rep.get("timing", {})
    out = [
        f'<section class="map"><h2>Map {_e(path)}</h2>',
        f"<p>method {_e(rep.get('method'))}, {_e(rep.get('frames_used'))} frames of "
        f"{_e(rep.get('sequence'))}; mapping {num(t.get('map_seconds', float('nan')), '.1f')} s "
        f"({num(t.get('seconds_per_frame', float('nan')), '.3f')} s per frame), meshing "
        f"{num(t.get('mesh_seconds', float('nan')), '.1f')} s.</p>",
        rerun_links(path),
    ]
    fs = t.get("frame_seconds") or []
    if fs:
        svg = line_plot({"s": (list(range(len(fs))), fs)}, "frame (of those used)", "seconds")
        out.append(f"<figure>{svg}<figcaption>time per frame</figcaption></figure>")
    else:
        out.append('<p class="note">report.json has no per-frame times</p>')
    rows = []
    objs = dict(rep.get("objects", {}))
    if "background" in rep:
        objs["background"] = rep["background"]
    for k, o in objs.items():
        tries = o.get("prior") or []
        acc = [p for p in tries if p.get("accepted")]
        prior = (
            (
                f"{len(tries)} tried, {len(acc)} accepted"
                + (f" ({_e(acc[0].get('match'))})" if acc else "")
            )
            if tries
            else "-"
        )
        key = "background" if k == "background" else instance_number(k)
        mesh = meshes.get(key)
        pic = (
            img(png_data_uri(turntable(mesh, size)), f"{k} turntable", "turn")
            if mesh is not None and len(mesh.faces)
            else f'<span class="bad">no mesh{": " + _e(o["mesh_error"]) if o.get("mesh_error") else ""}</span>'
        )
        rows.append(
            [
                _e(k),
                str(len(o.get("frames", []))),
                str(len(o.get("keyframes", []))),
                _e(o.get("restarts", 0)),
                prior,
                _e(o.get("faces", "-")),
                pic,
            ]
        )
    if not rows:
        out.append('<p class="bad">no object was mapped</p>')
    else:
        out.append(
            _table(
                [
                    "object",
                    "frames",
                    "keyframes",
                    "restarts",
                    "priors",
                    "faces",
                    "mesh (turntable)",
                ],
                rows,
            )
        )
    out.append(mask_strips(path, rep))
    if faces > 0 and rows:
        out.append(object_viewers(path, rep, objs, meshes, faces))
    out.append("</section>")
    return "\n".join(out)


def mask_strips(path: Path, rep: dict) -> str:
    """Per object of an associated run (``--associate`` / ``--segment``) the strip of the
    masks it took over the run (``association/obj_<id>.png``, online/mapping/maskstrip.py);
    "" for another run."""
    strips = (rep.get("association") or {}).get("strips")
    if not isinstance(strips, dict) or not strips:
        return ""
    out = ["<h3>Masks each object took (association)</h3>"]
    for name, s in strips.items():
        rel = s.get("file") if isinstance(s, dict) else None
        f = path / str(rel)
        if not (isinstance(rel, str) and re.fullmatch(r"association/obj_\d+\.png", rel)):
            continue  # only the files the mapper writes, inside the map's folder
        if not f.is_file():
            out.append(f'<p class="bad">{_e(name)}: {_e(rel)} is missing</p>')
            continue
        frames = s.get("frames") or []
        out.append(
            f"<figure>{img(file_data_uri(f), f'{name} masks', 'strip')}<figcaption>{_e(name)}: "
            f"frames {_e(', '.join(map(str, frames)))}</figcaption></figure>"
        )
    return "\n".join(out)


_GT: dict = {}


def _ground_truth(path: Path) -> tuple[dict, str]:
    """``({instance id: mesh}, "")`` of the scene ``path/eval/metrics.json`` was scored on
    (:func:`pipeline.evaluation.groundtruth.ground_truth`, cleaned as the whole and seen
    protocols score), or ``({}, why not)``."""
    doc = path / "eval" / "metrics.json"
    if not doc.is_file():
        return {}, "no ground truth: not evaluated (priorlib evaluate writes eval/)"
    scene = read_json(doc, what="metrics.json").get("scene_path")
    if not scene or not Path(scene).exists():
        return {}, f"no ground truth: the scene {_e(scene)} named in {_e(doc)} is not there"
    key = str(Path(scene).resolve())
    if key not in _GT:
        _GT.clear()  # one scene's objects at a time
        _GT[key] = ground_truth(Path(scene))[0]
    return _GT[key], ""


def _prior(rep: dict, oid: str | None):
    """The mesh of library object ``oid`` of the run's library (None when not there)."""
    lib = (rep.get("run") or {}).get("library")
    if not oid or not lib or not Path(lib).is_file():
        return None
    with Library(Path(lib)) as L:
        return prior_mesh(L, oid) if oid in L else None


def object_viewers(path: Path, rep: dict, objs: dict, meshes: dict, faces: int) -> str:
    """Per object (the background left out) the accepted prior (when one was), the mapped mesh
    and the ground truth (when the run was evaluated) in 3D, side by side."""
    gt, why = _ground_truth(path)
    out = ["<h3>Objects in 3D</h3>"]
    if why:
        out.append(f'<p class="note">{why}</p>')
    for k, o in objs.items():
        if k == "background":
            continue
        key = instance_number(k)
        acc = [p for p in o.get("prior") or [] if p.get("accepted")]
        items = []
        if acc:
            oid = acc[0].get("match")
            items.append((f"prior {oid}", _prior(rep, oid)))
        items.append(("map", meshes.get(key)))
        if not why:
            items.append(("ground truth", gt.get(key)))
        out.append(f'<div class="card"><h4>{_e(k)}</h4>{viewer_row(items, faces, k)}</div>')
    return "\n".join(out)
