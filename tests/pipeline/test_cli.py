"""The CLI: help, status --json, and bad input → exit 2, a message naming the file, nothing on disk."""

import json
import shutil

import numpy as np
import pytest

from pipeline.sources.plyio import read_ply, write_replica_ply


def test_help_lists_the_stages(cli):
    r = cli("--help")
    assert r.returncode == 0
    from pipeline.engine import registry

    for name in ["clean", "build", "status", *registry.PER_OBJECT_STAGES, *registry.GLOBAL_STAGES]:
        assert name in r.stdout


def test_status_json_lists_every_instance(replica_scene, tmp_path, cli):
    scene, truth = replica_scene
    wd = tmp_path / "wd"
    assert cli("clean", scene, "-o", wd, "--quiet").returncode == 0
    doc = json.loads(cli("status", wd, "--json").stdout)
    rows = {o["id"]: o for o in doc["objects"]}
    n = (
        len(truth["objects"])
        + len(truth["background"])
        + len(truth["tiny"])
        + len(truth["flat"])
        + len(truth["no_class"])
    )
    assert len(rows) == n
    for iid in truth["objects"]:
        o = rows[f"obj_{iid:04d}"]
        assert o["kept"] and o["stages"]["clean"]["state"] == "done"
        assert o["stages"]["clean"]["path"].endswith("clean/mesh.ply")
    for iid in truth["tiny"] + truth["flat"] + truth["background"]:
        o = rows[f"obj_{iid:04d}"]
        assert o["kept"] is False and o["reason"]
    table = cli("status", wd)
    assert table.returncode == 0 and "obj_0003" in table.stdout


def _scene_copy(replica_scene, tmp_path):
    scene, _ = replica_scene
    dst = tmp_path / "bad"
    shutil.copytree(scene, dst)
    return dst


def _rewrite(ply, fn):
    d = read_ply(ply)
    v = np.stack([d.vertex[k] for k in "xyz"], 1)
    c = np.stack([d.vertex[k] for k in ("red", "green", "blue")], 1)
    v, c, q, o = fn(v, c, d.face_array, d.face_props["object_id"])
    write_replica_ply(ply, v, c, q, o)


def _bad(kind, scene):
    ply = scene / "habitat" / "mesh_semantic.ply"
    if kind == "truncated":
        ply.write_bytes(ply.read_bytes()[: ply.stat().st_size // 2])
        return ply, "truncated"
    if kind == "no_object_id":
        d = read_ply(ply)
        v = np.stack([d.vertex[k] for k in "xyz"], 1).astype("<f4")
        hdr = (
            f"ply\nformat binary_little_endian 1.0\nelement vertex {len(v)}\nproperty float x\n"
            f"property float y\nproperty float z\nelement face {len(d.face_array)}\n"
            "property list uchar int vertex_indices\nend_header\n"
        )
        f = np.empty(len(d.face_array), [("n", "u1"), ("i", "<i4", (4,))])
        f["n"], f["i"] = 4, d.face_array
        ply.write_bytes(hdr.encode() + v.tobytes() + f.tobytes())
        return ply, "object_id"
    if kind == "nan":
        _rewrite(
            ply, lambda v, c, q, o: (np.where(np.arange(len(v))[:, None] == 5, np.nan, v), c, q, o)
        )
        return ply, "NaN"
    if kind == "empty":
        _rewrite(ply, lambda v, c, q, o: (v, c, q[:0], o[:0]))
        return ply, "no faces"
    if kind == "no_info":
        (scene / "habitat" / "info_semantic.json").unlink()
        return scene / "habitat" / "info_semantic.json", "missing"
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", ["truncated", "no_object_id", "nan", "empty", "no_info"])
def test_bad_scene_exit_2_names_file_writes_nothing(kind, replica_scene, tmp_path, cli):
    scene = _scene_copy(replica_scene, tmp_path)
    path, words = _bad(kind, scene)
    wd = tmp_path / "wd"
    r = cli("clean", scene, "-o", wd)
    assert r.returncode == 2, r.stderr
    line = r.stderr.strip().splitlines()[-1]
    assert str(path) in line and words in line and "Traceback" not in r.stderr
    assert not wd.exists()


def test_only_background_scene_is_empty(tmp_path, cli):
    from pipeline.scenes.synthetic import SceneSpec, write_scene

    write_scene(tmp_path / "s", SceneSpec(n_objects=0, traps=False))
    r = cli("clean", tmp_path / "s", "-o", tmp_path / "wd")
    assert r.returncode == 2 and "no objects" in r.stderr
    assert not (tmp_path / "wd").exists()


def test_unknown_workflow_key_is_an_error(replica_scene, tmp_path, cli):
    wf = tmp_path / "w.yaml"
    wf.write_text("clean:\n  min_vertice: 10\n")
    r = cli("clean", replica_scene[0], "-o", tmp_path / "wd", "--workflow", wf)
    assert r.returncode == 2 and "clean.min_vertice" in r.stderr and str(wf) in r.stderr


def test_unknown_object_id(replica_scene, tmp_path, cli):
    r = cli("clean", replica_scene[0], "-o", tmp_path / "wd", "--object", "nope")
    assert r.returncode == 2 and "nope" in r.stderr


def test_option_values_and_foreign_folders_exit_2(replica_scene, tmp_path, cli):
    src, _ = replica_scene
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "keep.txt").write_text("x")
    r = cli("clean", src, "-o", mine)
    assert r.returncode == 2 and "not a priorlib work directory" in r.stderr
    assert sorted(p.name for p in mine.iterdir()) == ["keep.txt"]
    for opts, msg in (
        (["--views", "0"], "views must be >= 1"),
        (["--fit-batch", "-1"], "batch must be >= 0"),
        (["--device", "cudax"], "device must be auto, cpu, cuda"),
    ):
        r = cli("build", src, "-o", tmp_path / "lib.h5", *opts)
        assert r.returncode == 2 and msg in r.stderr, r.stderr
        assert not (tmp_path / "lib.h5.work").exists()
    r = cli("make-sequence", src, "-o", tmp_path / "seq", "--elevation", "nan")
    assert r.returncode == 2 and "elevation must be in (-90, 90)" in r.stderr
