import json

import numpy as np
import pytest
import trimesh

from online.errors import InputError
from pipeline.sources.ingest import IngestConfig, ingest, load_raw


def test_replica_split_matches_vmap_face_order(replica_scene, tmp_path):
    scene, truth = replica_scene
    objs = ingest(scene, tmp_path / "wd", IngestConfig())
    # vMAP's way: trimesh (process=False) + per-face object_id duplicated for both halves
    m = trimesh.load(scene / "habitat" / "mesh_semantic.ply", process=False)
    from pipeline.sources.plyio import read_ply

    oid = read_ply(scene / "habitat" / "mesh_semantic.ply").face_props["object_id"]
    oid2 = np.concatenate([oid, oid])
    for o in objs:
        if not o.keep:
            continue
        raw = load_raw(o.path)
        ref = m.faces[oid2 == o.info.instance_id]
        np.testing.assert_allclose(raw["vertices"][raw["faces"]], m.vertices[ref], atol=1e-6)


def test_replica_background_and_classless_not_kept(replica_scene, tmp_path):
    scene, truth = replica_scene
    objs = {o.info.instance_id: o for o in ingest(scene, tmp_path / "wd", IngestConfig())}
    for iid in truth["background"]:
        assert not objs[iid].keep and objs[iid].reason.startswith("background")
    for iid in truth["no_class"]:
        assert not objs[iid].keep and "no class" in objs[iid].reason
    for iid, name in truth["objects"].items():
        assert objs[iid].keep and objs[iid].info.class_name == name


def test_background_classes_configurable(replica_scene, tmp_path):
    scene, truth = replica_scene
    cfg = IngestConfig(background_class_ids=[], background_class_names=["wall"])
    objs = {o.info.instance_id: o for o in ingest(scene, tmp_path / "wd", cfg)}
    floor, wall = truth["background"]
    assert objs[floor].keep and not objs[wall].keep


def test_folder_of_meshes_with_texture_and_classes(tmp_path, sample_meshes):
    src = tmp_path / "meshes"
    src.mkdir()
    bunny = trimesh.load(sample_meshes / "bunny.obj", process=False)
    bunny.visual.vertex_colors = np.tile([200, 30, 30, 255], (len(bunny.vertices), 1))
    bunny.export(src / "bunny.ply")
    trimesh.creation.box((0.2, 0.3, 0.1)).export(src / "crate.glb")
    trimesh.creation.icosphere(2).export(src / "ball.off")
    textured = sample_meshes / "bunny10k_textured.obj"
    if textured.exists():
        for f in sample_meshes.glob("bunny10k_textured*"):
            (src / f.name).write_bytes(f.read_bytes())
        for f in sample_meshes.glob("*.png"):
            (src / f.name).write_bytes(f.read_bytes())
    (src / "classes.json").write_text(json.dumps({"bunny": "rabbit"}))
    objs = {o.info.id: o for o in ingest(src, tmp_path / "wd", IngestConfig())}
    assert {"bunny", "crate", "ball"} <= set(objs)
    assert objs["bunny"].info.class_name == "rabbit" and objs["crate"].info.class_name == "unknown"
    raw = load_raw(objs["bunny"].path)
    assert (raw["colors"] == [200, 30, 30]).all()
    if "bunny10k_textured" in objs:  # texture sampled to vertex colours: not the grey fallback
        c = load_raw(objs["bunny10k_textured"].path)["colors"]
        assert c.std() > 5 and not (c == 178).all()


def test_unchanged_source_is_not_reread(replica_scene, tmp_path):
    scene, _ = replica_scene
    wd = tmp_path / "wd"
    a = ingest(scene, wd, IngestConfig())
    mtimes = {o.path: (wd / "ingest" / f"{o.info.id}.npz").stat().st_mtime_ns for o in a if o.keep}
    b = ingest(scene, wd, IngestConfig())
    assert [o.digest for o in a] == [o.digest for o in b]
    for o in b:
        if o.keep:
            assert (wd / "ingest" / f"{o.info.id}.npz").stat().st_mtime_ns == mtimes[o.path]


def test_corrupt_mesh_in_folder_names_file(tmp_path):
    src = tmp_path / "m"
    src.mkdir()
    trimesh.creation.box().export(src / "ok.ply")
    (src / "broken.glb").write_bytes(b"glTF\x02\x00\x00\x00garbage")
    with pytest.raises(InputError) as e:
        ingest(src, tmp_path / "wd", IngestConfig())
    assert "broken.glb" in str(e.value)
    assert not (tmp_path / "wd" / "ingest").exists()


