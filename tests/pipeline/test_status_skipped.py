"""A library built without CLIP weights (embed.optional): ``status`` shows embed "skipped (no
weights)" with the reason, not "done" pointing at an embeddings file that does not exist, and
``build`` says so."""

import json

import numpy as np
import pytest
import trimesh

pytest.importorskip("open_clip")

WF = """
name: noweights
render: {views: 4, resolution: 48}
fit: {steps: 4, rays: 256, preview_mesh: false, holdout_views: 1}
embed: {clip_model: ViT-B-32, download: false, optional: true, cache_dir: CACHE}
"""


@pytest.mark.slow
def test_status_and_build_say_embed_was_skipped(tmp_path, cli):
    src = tmp_path / "meshes"
    src.mkdir()
    m = trimesh.creation.icosphere(2, radius=0.1)
    m.visual.vertex_colors = np.tile([200, 120, 50, 255], (len(m.vertices), 1))
    m.export(src / "ball.ply")
    wf = tmp_path / "wf.yaml"
    wf.write_text(WF.replace("CACHE", str(tmp_path / "empty-cache")))
    lib = tmp_path / "lib.h5"
    res = cli("build", src, "-o", lib, "--workflow", wf, "--quiet", env={"HF_HUB_OFFLINE": "1"})
    assert res.returncode == 0, res.stderr
    warn = [ln for ln in res.stderr.splitlines() if "embed skipped (no weights)" in ln]
    assert len(warn) == 1 and "no weights for OpenCLIP ViT-B-32" in warn[0], res.stderr
    doc = json.loads(cli("status", tmp_path / "lib.h5.work", "--json", check=True).stdout)
    (ball,) = doc["objects"]
    st = ball["stages"]["embed"]
    assert st["state"] == "skipped" and st["path"] is None, st
    assert st["why"].startswith("no weights: no weights for OpenCLIP ViT-B-32")
    assert "--clip-model ViT-B-32" not in st["why"]
    assert all(ball["stages"][s]["state"] == "done" for s in ("clean", "render", "fit"))
    table = cli("status", tmp_path / "lib.h5.work", check=True).stdout
    assert "skipped (no" in table
