"""glTF/GLB files are Y-up; priorlib's scene frame is Z-up (Replica: gravity −Z).

glTF 2.0 fixes +Y as up and +Z as the front of an asset, so a mesh written in the scene frame
lies on its side in every glTF viewer. GLB files that priorlib writes are therefore rotated on
the way out and back on the way in:

    p_gltf = R @ p_scene,   R = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]   (−90° about x)

so scene +Z (up) becomes glTF +Y, scene +Y becomes glTF −Z, x stays. The rotation is applied to
the vertices (and normals) themselves, not left in a node transform, so viewers and libraries
that ignore the scene graph see the same Y-up mesh. PLY files stay in the scene frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

SCENE_TO_GLTF = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
"""(4, 4) rigid transform of scene-frame (Z-up) points into glTF's Y-up frame."""

GLTF_TO_SCENE = SCENE_TO_GLTF.T.copy()
"""(4, 4) inverse of :data:`SCENE_TO_GLTF` (a rotation: its transpose)."""


MATTE = {"name": "matte", "pbrMetallicRoughness": {"metallicFactor": 0.0, "roughnessFactor": 0.8}}
"""A non-metallic material: without one a glTF viewer uses the default material, which is
fully metallic and shows vertex colours dark."""


def glb_bytes(mesh, matte: bool = False) -> bytes:
    """A trimesh in the scene frame as GLB bytes, Y-up (vertices rotated by R), its
    ``asset.generator`` priorlib's (:mod:`online.outfile`: the mark of priorlib's own files);
    with ``matte``, primitives without a material get :data:`MATTE`."""
    from online.outfile import mark_glb_tree

    def post(tree: dict) -> None:
        mark_glb_tree(tree)
        if matte:
            prims = [p for m in tree.get("meshes", []) for p in m.get("primitives", [])]
            if any("material" not in p for p in prims):
                mats = tree.setdefault("materials", [])
                mats.append(dict(MATTE))
                for p in prims:
                    p.setdefault("material", len(mats) - 1)

    m = mesh.copy()
    m.apply_transform(SCENE_TO_GLTF)
    return m.export(file_type="glb", tree_postprocessor=post)


def export_mesh(mesh, path: str | Path, file_type: str | None = None) -> None:
    """Write ``mesh`` (scene frame) to ``path``: ``.glb`` rotated to Y-up, anything else
    (``.ply``) as it is. ``file_type`` overrides the suffix (for temporary paths). GLB and PLY
    files carry priorlib's mark (:mod:`online.outfile`), which ``priorlib mesh -o`` looks for
    before it replaces a file."""
    from online.outfile import mark_ply

    kind = (file_type or Path(path).suffix.lstrip(".")).lower()
    if kind == "glb":
        Path(path).write_bytes(glb_bytes(mesh))
    elif kind == "ply":
        Path(path).write_bytes(mark_ply(mesh.export(file_type="ply")))
    else:
        mesh.export(path, file_type=kind)


def load_mesh(path: str | Path):
    """A mesh file as one trimesh in the scene frame: a ``.glb``/``.gltf`` is read with its node
    transforms applied (glTF, Y-up) and rotated back to Z-up; other formats as they are."""
    import trimesh

    mesh = trimesh.load(path, force="mesh", process=False)
    if Path(path).suffix.lower() in (".glb", ".gltf"):
        mesh.apply_transform(GLTF_TO_SCENE)
    return mesh
