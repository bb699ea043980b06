"""Clean stage on Replica-format scenes, including one written by another tool (plyfile)."""

import json

import numpy as np
import pytest
import trimesh

from pipeline.engine.stage import Dropped
from pipeline.scenes.synthetic import WALL, make_bin, make_box, make_vase, quad_grid
from pipeline.stages.clean import CleanConfig, clean_arrays, orient_one_side


def _write_with_plyfile(path, parts):
    """Replica's format written by plyfile: vertices x y z + uchar rgb, quads + int object_id."""
    from plyfile import PlyData, PlyElement

    verts, quads, oids, off = [], [], [], 0
    for iid, v, q in parts:
        verts.append(v)
        quads.append(q + off)
        oids.append(np.full(len(q), iid))
        off += len(v)
    V = np.concatenate(verts)
    vert = np.empty(
        len(V),
        [("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")],
    )
    vert["x"], vert["y"], vert["z"] = V.T
    vert["red"], vert["green"], vert["blue"] = 120, 80, 40
    Q = np.concatenate(quads)
    face = np.empty(len(Q), [("vertex_indices", "i4", (4,)), ("object_id", "i4")])
    face["vertex_indices"], face["object_id"] = Q, np.concatenate(oids)
    path.parent.mkdir(parents=True)
    PlyData(
        [PlyElement.describe(vert, "vertex"), PlyElement.describe(face, "face")],
        text=False,
        byte_order="<",
    ).write(str(path))


@pytest.fixture
def foreign_scene(tmp_path):
    g = np.linspace(-2, 2, 9)
    a, b = np.meshgrid(g, g, indexing="ij")
    floor = quad_grid(np.stack([b, a, np.zeros_like(a)], -1))
    vase = make_vase(10, 0.4)
    box = make_box(8, (0.4, 0.3, 0.3))
    stray = quad_grid(
        np.stack(
            np.meshgrid(np.linspace(0, 0.05, 3), np.linspace(0, 0.05, 3)) + [np.full((3, 3), 2.0)],
            -1,
        )
    )
    box_v = np.concatenate([box[0] + [1, 0, 0], stray[0] + [1, 0, 0]])
    box_q = np.concatenate([box[1], stray[1] + len(box[0])])
    tiny = quad_grid(
        np.stack(
            np.meshgrid(np.linspace(0, 0.02, 3), np.linspace(0, 0.02, 3)) + [np.full((3, 3), 0.5)],
            -1,
        )
    )
    ga, gb = np.meshgrid(np.linspace(0, 0.06, 9), np.linspace(0, 0.04, 9), indexing="ij")
    tag = quad_grid(np.stack([ga, gb, np.full_like(ga, 0.3)], -1))
    bin_ = make_bin(10, 0.3)
    parts = [
        (1, *floor),
        (2, vase[0] + [-1, 0, 0], vase[1]),
        (3, box_v, box_q),
        (4, *tiny),
        (5, tag[0] + [0, 1, 0], tag[1]),
        (6, bin_[0] + [0, -1, 0], bin_[1]),
    ]
    scene = tmp_path / "foreign"
    _write_with_plyfile(scene / "habitat" / "mesh_semantic.ply", parts)
    info = {
        "classes": [{"id": 40, "name": "floor"}, {"id": 91, "name": "vase"}],
        "objects": [
            {"id": 1, "class_id": 40, "class_name": "floor"},
            {"id": 2, "class_id": 91, "class_name": "vase"},
            {"id": 3, "class_id": 11, "class_name": "box"},
            {"id": 4, "class_id": 3, "class_name": "book"},
            {"id": 5, "class_id": 77, "class_name": "tag"},
            {"id": 6, "class_id": 7, "class_name": "bin"},
        ],
        "id_to_label": [-1, 40, 91, 11, 3, 77, 7],
    }
    (scene / "habitat" / "info_semantic.json").write_text(json.dumps(info))
    return scene


def test_clean_foreign_scene_keeps_exactly_real_objects(foreign_scene, tmp_path, cli):
    wd = tmp_path / "wd"
    r = cli("clean", foreign_scene, "-o", wd, "--workers", "1")
    assert r.returncode == 0, r.stderr
    rep = json.loads((wd / "reports" / "clean_report.json").read_text())
    rows = {x["id"]: x for x in rep["instances"]}
    assert {k for k, x in rows.items() if x["kept"]} == {"obj_0002", "obj_0003", "obj_0006"}
    assert rows["obj_0001"]["reason"].startswith("background")
    assert rows["obj_0004"]["reason"].startswith("tiny")
    assert rows["obj_0005"]["reason"].startswith("flat")
    # the stray far faces of the box are gone: nothing left near z = 2
    box = trimesh.load(wd / "objects" / "obj_0003" / "clean" / "mesh.ply", process=False)
    assert box.vertices[:, 2].max() < 0.35
    assert rows["obj_0003"]["outlier_faces_removed"] == 8  # 4 stray quads = 8 triangles
    assert "instances: 3 of 6 kept" in r.stderr  # the printed table


