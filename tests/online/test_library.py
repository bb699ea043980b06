"""online.Library: read-only, many readers, refuses foreign/truncated/other-version/other-dim
files with an error naming the file; retrieval of an object's own render returns it (score ≈ 1)."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from online.errors import InputError
from online.library import Library

pytest.importorskip("open_clip")
pytest.importorskip("online.model.store")
h5py = pytest.importorskip("h5py")

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    import torch

    torch.set_num_threads(2)
    from pipeline.stages.index import IndexConfig, IndexStage
    from tests.libhelpers import make_objects

    root = tmp_path_factory.mktemp("lib")
    entries = make_objects(root, names={"cow", "bone", "airplane"})
    path = root / "library.h5"
    IndexStage().run(entries, IndexConfig(), path, {})
    return path, entries


@pytest.fixture(scope="module")
def encoder(tmp_path_factory):
    from online.encoder import OnnxImageEncoder
    from pipeline.commands.export_clip import export_onnx
    from pipeline.stages.clip_model import build_test_model

    out = tmp_path_factory.mktemp("enc") / "enc.onnx"
    export_onnx(build_test_model(), out)
    return OnnxImageEncoder(out)


def _sha(p):
    return hashlib.sha256(Path(p).read_bytes()).hexdigest()


def test_open_list_info_lazy_model(lib):
    path, entries = lib
    with Library(path) as L:
        assert L.ids == ["obj_0000", "obj_0001", "obj_0002"] and len(L) == 3 and "obj_0001" in L
        assert L.embeddings.shape == (3, 6, 32) and L.embeddings.dtype == np.float16
        assert L.index_ids == L.ids and L.preprocess.size == 64
        r = L.info("obj_0001")
        assert r.class_name == "bone" and r.n_views == 6 and (r.size > 0).all()
        assert L._models == {}  # nothing loaded until asked
        m = L.load_model("obj_0001")
        assert L.load_model("obj_0001") is m and [k[0] for k in L._models] == ["obj_0001"]
        import online

        assert online.Library is Library
        np.testing.assert_allclose(m.box_min, r.box[0])
        with pytest.raises(KeyError, match="no object 'obj_9999'"):
            L.info("obj_9999")
        assert "3 objects, test-tiny, dim 32" in repr(L)


def test_own_render_is_retrieved_with_score_one(lib, encoder):
    from online.retrieval import RetrievalConfig, Retriever
    from online.views import read_views

    path, entries = lib
    with Library(path) as L:
        r = Retriever(L, encoder)
        for e in entries:
            v = read_views(e.dirs["render"] / "views.h5", [4])
            m = r.retrieve(v.color[0], v.mask[0])
            assert m is not None and m.object_id == e.obj.id and m.view == 4
            assert m.score == pytest.approx(1.0, abs=2e-3) and m.accepted
            assert [x[0] for x in m.ranking][0] == e.obj.id and len(m.ranking) == 3
        # acceptance is the threshold on the best score
        strict = Retriever(L, encoder, RetrievalConfig(threshold=1.01))
        m = strict.match(v.color[0], v.mask[0])
        assert m.object_id == entries[-1].obj.id and not m.accepted
        assert strict.retrieve(v.color[0], v.mask[0]) is None
        assert r.match(v.color[0], np.zeros_like(v.mask[0])) is None  # nothing to crop


def test_refuses_bad_files(lib, tmp_path):
    path, _ = lib
    with pytest.raises(InputError, match="nope.h5: no such library file"):
        Library(tmp_path / "nope.h5")
    text = tmp_path / "text.h5"
    text.write_text("hello")
    with pytest.raises(InputError, match="text.h5: not a readable HDF5 file"):
        Library(text)
    trunc = tmp_path / "trunc.h5"
    data = path.read_bytes()
    trunc.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"trunc.h5: .*(truncated|corrupt)"):
        Library(trunc)
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["data"] = np.arange(10)
    with pytest.raises(InputError, match="foreign.h5: not a priorlib library"):
        Library(foreign)
    other = tmp_path / "v2.h5"
    shutil.copy(path, other)
    with h5py.File(other, "r+") as f:
        f.attrs["schema_version"] = 2
    with pytest.raises(
        InputError, match="v2.h5: library schema version 2, this priorlib reads version 1"
    ):
        Library(other)
    with h5py.File(other, "r+") as f:
        f.attrs["schema_version"] = 1.5
    with pytest.raises(InputError, match="v2.h5: library schema version 1.5"):
        Library(other)
    with h5py.File(other, "r+") as f:
        f.attrs["schema_version"] = "one"
    with pytest.raises(InputError, match="v2.h5: library schema version one"):
        Library(other)
    # an object missing a dataset, an attribute or its model: InputError naming the file and
    # the object; an id the library does not have stays a KeyError
    holed = tmp_path / "holed.h5"
    shutil.copy(path, holed)
    with h5py.File(holed, "r+") as f:
        oid, oid2 = list(f["objects"])[:2]
        del f["objects"][oid]["box"]
        del f["objects"][oid2]["model"]
    with h5py.File(holed, "r+") as f:
        oid3 = list(f["objects"])[2] if len(f["objects"]) > 2 else oid2
        T = f["objects"][oid3]["T_world_canonical"]
        T[0, 0] = np.nan
    with Library(holed) as L:
        with pytest.raises(InputError, match="T_world_canonical must be finite"):
            L.info(oid3)
        with pytest.raises(InputError, match=f"holed.h5: object '{oid}' is incomplete"):
            L.info(oid)
        with pytest.raises(InputError, match=f"holed.h5: the model of '{oid2}' is incomplete"):
            L.load_model(oid2)
        with pytest.raises(KeyError, match="no object 'nope'"):
            L.info("nope")
    with pytest.raises(InputError, match="dimension 32 .*query encoder gives 512"):
        Library(path, expected_dim=512)
    # damaged bytes inside a compressed dataset: an InputError when read, not an HDF5 trace
    bad = tmp_path / "damaged.h5"
    with h5py.File(path, "r") as f:
        c = f["index/embeddings"].id.get_chunk_info(1)
    raw = bytearray(data)
    raw[c.byte_offset : c.byte_offset + c.size] = b"\0" * c.size
    bad.write_bytes(bytes(raw))
    with Library(bad) as L:
        with pytest.raises(InputError, match=r"damaged.h5: cannot read /index/embeddings"):
            L.embeddings  # noqa: B018


def test_hostile_model_config_is_refused_before_allocating(lib, tmp_path):
    """A library whose model_config asks for 100000 levels (15 GB to allocate), or whose stored
    tensors do not have the shapes its config gives: InputError naming the file and the
    object, raised from the config and the dataset shapes before any tensor is read."""
    import json
    import time

    path, _ = lib
    cases = {
        "levels": {"n_levels": 100000},
        "hidden": {"hidden": 10**7},
        "scale": {"per_level_scale": 1e30},
        "nan": {"box_margin": float("nan")},
        "shape": {"n_levels": 8},
    }
    for name, change in cases.items():
        bad = tmp_path / f"{name}.h5"
        shutil.copy(path, bad)
        with h5py.File(bad, "r+") as f:
            oid = list(f["objects"])[0]
            g = f["objects"][oid]
            meta = json.loads(g.attrs["model_meta"])
            meta["model_config"].update(change)
            g.attrs["model_meta"] = json.dumps(meta)
        t0 = time.perf_counter()
        with Library(bad) as L:
            with pytest.raises(
                InputError, match=rf"{name}.h5: object '{oid}': stored model is invalid"
            ):
                L.load_model(oid)
        assert time.perf_counter() - t0 < 5.0
    # a stored tensor bigger than the config's (a 1e9-float dataset, never read)
    big = tmp_path / "big.h5"
    shutil.copy(path, big)
    with h5py.File(big, "r+") as f:
        oid = list(f["objects"])[1]
        del f["objects"][oid]["model"]["app_grid"]
        f["objects"][oid]["model"].create_dataset("app_grid", shape=(10**9,), dtype="f4")
    with Library(big) as L:
        with pytest.raises(
            InputError, match=r"app_grid: model_config gives shape \(\d+,\), stored \(1000000000,\)"
        ):
            L.model_state(oid)
        L.load_model(list(L.ids)[0])  # the other objects still load


def test_encoder_mismatch_is_refused(lib, tmp_path):
    from online.retrieval import Retriever

    class Other:
        dim, model_name = 32, "ViT-B-32"

    class Wide:
        dim, model_name = 512, "test-tiny"

    with Library(lib[0]) as L:
        with pytest.raises(InputError, match="embeddings come from 'test-tiny'.*'ViT-B-32'"):
            Retriever(L, Other())
        with pytest.raises(InputError, match="gives 512"):
            Retriever(L, Wide())


def test_read_only_and_many_readers(lib, tmp_path, encoder):
    from online.retrieval import Retriever

    src, entries = lib
    path = tmp_path / "ro" / "library.h5"
    path.parent.mkdir()
    shutil.copy(src, path)
    os.chmod(path, 0o444)
    os.chmod(path.parent, 0o555)
    sha, mtime = _sha(path), path.stat().st_mtime_ns
    try:
        readers = [Library(path) for _ in range(4)]  # at once, in one process
        code = (
            "import sys; from online.library import Library; L = Library(sys.argv[1]); "
            "print(len(L), L.embeddings.shape[1]); L.load_model(L.ids[0])"
        )
        procs = [
            subprocess.Popen(
                [sys.executable, "-c", code, str(path)],
                cwd=ROOT,
                text=True,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
            )
            for _ in range(2)
        ]
        for L in readers:
            L.load_model(L.ids[1])
            Retriever(L, encoder).match_embedding(L.embeddings[0, 0].astype(np.float32))
        for p in procs:
            out, err = p.communicate(timeout=120)
            assert p.returncode == 0, err
            assert out.split() == ["3", "6"]
        for L in readers:
            L.close()
    finally:
        os.chmod(path.parent, 0o755)
        os.chmod(path, 0o644)
    assert _sha(path) == sha and path.stat().st_mtime_ns == mtime  # online never writes
    assert sorted(os.listdir(path.parent)) == ["library.h5"]
