"""Index stage: the one HDF5 library — golden schema, contents, incremental rebuild, atomicity."""

from __future__ import annotations

import hashlib
import json
import os
import shutil

import numpy as np
import pytest

from online.errors import InputError
from online.library import (
    INDEX_DATASETS,
    OBJECT_ATTRS,
    OBJECT_DATASETS,
    OPTIONAL_ROOT_ATTRS,
    ROOT_ATTRS,
    Library,
)
from pipeline.stages.index import IndexConfig, IndexStage

pytest.importorskip("open_clip")
pytest.importorskip("online.model.store")

h5py = pytest.importorskip("h5py")


def _tree(path):
    """{name: (kind, dtype, shape)} and {name: attrs} of an HDF5 file."""
    items, attrs = {}, {}
    with h5py.File(path, "r") as f:
        attrs["/"] = dict(f.attrs)

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                items[name] = (
                    "dataset",
                    obj.dtype.str if obj.dtype.kind != "O" else "str",
                    obj.shape,
                )
            else:
                items[name] = ("group", None, None)
            if obj.attrs:
                attrs[name] = dict(obj.attrs)

        f.visititems(visit)
    return items, attrs


def test_golden_schema(built):
    root, entries, lib, summary = built
    assert summary["objects"] == 3 and summary["embeddings"] is True
    items, attrs = _tree(lib)
    ids = ["obj_0000", "obj_0001", "obj_0002"]
    from online.model.store import load_state

    tensors, _ = load_state(entries[0].dirs["fit"] / "model.safetensors")
    golden = {
        "objects": ("group", None, None),
        "index": ("group", None, None),
        "index/embeddings": ("dataset", "<f2", (3, 6, 32)),
        "index/valid": ("dataset", "|b1", (3, 6)),
        "index/object_ids": ("dataset", "str", (3,)),
    }
    for i in ids:
        golden.update(
            {
                f"objects/{i}": ("group", None, None),
                f"objects/{i}/box": ("dataset", "<f8", (2, 3)),
                f"objects/{i}/T_world_canonical": ("dataset", "<f8", (4, 4)),
                f"objects/{i}/views": ("group", None, None),
                f"objects/{i}/views/K": ("dataset", "<f8", (6, 3, 3)),
                f"objects/{i}/views/T_world_cam": ("dataset", "<f8", (6, 4, 4)),
                f"objects/{i}/thumbnail": ("dataset", "|u1", (128, 128, 3)),
                f"objects/{i}/model": ("group", None, None),
            }
        )
        for name, t in tensors.items():
            parts = name.split("/")
            for j in range(1, len(parts)):
                golden[f"objects/{i}/model/" + "/".join(parts[:j])] = ("group", None, None)
            golden[f"objects/{i}/model/{name}"] = ("dataset", t.dtype.str, t.shape)
    assert items == golden
    root_attrs = attrs["/"]
    assert set(root_attrs) == set(ROOT_ATTRS) | set(OPTIONAL_ROOT_ATTRS)
    assert root_attrs["schema"] == "priorlib.library" and root_attrs["schema_version"] == 1
    assert root_attrs["n_objects"] == 3 and bool(root_attrs["has_embeddings"])
    assert (root_attrs["clip_model"], root_attrs["embedding_dim"], root_attrs["n_views"]) == (
        "test-tiny",
        32,
        6,
    )
    assert json.loads(root_attrs["preprocess"])["size"] == 64
    assert json.loads(root_attrs["crop"])["margin"] == 0.1
    assert json.loads(root_attrs["build_config"]) == {
        "workflow": {"embed": {"clip_model": "test-tiny"}}
    }
    assert (
        isinstance(root_attrs["priorlib_version"], str) and root_attrs["no_embeddings_reason"] == ""
    )
    for i in ids:
        assert set(attrs[f"objects/{i}"]) == set(OBJECT_ATTRS)
    # the documented constants agree with the file
    for name, (_, dtype) in OBJECT_DATASETS.items():
        assert items[f"objects/{ids[0]}/{name}"][1] == np.dtype(dtype).str
    assert set(INDEX_DATASETS) == {k.split("/")[1] for k in items if k.startswith("index/")}


