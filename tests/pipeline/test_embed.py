"""Embed stage: unit embeddings of every render, computed exactly like the online query."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from online.errors import InputError
from online.views import read_views, write_views
from pipeline.engine.stage import ObjectInfo, StageContext
from pipeline.stages.embed import EmbedConfig, EmbedStage, read_embed_output

pytest.importorskip("open_clip")


@pytest.fixture(scope="module")
def views_dir(tmp_path_factory):
    import torch

    torch.set_num_threads(2)
    from tests.libhelpers import load_mesh, render, ring_poses

    mesh = load_mesh("cow.obj", centre=(0.0, 0.0, 0.2))
    poses = ring_poses((0.0, 0.0, 0.2), 0.55, 5, seed=0)
    away = poses[:1].copy()
    away[0, :3, 3] += 3.0 * away[0, :3, 2]  # camera moved past the object, looking away
    views = render(mesh, np.concatenate([poses, away]), res=96)
    assert views.mask[:5].sum(axis=(1, 2)).min() > 500 and views.mask[5].sum() == 0
    d = tmp_path_factory.mktemp("render")
    write_views(d / "views.h5", views)
    return d, views


def _run(views_dir, tmp_path, cfg):
    ctx = StageContext(
        obj=ObjectInfo("obj_0001", "cow"),
        out_dir=tmp_path,
        inputs={"render": views_dir},
        config=cfg,
        workdir=tmp_path,
    )
    return EmbedStage().run(ctx)


def test_embeds_every_view_like_the_online_query(views_dir, tmp_path):
    from online.crop import prepare
    from pipeline.stages.clip_model import build_test_model

    d, views = views_dir
    summary = _run(d, tmp_path, EmbedConfig(clip_model="test-tiny", batch_size=4))
    assert summary == {
        "embeddings": True,
        "clip_model": "test-tiny",
        "dim": 32,
        "views": 6,
        "empty_views": 1,
    }
    emb, meta = read_embed_output(tmp_path)
    assert emb.shape == (6, 32) and emb.dtype == np.float32
    assert meta["valid"] == [True] * 5 + [False]
    np.testing.assert_allclose(np.linalg.norm(emb[:5], axis=1), 1.0, atol=1e-5)
    assert not emb[5].any()  # the empty view has a zero row, never matched
    model = build_test_model()
    views = read_views(d / "views.h5")  # as stored (uint8 colour), as the stage sees them
    for i in (0, 3):  # the online path: one view's crop through the same encoder
        x = prepare(views.color[i], views.mask[i], EmbedConfig().crop, model.preprocess)
        np.testing.assert_allclose(emb[i], model.embed(x[None])[0], atol=1e-5)
    gram = emb[:5] @ emb[:5].T
    assert gram[~np.eye(5, dtype=bool)].max() < 0.9999  # views differ
    assert meta["preprocess"]["size"] == 64 and meta["weights_source"] == "random"


def test_no_weights_fails_with_how_to(views_dir, tmp_path):
    from pipeline.stages.clip_model import NoWeightsError

    cfg = EmbedConfig(clip_model="ViT-B-32", download=False, cache_dir=str(tmp_path / "cache"))
    with pytest.raises(NoWeightsError) as err:
        _run(views_dir[0], tmp_path / "out", cfg)
    msg = str(err.value)
    assert "ViT-B-32/laion2b_s34b_b79k" in msg and "--clip-weights PATH" in msg
    assert "huggingface.co/laion/" in msg and "optional" in msg
    assert "--clip-model ViT-B-32" not in msg  # never suggests the model already in use
    assert isinstance(err.value, InputError)  # → exit 2
    cfg = EmbedConfig(clip_model="ViT-L-14", download=False, cache_dir=str(tmp_path / "cache"))
    with pytest.raises(NoWeightsError, match="pick a smaller model with --clip-model ViT-B-32"):
        _run(views_dir[0], tmp_path / "out2", cfg)


def test_optional_writes_no_embeddings_marker(views_dir, tmp_path):
    cfg = EmbedConfig(
        clip_model="ViT-B-32", download=False, optional=True, cache_dir=str(tmp_path / "cache")
    )
    summary = _run(views_dir[0], tmp_path, cfg)
    assert summary["embeddings"] is False and "optional" in summary["reason"]
    emb, meta = read_embed_output(tmp_path)
    assert emb is None and not (tmp_path / "embeddings.npy").exists()
    assert "no weights for OpenCLIP ViT-B-32" in meta["reason"]


def test_bad_weights_path_and_model_name(views_dir, tmp_path):
    missing = tmp_path / "nope.safetensors"
    with pytest.raises(InputError, match=r"nope.safetensors: no such CLIP weights file"):
        _run(views_dir[0], tmp_path, EmbedConfig(clip_model="ViT-B-32", clip_weights=str(missing)))
    with pytest.raises(InputError, match="unknown OpenCLIP model 'ViT-Q-99'"):
        _run(views_dir[0], tmp_path, EmbedConfig(clip_model="ViT-Q-99"))


def test_random_test_model_refused_outside_tests():
    env = {k: v for k, v in os.environ.items() if k != "PRIORLIB_ALLOW_TEST_MODEL"}
    code = "from pipeline.stages.clip_model import build_test_model as b; b()"
    p = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=env,
        cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))),
    )
    assert p.returncode != 0
    assert "random weights and is for tests only" in p.stderr


def test_cli_flags():
    import argparse

    p = argparse.ArgumentParser()
    EmbedStage.add_cli_args(p)
    a = p.parse_args(["--clip-model", "ViT-B-32", "--clip-weights", "/w.bin"])
    assert EmbedStage.cli_overrides(a) == {
        "clip_model": "ViT-B-32",
        "clip_pretrained": "",
        "clip_weights": "/w.bin",
    }
    a = p.parse_args([])
    assert EmbedStage.cli_overrides(a) == {
        "clip_model": None,
        "clip_pretrained": None,
        "clip_weights": None,
    }


def test_corrupt_embed_output(tmp_path):
    (tmp_path / "embed.json").write_text(
        json.dumps({"embeddings": True, "dim": 32, "valid": [True]})
    )
    (tmp_path / "embeddings.npy").write_bytes(b"garbage")
    with pytest.raises(InputError, match="embeddings.npy: not a readable embeddings file"):
        read_embed_output(tmp_path)
    with pytest.raises(InputError, match="embed.json: missing"):
        read_embed_output(tmp_path / "nothing")


def test_local_weights_file_real_architecture_and_onnx(views_dir, tmp_path):
    """--clip-weights: a real OpenCLIP architecture (ViT-S-32) loads the file's weights (not random
    ones), embeds through the stage, and exports to ONNX with matching embeddings."""
    import open_clip
    import torch

    from online.encoder import OnnxImageEncoder
    from pipeline.commands.export_clip import export_onnx
    from pipeline.stages.clip_model import load_clip

    torch.manual_seed(123)
    ref = open_clip.create_model("ViT-S-32").eval()
    ckpt = tmp_path / "vit_s_32.pt"
    torch.save(ref.state_dict(), ckpt)
    model = load_clip("ViT-S-32", "", str(ckpt), download=False)
    assert (model.dim, model.preprocess.size, model.source) == (384, 224, str(ckpt))
    x = np.random.default_rng(0).normal(size=(2, 3, 224, 224)).astype(np.float32)
    with torch.no_grad():
        want = torch.nn.functional.normalize(ref.encode_image(torch.from_numpy(x)), dim=-1).numpy()
    np.testing.assert_allclose(model.embed(x), want, atol=1e-5)  # the file's weights
    out = tmp_path / "stage"
    out.mkdir()
    cfg = EmbedConfig(clip_model="ViT-S-32", clip_weights=str(ckpt), download=False)
    summary = _run(views_dir[0], out, cfg)
    assert summary["dim"] == 384 and summary["empty_views"] == 1
    onnx_path = tmp_path / "s32.onnx"
    export_onnx(model, onnx_path)
    enc = OnnxImageEncoder(onnx_path)
    assert (enc.model_name, enc.dim) == ("ViT-S-32", 384)
    assert np.abs(enc.embed(x) - model.embed(x)).max() <= 1e-4
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="junk.pt: cannot load as ViT-S-32 weights"):
        load_clip("ViT-S-32", "", str(junk), download=False)
