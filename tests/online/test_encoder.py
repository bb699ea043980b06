"""The ONNX query encoder: same embeddings as torch, metadata carried, bad files refused."""

from __future__ import annotations

import numpy as np
import pytest

from online.errors import InputError

pytest.importorskip("open_clip")
pytest.importorskip("onnx")


@pytest.fixture(scope="module")
def tiny():
    import torch

    torch.set_num_threads(2)
    from pipeline.stages.clip_model import build_test_model

    return build_test_model()


@pytest.fixture(scope="module")
def exported(tiny, tmp_path_factory):
    from pipeline.commands.export_clip import export_onnx

    out = tmp_path_factory.mktemp("onnx") / "enc.onnx"
    summary = export_onnx(tiny, out)
    return out, summary


def _inputs(n, size, seed=0):
    return np.random.default_rng(seed).normal(size=(n, 3, size, size)).astype(np.float32)


def test_torch_and_onnxruntime_embeddings_match(tiny, exported):
    from online.encoder import OnnxImageEncoder

    path, summary = exported
    enc = OnnxImageEncoder(path)
    assert (enc.model_name, enc.dim, enc.preprocess) == ("test-tiny", tiny.dim, tiny.preprocess)
    assert summary["external_data"] is False
    for n in (1, 7):  # dynamic batch axis
        x = _inputs(n, tiny.preprocess.size, seed=n)
        a, b = tiny.embed(x), enc.embed(x)
        assert a.shape == b.shape == (n, tiny.dim)
        assert np.abs(a - b).max() <= 1e-4
        np.testing.assert_allclose(np.linalg.norm(b, axis=1), 1.0, atol=1e-5)
    # different images really give different embeddings (the test model is not degenerate)
    assert (
        np.abs(enc.embed(_inputs(2, 64, seed=9)) @ enc.embed(_inputs(2, 64, seed=10)).T).max()
        < 0.999
    )


def test_external_data_and_fixed_batch(tiny, tmp_path):
    from online.encoder import OnnxImageEncoder
    from pipeline.commands.export_clip import export_onnx

    out = tmp_path / "ext" / "enc.onnx"
    s = export_onnx(tiny, out, batch=4, external_data="always")
    assert s["external_data"] and (out.parent / "enc.onnx.data").stat().st_size > 100_000
    assert out.stat().st_size < 100_000  # the weights live in the data file
    assert sorted(p.name for p in out.parent.iterdir()) == ["enc.onnx", "enc.onnx.data"]
    enc = OnnxImageEncoder(out)
    x = _inputs(6, 64)  # 6 = one full batch of 4 + a padded one
    assert np.abs(enc.embed(x) - tiny.embed(x)).max() <= 1e-4


def test_embed_views_uses_the_shared_crop(tiny, exported):
    from online.crop import CropConfig, prepare
    from online.encoder import OnnxImageEncoder

    enc = OnnxImageEncoder(exported[0])
    rng = np.random.default_rng(0)
    colors = rng.uniform(0, 1, (3, 80, 90, 3)).astype(np.float32)
    masks = np.zeros((3, 80, 90), bool)
    masks[0, 10:50, 20:60] = True
    masks[2, 30:70, 5:40] = True  # view 1 stays empty
    emb, valid = enc.embed_views(colors, masks)
    assert valid.tolist() == [True, False, True] and emb.shape == (2, tiny.dim)
    x = prepare(colors[2], masks[2], CropConfig(), enc.preprocess)
    np.testing.assert_allclose(emb[1], tiny.embed(x[None])[0], atol=1e-4)


def test_bad_files(tmp_path, tiny):
    import onnx

    from online.encoder import OnnxImageEncoder
    from pipeline.commands.export_clip import export_onnx

    with pytest.raises(InputError, match="no such ONNX"):
        OnnxImageEncoder(tmp_path / "missing.onnx")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(InputError, match="junk.onnx: not a loadable ONNX"):
        OnnxImageEncoder(junk)
    out = tmp_path / "plain.onnx"
    export_onnx(tiny, out)
    m = onnx.load(str(out))
    del m.metadata_props[:]
    onnx.save(m, str(out))
    with pytest.raises(InputError, match="lacks priorlib metadata"):
        OnnxImageEncoder(out)
    enc_in = np.zeros((1, 3, 32, 32), np.float32)
    export_onnx(tiny, out)
    with pytest.raises(ValueError, match=r"\(B, 3, 64, 64\)"):
        OnnxImageEncoder(out).embed(enc_in)