def test_contents_come_from_the_stage_outputs(built):
    from online.model.store import load_state
    from online.views import read_views
    from pipeline.stages.embed import read_embed_output

    root, entries, lib, _ = built
    with Library(lib) as L:
        assert L.ids == [e.obj.id for e in entries[:3]]
        for row, e in enumerate(entries[:3]):
            r = L.info(e.obj.id)
            views = read_views(e.dirs["render"] / "views.h5")
            np.testing.assert_array_equal(r.K, views.K)
            np.testing.assert_array_equal(r.T_world_cam, views.T_world_cam)
            tensors, meta = load_state(e.dirs["fit"] / "model.safetensors")
            got, got_meta = L.model_state(e.obj.id)
            assert sorted(got) == sorted(tensors)
            for k in tensors:
                np.testing.assert_array_equal(got[k], tensors[k])
            assert got_meta == json.loads(json.dumps(meta))
            model = L.load_model(e.obj.id)
            np.testing.assert_allclose(r.box, [model.box_min, model.box_max])
            mesh = (e.dirs["clean"] / "mesh.ply").read_bytes()
            assert r.source_mesh_sha256 == hashlib.sha256(mesh).hexdigest()
            assert r.class_name == e.obj.class_name and r.instance_id == e.obj.instance_id
            np.testing.assert_array_equal(r.T_world_canonical, np.eye(4))
            emb, emeta = read_embed_output(e.dirs["embed"])
            np.testing.assert_array_equal(L.embeddings[row], emb.astype(np.float16))
            assert L.valid[row].tolist() == emeta["valid"]
            thumb = L.thumbnail(e.obj.id)
            assert thumb.std() > 10  # a picture, not a flat square
            assert r.model_params == sum(t.size for t in tensors.values())


def _object_data(path, obj_id):
    out = {}
    with h5py.File(path, "r") as f:
        g = f["objects"][obj_id]
        out["attrs"] = {
            k: (v.tobytes() if hasattr(v, "tobytes") else v) for k, v in g.attrs.items()
        }

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                out[name] = (
                    obj.dtype.str,
                    obj.shape,
                    obj.chunks,
                    obj.compression,
                    obj[()].tobytes(),
                )

        g.visititems(visit)
    return out


def test_incremental_rebuild_leaves_other_objects_identical(built, tmp_path):
    root, entries, lib, _ = built
    lib2 = tmp_path / "library.h5"
    summary = IndexStage().run(entries, IndexConfig(), lib2, {"workflow": {}})
    assert summary["objects"] == 4
    with Library(lib) as a, Library(lib2) as b:
        assert b.ids == a.ids + ["obj_0003"]
        np.testing.assert_array_equal(b.embeddings[:3], a.embeddings)
    for e in entries[:3]:
        assert _object_data(lib, e.obj.id) == _object_data(lib2, e.obj.id)
    # and the same inputs give the same file, byte for byte
    lib3 = tmp_path / "again.h5"
    IndexStage().run(
        entries[:3], IndexConfig(), lib3, {"workflow": {"embed": {"clip_model": "test-tiny"}}}
    )
    assert lib3.read_bytes() == lib.read_bytes()


def test_library_without_embeddings(built, tmp_path):
    from pipeline.engine.stage import IndexEntry, StageContext
    from pipeline.stages.embed import EmbedConfig, EmbedStage
    from tests.libhelpers import stage_record

    _, entries, _, _ = built
    plain = []
    for e in entries[:2]:
        d = tmp_path / e.obj.id / "embed"
        d.mkdir(parents=True)
        cfg = EmbedConfig(
            clip_model="ViT-B-32", download=False, optional=True, cache_dir=str(tmp_path / "c")
        )
        EmbedStage().run(StageContext(e.obj, d, {"render": e.dirs["render"]}, cfg, tmp_path))
        dirs = {**e.dirs, "embed": d}
        plain.append(IndexEntry(e.obj, dirs, {**e.records, "embed": stage_record(d)}))
    out = tmp_path / "noemb.h5"
    summary = IndexStage().run(plain, IndexConfig(), out, {})
    assert summary["embeddings"] is False
    with Library(out) as L:
        assert not L.has_embeddings and len(L) == 2 and "index" not in L._f
        assert "no weights for OpenCLIP ViT-B-32" in L.attrs["no_embeddings_reason"]
        with pytest.raises(InputError, match="noemb.h5: library has no embeddings .*oracle mode"):
            L.embeddings  # noqa: B018
        from online.retrieval import Retriever

        with pytest.raises(InputError, match="retrieval is not possible"):
            Retriever(L)
        assert L.load_model(L.ids[0]) is not None  # oracle mode still has the models
    # mixing objects with and without embeddings is refused
    with pytest.raises(InputError, match="some objects have embeddings and some not"):
        IndexStage().run([entries[2]] + plain, IndexConfig(), tmp_path / "mixed.h5", {})
    assert not (tmp_path / "mixed.h5").exists()


