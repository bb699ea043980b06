"""Loading the clean stage's mesh: colours, normals, and clear errors on bad input."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from online.errors import InputError
from pipeline.render.mesh import DEFAULT_ALBEDO, load_mesh
from pipeline.render.testmeshes import sample_mesh_dir


def _write_ply(path, vertices, faces, colors=None, normals=None):
    m = trimesh.Trimesh(
        vertices, faces, vertex_colors=colors, vertex_normals=normals, process=False
    )
    m.export(path)
    return path


def test_ply_colours_and_normals_round_trip(tmp_path):
    src = trimesh.creation.icosphere(2)
    rgb = (np.arange(len(src.vertices) * 3).reshape(-1, 3) % 256).astype(np.uint8)
    normals = -np.asarray(src.vertex_normals)  # deliberately not what trimesh would compute
    p = _write_ply(tmp_path / "m.ply", src.vertices, src.faces, rgb, normals)
    m = load_mesh(p)
    assert np.allclose(m.colors, rgb / 255.0, atol=1e-6)
    assert np.allclose(m.normals, normals, atol=1e-6)
    assert np.array_equal(m.faces, src.faces)


def test_mesh_without_colours_is_grey_and_gets_face_normals(tmp_path):
    src = trimesh.creation.box()
    p = _write_ply(tmp_path / "box.ply", src.vertices, src.faces)
    m = load_mesh(p)
    assert np.allclose(m.colors, DEFAULT_ALBEDO)
    # outward normals of a box: each points away from the centre
    assert (np.einsum("ij,ij->i", m.normals, m.vertices) > 0).all()


def test_textured_obj_bakes_colours():
    m = load_mesh(sample_mesh_dir() / "bunny10k_textured.obj")
    assert m.colors.std(axis=0).min() > 0.02  # real texture colours, not a constant


def test_no_faces_is_an_input_error(tmp_path):
    p = tmp_path / "points.ply"
    trimesh.PointCloud(np.random.default_rng(0).normal(size=(10, 3))).export(p)
    with pytest.raises(InputError) as err:
        load_mesh(p)
    assert str(p) in str(err.value) and "faces" in str(err.value)


def test_nan_vertices_is_an_input_error(tmp_path):
    src = trimesh.creation.icosphere(1)
    v = np.array(src.vertices)
    v[3] = np.nan
    p = _write_ply(tmp_path / "nan.ply", v, src.faces)
    with pytest.raises(InputError, match="NaN") as err:
        load_mesh(p)
    assert err.value.path == p


def test_missing_and_corrupt_files(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_mesh(tmp_path / "nope.ply")
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99\nend_header\n\x00")
    with pytest.raises(InputError) as err:
        load_mesh(bad)
    assert str(bad) in str(err.value)
