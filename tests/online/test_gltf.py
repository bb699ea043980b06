"""GLB files are written Y-up (glTF 2.0) and read back into the Z-up scene frame."""

from __future__ import annotations

import json
import struct

import numpy as np
import trimesh

from online.gltf import export_mesh, load_mesh


def _glb_positions(path) -> tuple[list[dict], np.ndarray]:
    """(nodes, POSITION array) parsed from the GLB container by hand (no trimesh)."""
    b = path.read_bytes()
    assert b[:4] == b"glTF" and struct.unpack("<I", b[4:8])[0] == 2
    n_json = struct.unpack("<I", b[12:16])[0]
    doc = json.loads(b[20 : 20 + n_json])
    binary = b[20 + n_json + 8 :]
    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    view = doc["bufferViews"][acc["bufferView"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    pos = np.frombuffer(binary, np.float32, acc["count"] * 3, start).reshape(-1, 3)
    return doc["nodes"], pos


def test_glb_is_y_up_and_reads_back_in_the_scene_frame(tmp_path):
    # a scene-frame triangle: a point on the floor at +x, one 2 m up (+z), one at +y
    v = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 2.0], [0.0, 3.0, 0.0]])
    mesh = trimesh.Trimesh(v, [[0, 1, 2]], process=False)
    mesh.visual.vertex_colors = [[255, 0, 0, 255], [0, 255, 0, 255], [0, 0, 255, 255]]
    export_mesh(mesh, tmp_path / "m.glb")
    export_mesh(mesh, tmp_path / "m.ply")
    nodes, pos = _glb_positions(tmp_path / "m.glb")
    # no node transform is left for a viewer to apply or ignore: the vertices are Y-up
    assert all("matrix" not in n and "rotation" not in n for n in nodes)
    # by hand: glTF (x, y, z) = scene (x, z, -y)
    np.testing.assert_allclose(pos, [[1, 0, 0], [0, 2, 0], [0, 0, -3]], atol=1e-6)
    back = load_mesh(tmp_path / "m.glb")
    np.testing.assert_allclose(back.vertices, v, atol=1e-6)
    np.testing.assert_array_equal(
        back.visual.vertex_colors[:, :3], [[255, 0, 0], [0, 255, 0], [0, 0, 255]]
    )
    ply = load_mesh(tmp_path / "m.ply")  # PLY stays in the scene frame
    np.testing.assert_allclose(ply.vertices, v, atol=1e-6)
    np.testing.assert_allclose(mesh.vertices, v)  # the caller's mesh is not rotated in place