def test_clean_mesh_has_outward_normals_and_colours(replica_scene, tmp_path, cli):
    scene, truth = replica_scene
    wd = tmp_path / "wd"
    assert cli("clean", scene, "-o", wd, "--quiet").returncode == 0
    vase_id = next(i for i, n in truth["objects"].items() if n == "vase")
    m = trimesh.load(wd / "objects" / f"obj_{vase_id:04d}" / "clean" / "mesh.ply", process=False)
    axis = m.vertices[:, :2] - m.vertices[:, :2].mean(0)
    radial = np.einsum("ij,ij->i", axis, m.vertex_normals[:, :2])
    # its wall (WALL thick): the outer surface's normals point out, the inner's into the
    # hollow — out of the wall's material on both, as in the source
    r, z = np.linalg.norm(axis, axis=1), np.round(m.vertices[:, 2], 4)
    r_max = {h: r[z == h].max() for h in np.unique(z)}
    outer = r > np.array([r_max[h] for h in z]) - WALL / 2
    side = np.abs(m.vertex_normals[:, 2]) < 0.9  # not the rim
    assert (radial[outer & side] > 0).mean() > 0.95 and (radial[~outer & side] < 0).mean() > 0.95
    assert m.visual.vertex_colors[:, :3].std() > 1  # colours kept


def test_inconsistent_winding_made_consistent_keeping_majority():
    m = trimesh.creation.icosphere(3)
    faces = m.faces.copy()
    flip = np.arange(len(faces)) % 9 == 0  # ~11 % of the faces flipped
    faces[flip] = faces[flip][:, ::-1]
    bad = trimesh.Trimesh(m.vertices, faces, process=False)
    orient_one_side(bad)
    outward = np.einsum("ij,ij->i", bad.face_normals, bad.triangles_center)
    assert (outward > 0).all()


def test_degenerate_and_duplicate_faces_removed():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [2, 2, 0]], float)
    grid = trimesh.creation.icosphere(2)
    f = np.array([[0, 1, 2], [0, 1, 2], [1, 3, 2], [0, 0, 1], [0, 1, 4]])
    vv = np.concatenate([v, grid.vertices + [0.5, 0.5, 0.5]])
    ff = np.concatenate([f, grid.faces + len(v)])
    c = np.full((len(vv), 3), 100, np.uint8)
    mesh, rep = clean_arrays(vv, ff, c, CleanConfig(outlier_distance=2.0))
    assert rep["bad_faces_removed"] >= 2  # the duplicate and the zero-area face
    keys = {tuple(sorted(x)) for x in mesh.faces}
    assert len(keys) == len(mesh.faces)


def test_tiny_dropped_before_work():
    v = np.random.default_rng(0).random((20, 3))
    with pytest.raises(Dropped, match="tiny"):
        clean_arrays(v, np.array([[0, 1, 2]]), np.zeros((20, 3), np.uint8), CleanConfig())


def _sphere_folder(root, name, centre, radius):
    m = trimesh.creation.icosphere(3, radius=radius)
    v = m.vertices.astype(np.float64) + np.asarray(centre, np.float64)
    root.mkdir(parents=True, exist_ok=True)
    path = root / f"{name}.ply"  # a double-precision PLY, as geo-referenced exports are
    n, f = len(v), m.faces
    head = (
        f"ply\nformat ascii 1.0\nelement vertex {n}\nproperty double x\nproperty double y\n"
        f"property double z\nelement face {len(f)}\nproperty list uchar int vertex_indices\n"
        "end_header\n"
    )
    body = "\n".join(" ".join(repr(float(x)) for x in row) for row in v)
    faces = "\n".join("3 " + " ".join(map(str, row)) for row in f)
    path.write_text(head + body + "\n" + faces + "\n")
    return v, m.faces


def test_far_coordinates_keep_float64_precision(tmp_path, cli):
    """A sphere at UTM-like coordinates (451234.56, 5412345.67) came out quantized to 0.5 m
    steps (float32); a 20 cm sphere at x = 3e7 (float32 steps of 2 m) was dropped as "flat".
    Both are kept, recentred on their box centre with an exact T_world_canonical: the cleaned
    mesh mapped to the world lies within 1e-6 m of the source vertices."""
    src = tmp_path / "geo"
    cases = {"utm": ((451234.56, 5412345.67, 12.5), 0.5), "far": ((3e7, 0.0, 0.0), 0.1)}
    truth = {k: _sphere_folder(src, k, c, r) for k, (c, r) in cases.items()}
    wd = tmp_path / "work"
    r = cli("clean", src, "-o", wd, "--quiet")
    assert r.returncode == 0, r.stderr
    for k, (_c, rad) in cases.items():
        d = wd / "objects" / k / "clean"
        done = json.loads((d / "done.json").read_text())
        assert done["status"] == "ok", done
        meta = json.loads((d / "meta.json").read_text())
        T = np.asarray(meta["T_world_canonical"])
        v_src, _ = truth[k]
        centre = (v_src.min(0) + v_src.max(0)) / 2
        assert np.array_equal(T[:3, 3], centre) and np.array_equal(T[:3, :3], np.eye(3))
        m = trimesh.load(d / "mesh.ply", process=False)
        world = np.asarray(m.vertices, np.float64) + T[:3, 3]
        # pymeshlab keeps the vertex order of a clean mesh: compare one to one
        assert world.shape == v_src.shape
        assert np.abs(world - v_src).max() < 1e-6
        ext = np.asarray(meta["pca_extents"])
        assert np.allclose(ext, 2 * rad, rtol=0.02), ext  # a sphere, not flat
    from pipeline.stages.index import world_box

    box = np.array([[-1.0, -2.0, -3.0], [1.0, 2.0, 3.0]])
    T = np.eye(4)
    T[:3, 3] = [3e7, 5.0, 0.5]
    np.testing.assert_array_equal(world_box(box, T), [[3e7 - 1, 3.0, -2.5], [3e7 + 1, 7.0, 3.5]])
    R = np.eye(4)
    R[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # 90° about z: x ↔ y extents swap
    np.testing.assert_array_equal(world_box(box, R), [[-2.0, -1.0, -3.0], [2.0, 1.0, 3.0]])
