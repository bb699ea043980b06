"""The report's section of a ``priorlib-map`` output: its run, the time per frame, and per
object its counts, priors and four turntable views of its mesh (the project's ray caster,
:func:`online.raycast.render_mesh`). ``report.json`` is read through the one checked reader
(:func:`pipeline.evaluation.mapdoc.read_map_report`: a damaged one is exit 2 naming it, as in
``priorlib evaluate``); every value from it is escaped (:mod:`pipeline.report.cells`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from online.camera import intrinsics_from_fov, look_at
from online.ids import instance_number
from online.raycast import render_mesh
from pipeline.evaluation.groundtruth import load_reconstructions
from pipeline.evaluation.mapdoc import read_map_report
from pipeline.report.cells import e as _e
from pipeline.report.cells import num
from pipeline.report.cells import table as _table
from pipeline.report.plots import img, line_plot, png_data_uri
from pipeline.report.rerunlink import rerun_links

TURNTABLE_AZIMUTHS = (-90.0, 0.0, 90.0, 180.0)
"""Degrees around the scene's up axis (+z) of the turntable cameras; −90° looks from −y."""


def map_section(path: Path, size: int = 160) -> str:
    """The section of a ``priorlib-map`` output."""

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
    out.append("</section>")
    return "\n".join(out)


def turntable(mesh, size: int = 160, elevation: float = 30.0) -> np.ndarray:
    """(size, 4·size, 3) uint8: the mesh from :data:`TURNTABLE_AZIMUTHS` around its box centre,
    ``elevation`` degrees above the horizon, the bounding sphere filling the view; shaded by
    ``0.35 + 0.65 |n · d|`` (n the face normal of the hit, d the ray direction)."""

    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    col = _vertex_colors(mesh)
    lo, hi = mesh.bounds
    c, rad = (lo + hi) / 2, max(float(np.linalg.norm(hi - lo)) / 2, 1e-3)
    K = intrinsics_from_fov(size, size, 50.0)
    el = np.radians(elevation)
    dist = rad / np.sin(np.radians(25.0))
    poses = np.stack(
        [
            look_at(
                c + dist * np.array([np.cos(el) * np.cos(a), np.cos(el) * np.sin(a), np.sin(el)]), c
            )
            for a in np.radians(TURNTABLE_AZIMUTHS)
        ]
    )
    views = render_mesh(v, f, col, K, poses)
    tiles = []
    for i in range(len(poses)):
        shade = _depth_shading(views.depth[i], K)
        im = views.color_float(i) * shade[..., None]
        tiles.append(np.where(views.mask[i][..., None], im, 0.93))
    return np.clip(np.round(np.concatenate(tiles, 1) * 255), 0, 255).astype(np.uint8)


def _depth_shading(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W) ``0.35 + 0.65 |n · d|`` of the normals of the back-projected depth."""
    H, W = depth.shape
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(depth)], -1)
    p = d * depth[..., None]
    n = np.cross(np.gradient(p, axis=1), np.gradient(p, axis=0))
    n /= np.linalg.norm(n, axis=-1, keepdims=True) + 1e-12
    dn = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return 0.35 + 0.65 * np.abs((n * dn).sum(-1))


def _vertex_colors(mesh) -> np.ndarray:
    vis = mesh.visual if mesh.visual.kind != "texture" else mesh.visual.to_color()
    vc = getattr(vis, "vertex_colors", None)
    if vc is None or len(vc) != len(mesh.vertices):
        return np.full((len(mesh.vertices), 3), 0.7, np.float32)
    return np.asarray(vc, np.float32)[:, :3] / 255.0