def test_failed_write_leaves_old_library_and_no_temp_files(built, tmp_path):
    from pipeline.engine.stage import IndexEntry

    _, entries, lib, _ = built
    out = tmp_path / "lib.h5"
    shutil.copy(lib, out)
    before = out.read_bytes()
    broken = tmp_path / "fit_broken"
    broken.mkdir()
    (broken / "model.safetensors").write_bytes(b"\x00" * 100)
    bad = IndexEntry(entries[3].obj, {**entries[3].dirs, "fit": broken}, entries[3].records)
    with pytest.raises(InputError, match="model.safetensors"):
        IndexStage().run(entries[:3] + [bad], IndexConfig(), out, {})
    assert out.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["fit_broken", "lib.h5"]


def _parser(*registers):
    import argparse

    p = argparse.ArgumentParser(prog="priorlib")
    sub = p.add_subparsers(dest="command", required=True)
    for r in registers:
        r(sub)
    return p


def test_inspect_lists_exactly_the_objects(built, capsys):
    from pipeline.commands import inspect as inspectcmd

    _, entries, lib, _ = built
    p = _parser(inspectcmd.register)
    args = p.parse_args(["inspect", str(lib), "--json"])
    assert args.func(args) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [o["id"] for o in doc["objects"]] == [e.obj.id for e in entries[:3]]
    assert [o["class_name"] for o in doc["objects"]] == ["cow", "bone", "airplane"]
    assert doc["n_objects"] == 3 and doc["has_embeddings"] and doc["embedding_dim"] == 32
    assert all(o["views"] == 6 and o["model_params"] > 100_000 for o in doc["objects"])
    args = p.parse_args(["inspect", str(lib)])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    for word in ("obj_0000", "obj_0002", "airplane", "3 objects", "test-tiny"):
        assert word in out
    bad = p.parse_args(["inspect", str(lib.parent / "missing.h5")])
    with pytest.raises(InputError, match="missing.h5: no such library file"):
        bad.func(bad)


