"""Interactive 3D views on the report page: ``<model-viewer>`` elements with their GLB inlined.

The page inlines the module script of ``@google/model-viewer`` (vendored by
``scripts/vendor_js.sh``, which ``make setup`` runs) and each mesh as a ``data:model/gltf-binary``
URI, so it opens with no network. The script is looked for at:

1. ``$PRIORLIB_MODEL_VIEWER`` (the path of ``model-viewer.min.js``), else
2. ``<python prefix>/share/priorlib/js/model-viewer/model-viewer.min.js`` (``sys.prefix``: the
   virtual environment priorlib runs in; where ``make setup`` puts it).

Without it the page keeps its static images, shows no 3D views and says why in one line (on the
page and on stderr). Meshes are decimated for the viewer (quadric decimation, Open3D, vertex
colours kept) to at most ``--viewer-faces`` faces each and written Y-up (:mod:`online.gltf`).
"""

from __future__ import annotations

import base64
import os
import sys
from pathlib import Path

import numpy as np

from pipeline.report.cells import e

ENV = "PRIORLIB_MODEL_VIEWER"
"""The environment variable naming ``model-viewer.min.js``."""

DEFAULT_FACES = 5000
"""Faces per mesh in a viewer unless ``--viewer-faces`` says otherwise."""

MAX_FACES = 20000
"""The most faces ``--viewer-faces`` allows (a mesh of 20k faces is ~0.5 MB of base64)."""


def script_path() -> Path:
    """Where the model-viewer script is looked for first (the module docstring's order)."""
    env = os.environ.get(ENV)
    if env:
        return Path(env)
    return Path(sys.prefix) / "share" / "priorlib" / "js" / "model-viewer" / "model-viewer.min.js"


def load_script() -> tuple[str | None, str]:
    """``(the script's text, "")`` or ``(None, why not)`` in one line."""
    path = script_path()
    if not path.is_file():
        if os.environ.get(ENV):
            fix = f"${ENV} names {path}, which is not a file"
        else:
            fix = (
                f"looked for {path}; `bash scripts/vendor_js.sh {path.parents[1]}` from the "
                "repository installs it"
            )
        return None, f"no interactive 3D views: @google/model-viewer is not installed ({fix})"
    text = path.read_text(encoding="utf-8")
    if "</script" in text.lower():  # it could not be inlined safely
        return None, f"no interactive 3D views: {path} contains '</script' and cannot be inlined"
    return text, ""


def script_tag(text: str) -> str:
    """The inlined module script (once per page)."""
    return f'<script type="module" id="model-viewer-js">{text}</script>'


def decimate(mesh, max_faces: int):
    """``mesh`` with at most ``max_faces`` faces (Open3D quadric decimation, vertex colours
    kept); the mesh itself when it already has no more."""
    if len(mesh.faces) <= max_faces:
        return mesh
    import open3d as o3d
    import trimesh

    m = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(np.asarray(mesh.vertices, np.float64)),
        o3d.utility.Vector3iVector(np.asarray(mesh.faces, np.int32)),
    )
    m.vertex_colors = o3d.utility.Vector3dVector(_colors(mesh).astype(np.float64))
    s = m.simplify_quadric_decimation(target_number_of_triangles=int(max_faces))
    col = np.clip(np.round(np.asarray(s.vertex_colors) * 255), 0, 255).astype(np.uint8)
    out = trimesh.Trimesh(np.asarray(s.vertices), np.asarray(s.triangles), process=False)
    out.visual.vertex_colors = np.concatenate([col, np.full((len(col), 1), 255, np.uint8)], 1)
    return out


def _colors(mesh) -> np.ndarray:
    """(V, 3) float colours in [0, 1] (grey without vertex colours)."""
    vis = mesh.visual if mesh.visual.kind != "texture" else mesh.visual.to_color()
    vc = getattr(vis, "vertex_colors", None)
    if vc is None or len(vc) != len(mesh.vertices):
        return np.full((len(mesh.vertices), 3), 0.7, np.float32)
    return np.asarray(vc, np.float32)[:, :3] / 255.0


def _linear_colors(mesh):
    """A copy of ``mesh`` with its vertex colours from sRGB to linear: glTF's ``COLOR_0`` is
    linear, so sRGB values would show washed out."""
    import trimesh

    c = _colors(mesh).astype(np.float64)
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    out = trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.faces), process=False)
    rgb = np.clip(np.round(lin * 255), 0, 255).astype(np.uint8)
    out.visual.vertex_colors = np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], 1)
    return out


def glb_data_uri(mesh, max_faces: int = DEFAULT_FACES) -> tuple[str, int, int]:
    """``(data URI, faces, bytes of the GLB)`` of ``mesh`` (scene frame, Z-up) decimated to
    ``max_faces``, Y-up as glTF wants, non-metallic (:func:`online.gltf.glb_bytes`)."""
    from online.gltf import glb_bytes

    m = _linear_colors(decimate(mesh, max_faces))
    data = glb_bytes(m, matte=True)
    uri = "data:model/gltf-binary;base64," + base64.b64encode(data).decode("ascii")
    return uri, len(m.faces), len(data)


def viewer(mesh, label: str, max_faces: int = DEFAULT_FACES, name: str = "") -> str:
    """A ``<figure>`` with one ``<model-viewer>`` of ``mesh`` (drag to turn, scroll to zoom),
    captioned with ``label``, its faces and its size on the page; its ``alt`` is ``name label
    3D view``."""
    uri, faces, size = glb_data_uri(mesh, max_faces)
    of = f" of {len(mesh.faces):,}" if faces < len(mesh.faces) else ""
    alt = e(f"{name} {label}".strip())
    return (
        f'<figure class="mv"><model-viewer src="{uri}" alt="{alt} 3D view" '
        'camera-controls camera-orbit="-30deg 65deg auto" interaction-prompt="none" '
        f'shadow-intensity="0" exposure="1.0"></model-viewer><figcaption>{e(label)}: '
        f"{faces:,}{of} faces, {size / 1024:.0f} KiB</figcaption></figure>"
    )


def viewer_row(
    items: list[tuple[str, object]], max_faces: int = DEFAULT_FACES, name: str = ""
) -> str:
    """Viewers side by side, one per ``(label, mesh)`` of object ``name``; a mesh that is None
    or empty is a placeholder saying so."""
    figs = []
    for label, mesh in items:
        if mesh is None or len(mesh.faces) == 0:
            figs.append(f'<figure class="mv none"><p class="note">no {e(label)} mesh</p></figure>')
        else:
            figs.append(viewer(mesh, label, max_faces, name))
    return f'<div class="viewers">{"".join(figs)}</div>'