@pytest.mark.parametrize(
    "break_it, message",
    [
        (lambda d: d["objects"][0].pop("id"), r"objects\[0\] is not .*KeyError"),
        (lambda d: d.__setitem__("objects", "abc"), "has no 'objects' list"),
        (lambda d: d.__setitem__("objects", [1, 2]), r"objects\[0\] is not .*not an object"),
        (lambda d: d["objects"][1].__setitem__("id", "abc"), r"objects\[1\] is not .*ValueError"),
        (lambda d: d["objects"][0].__setitem__("class_id", "x"), r"objects\[0\] is not"),
        (lambda d: d.__setitem__("id_to_label", "abc"), "'id_to_label' is not a list"),
    ],
)
def test_malformed_info_semantic_names_the_file(replica_scene, tmp_path, break_it, message):
    """A well-formed JSON of the wrong shape is an InputError naming info_semantic.json, and
    the work directory gets no ingest output."""
    import shutil

    src, _ = replica_scene
    bad = tmp_path / "bad"
    shutil.copytree(src, bad)
    info = bad / "habitat" / "info_semantic.json"
    doc = json.loads(info.read_text())
    break_it(doc)
    info.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=message) as e:
        ingest(bad, tmp_path / "wd", IngestConfig())
    assert e.value.path == info
    assert not (tmp_path / "wd" / "ingest").exists()


def test_bad_ply_header_count_names_the_file(replica_scene, tmp_path):
    import shutil

    src, _ = replica_scene
    bad = tmp_path / "bad"
    shutil.copytree(src, bad)
    ply = bad / "habitat" / "mesh_semantic.ply"
    raw = ply.read_bytes()
    for count, msg in ((b"abc", "bad PLY header line 'element vertex abc"), (b"-", "negative")):
        ply.write_bytes(raw.replace(b"element vertex ", b"element vertex " + count, 1))
        with pytest.raises(InputError, match=msg) as e:
            ingest(bad, tmp_path / "wd", IngestConfig())
        assert e.value.path == ply


def test_non_integer_object_ids_name_the_file(tmp_path):
    """A float object_id of 3.5 (or NaN) was truncated or dropped silently."""
    from pipeline.sources.plyio import write_replica_ply

    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    src = tmp_path / "s"
    (src / "habitat").mkdir(parents=True)
    (src / "habitat" / "info_semantic.json").write_text(
        json.dumps(
            {
                "objects": [{"id": 3, "class_id": 1, "class_name": "box"}],
                "id_to_label": [0, 0, 0, 1],
            }
        )
    )
    write_replica_ply(
        src / "habitat" / "mesh_semantic.ply",
        v,
        np.zeros((4, 3), np.uint8),
        np.array([[0, 1, 2, 3]]),
        np.array([3.5]),
        id_dtype="f4",
    )
    with pytest.raises(InputError, match="'object_id' holds non-integer values") as e:
        ingest(src, tmp_path / "wd", IngestConfig())
    assert e.value.path.name == "mesh_semantic.ply"


def test_gltf_meshes_are_read_into_the_z_up_scene_frame(tmp_path):
    """glTF is Y-up: a crate 0.2 × 0.3 × 0.1 m (x, y, z in the Z-up scene frame, its top at
    z = 0.1) written as GLB by priorlib (rotated to Y-up) is ingested with the same extents and
    the same top, not lying on its side (0.2 × 0.1 × 0.3)."""
    from online.gltf import export_mesh

    src = tmp_path / "meshes"
    src.mkdir()
    crate = trimesh.creation.box((0.2, 0.3, 0.1))
    crate.apply_translation((0, 0, 0.05))  # standing on z = 0
    export_mesh(crate, src / "crate.glb")
    raw = load_raw(
        {o.info.id: o for o in ingest(src, tmp_path / "wd", IngestConfig())}["crate"].path
    )
    v = raw["vertices"]
    np.testing.assert_allclose(v.max(0) - v.min(0), [0.2, 0.3, 0.1], atol=1e-6)
    np.testing.assert_allclose(v[:, 2].max(), 0.1, atol=1e-6)
