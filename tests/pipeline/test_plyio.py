import numpy as np
import pytest
import trimesh

from online.errors import InputError
from pipeline.sources.plyio import read_ply, split_quads, write_replica_ply


def _quad_scene(tmp_path, id_dtype="i4"):
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0]], np.float32)
    c = np.arange(18, dtype=np.uint8).reshape(6, 3)
    q = np.array([[0, 1, 2, 3], [1, 4, 5, 2]])
    p = tmp_path / "m.ply"
    write_replica_ply(p, v, c, q, np.array([7, 9]), id_dtype=id_dtype)
    return p, v, c, q


@pytest.mark.parametrize("id_dtype", ["i4", "u2"])
def test_roundtrip_keeps_quads_and_object_id(tmp_path, id_dtype):
    p, v, c, q = _quad_scene(tmp_path, id_dtype)
    d = read_ply(p)
    np.testing.assert_array_equal(d.face_array, q)
    np.testing.assert_array_equal(d.face_props["object_id"], [7, 9])
    np.testing.assert_array_equal(np.stack([d.vertex[k] for k in "xyz"], 1), v)
    np.testing.assert_array_equal(d.vertex["red"], c[:, 0])


def test_split_quads_matches_trimesh_order(tmp_path):
    # trimesh (process=False) turns quad i into triangles i and i + F; so must we
    p, v, c, q = _quad_scene(tmp_path)
    m = trimesh.load(p, process=False)
    np.testing.assert_array_equal(split_quads(q), m.faces)


def test_truncated_file_names_problem(tmp_path):
    p, *_ = _quad_scene(tmp_path)
    raw = p.read_bytes()
    p.write_bytes(raw[:-7])
    with pytest.raises(InputError, match="truncated") as e:
        read_ply(p)
    assert str(p) in str(e.value)


def test_not_a_ply(tmp_path):
    p = tmp_path / "x.ply"
    p.write_bytes(b"hello world")
    with pytest.raises(InputError, match="not a PLY"):
        read_ply(p)


def test_ascii_and_mixed_faces(tmp_path):
    p = tmp_path / "a.ply"
    p.write_text(
        "ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\n"
        "property float z\nelement face 2\nproperty list uchar int vertex_indices\n"
        "property int object_id\nend_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n2 0 0\n"
        "4 0 1 2 3 5\n3 1 4 2 6\n"
    )
    d = read_ply(p)
    assert d.face_array is None and [len(f) for f in d.faces] == [4, 3]
    np.testing.assert_array_equal(d.face_props["object_id"], [5, 6])