def test_export_clip_command_from_a_library(built, tmp_path, capsys):
    from online.encoder import OnnxImageEncoder
    from pipeline.commands import export_clip

    _, _, lib, _ = built
    p = _parser(export_clip.register)
    out = tmp_path / "clip.onnx"
    args = p.parse_args(["export-clip", "--library", str(lib), "-o", str(out), "--json"])
    assert args.func(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["clip_model"] == "test-tiny" and summary["dim"] == 32
    enc = OnnxImageEncoder(out)
    with Library(lib, expected_dim=enc.dim) as L:
        from online.retrieval import Retriever

        Retriever(L, enc)  # the exported encoder is accepted by its library
    args = p.parse_args(
        ["export-clip", "--library", str(lib), "--clip-model", "ViT-B-32", "-o", str(out)]
    )
    with pytest.raises(InputError, match="built with 'test-tiny', not 'ViT-B-32'"):
        args.func(args)


def _fast_workflow(path):
    """A workflow small enough for a test: few tiny views, a few fitting steps, the test encoder."""
    import dataclasses

    import yaml

    from pipeline.engine import registry

    fit_fields = {f.name for f in dataclasses.fields(registry.stage("fit").config_cls)}
    fit = {k: v for k, v in {"steps": 5, "rays": 256}.items() if k in fit_fields}
    wf = {
        "render": {"views": 6, "resolution": 96},
        "fit": fit,
        "embed": {"clip_model": "test-tiny"},
        "execution": {"workers": 2},
    }
    path.write_text(yaml.safe_dump(wf))
    return path


@pytest.mark.slow
def test_build_produces_a_library_and_rebuilds_incrementally(tmp_path, replica_scene, cli):
    """priorlib build → library; inspect lists exactly the cleaned objects; an object's own render
    retrieves it with score ≈ 1; adding one mesh refits and re-embeds only that one."""
    from online.encoder import OnnxImageEncoder
    from online.retrieval import Retriever
    from online.views import read_views

    env = {"PRIORLIB_ALLOW_TEST_MODEL": "1"}
    scene, truth = replica_scene
    wf = _fast_workflow(tmp_path / "wf.yaml")
    lib = tmp_path / "lib.h5"
    cli("build", scene, "-o", lib, "--workflow", wf, "--quiet", check=True, env=env)
    p = cli("inspect", lib, "--json", check=True, env=env)
    doc = json.loads(p.stdout)
    cleaned = sorted(f"obj_{i:04d}" for i in truth["objects"])
    assert [o["id"] for o in doc["objects"]] == cleaned
    assert [o["class_name"] for o in doc["objects"]] == [
        truth["objects"][int(i[4:])] for i in cleaned
    ]
    cli("export-clip", "--library", lib, "-o", tmp_path / "clip.onnx", check=True, env=env)
    work = tmp_path / "lib.h5.work"
    with Library(lib) as L:
        r = Retriever(L, OnnxImageEncoder(tmp_path / "clip.onnx"))
        for oid in L.ids:
            v = read_views(work / "objects" / oid / "render" / "views.h5", [2])
            m = r.match(v.color[0], v.mask[0])
            assert m.object_id == oid and m.score == pytest.approx(1.0, abs=2e-3) and m.view == 2

    # incremental: a folder of meshes, one more mesh, rebuild
    from tests.libhelpers import load_mesh

    src = tmp_path / "meshes"
    src.mkdir()
    load_mesh("cow.obj", centre=(0, 0, 0.2)).export(src / "cow.ply", encoding="binary")
    load_mesh("bone.ply", centre=(1, 0, 0.2)).export(src / "bone.ply", encoding="binary")
    lib2 = tmp_path / "meshes.h5"
    cli("build", src, "-o", lib2, "--workflow", wf, "--quiet", check=True, env=env)
    before = {oid: _object_data(lib2, oid) for oid in ("bone", "cow")}
    load_mesh("colored_airplane.ply", centre=(-1, 0, 0.3)).export(
        src / "airplane.ply", encoding="binary"
    )
    cli("build", src, "-o", lib2, "--workflow", wf, "--quiet", check=True, env=env)
    run = json.loads((tmp_path / "meshes.h5.work" / "last_run.json").read_text())
    ran = {(e["object"], e["stage"]) for e in run["events"] if e["action"] == "ran"}
    assert ran == {("airplane", s) for s in ("clean", "render", "fit", "embed")}
    with Library(lib2) as L:
        assert L.ids == ["airplane", "bone", "cow"]
    for oid, data in before.items():
        assert _object_data(lib2, oid) == data


def test_mesh_source_from_a_library_is_the_stage_model(built, tmp_path):
    """``priorlib mesh LIBRARY ID`` reads the library's copy of the model: the same parameters,
    box and occupancy as the fit stage's model file. (These test models are unfitted, so the
    command itself ends in its clear "surface is empty" error; `make demo` writes a real GLB.)"""
    import torch

    from online.model.store import load_model
    from pipeline.commands import mesh as meshcmd

    _, entries, lib, _ = built
    e = entries[1]
    got = meshcmd.load_source_model(lib, e.obj.id, backend="torch")
    ref = load_model(e.dirs["fit"] / "model.safetensors", backend="torch")[0]
    sa, sb = got.state_dict(), ref.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        torch.testing.assert_close(sa[k], sb[k], rtol=0, atol=0, msg=k)
    assert np.array_equal(got.box_min, ref.box_min) and np.array_equal(got.box_max, ref.box_max)
    p = _parser(meshcmd.register)
    args = p.parse_args(["mesh", str(lib), "--object", e.obj.id, "-o", str(tmp_path / "m.ply")])
    with pytest.raises(InputError, match=f"{e.obj.id}.*surface is empty"):
        args.func(args)
    missing = entries[3].obj.id  # built but left out of the library
    bad = p.parse_args(["mesh", str(lib), "--object", missing, "-o", str(tmp_path / "x.ply")])
    with pytest.raises(InputError, match=f"{missing}.*not in the library"):
        bad.func(bad)
    assert list(tmp_path.iterdir()) == []


def test_library_keyframes_use_the_stored_fit_poses(built):
    """online.model.keyframes.library_keyframes reads a library object's model and fit poses:
    synthesized poses are T_scene_lib · the stored poses, at the asked size."""
    from online.model.keyframes import library_keyframes

    _, entries, lib, _ = built
    T = np.eye(4)
    T[:3, 3] = [0.5, -1.0, 2.0]
    with Library(lib) as L:
        oid = entries[0].obj.id
        _, meta = L.model_state(oid)
        v = library_keyframes(L, oid, T, views=[1, 3], size=32)
        stored = np.asarray(meta["views"]["T_world_cam"])[[1, 3]]
        np.testing.assert_allclose(v.T_world_cam, T @ stored)
        assert v.hw == (32, 32) and v.n_views == 2 and v.meta["synthetic"]
        with pytest.raises(ValueError, match="must be rigid"):
            library_keyframes(L, oid, np.diag([2.0, 1, 1, 1]))


def test_export_clip_needs_the_local_checkpoint_a_library_was_embedded_with(built, tmp_path):
    """A library embedded with a local checkpoint records its SHA-256 (not its path):
    export-clip then needs --clip-weights (no download attempt), refuses a checkpoint of other
    content, and exports with the same one."""
    import time

    from pipeline.commands import export_clip
    from pipeline.stages.index import _without_weight_paths

    _, _, lib0, _ = built
    with Library(lib0) as L:
        assert L.attrs["clip_weights"] == {"origin": "random", "sha256": ""}  # the test model
    ckpt, other = tmp_path / "clip.safetensors", tmp_path / "other.safetensors"
    ckpt.write_bytes(b"the checkpoint's bytes")
    other.write_bytes(b"another checkpoint")
    digest = hashlib.sha256(ckpt.read_bytes()).hexdigest()
    lib = tmp_path / "lib.h5"
    shutil.copy(lib0, lib)
    with h5py.File(lib, "r+") as f:
        f.attrs["clip_weights"] = json.dumps({"origin": "file", "sha256": digest})
    p = _parser(export_clip.register)
    out = tmp_path / "clip.onnx"
    t0 = time.perf_counter()
    args = p.parse_args(["export-clip", "--library", str(lib), "-o", str(out)])
    with pytest.raises(
        InputError,
        match=rf"lib.h5: was embedded with a local checkpoint \(sha256 {digest[:16]}…\): give that file with --clip-weights",
    ):
        args.func(args)
    assert time.perf_counter() - t0 < 5.0  # no download tried
    args = p.parse_args(
        ["export-clip", "--library", str(lib), "-o", str(out), "--clip-weights", str(other)]
    )
    with pytest.raises(
        InputError,
        match=rf"other.safetensors: checkpoint sha256 .* differs from the one the library was embedded with \({digest[:16]}…\)",
    ):
        args.func(args)
    assert not out.exists()
    args = p.parse_args(
        ["export-clip", "--library", str(lib), "-o", str(out), "--clip-weights", str(ckpt)]
    )
    assert args.func(args) == 0 and out.is_file()
    # the build record names the checkpoint by digest, never by path
    meta = {"workflow": {"embed": {"clip_weights": "/home/me/secret/clip.bin"}}, "source": "s"}
    info = {"weights": {"origin": "file", "sha256": digest}}
    assert (
        _without_weight_paths(meta, info)["workflow"]["embed"]["clip_weights"] == f"sha256:{digest}"
    )
    assert meta["workflow"]["embed"]["clip_weights"] == "/home/me/secret/clip.bin"  # a copy
