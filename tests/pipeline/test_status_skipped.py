"""A library built without CLIP weights (embed.optional): ``status`` shows embed "skipped (no
weights)" with the reason, not "done" pointing at an embeddings file that does not exist; the
missing weights are said in one line, once per command (build, status, inspect), with what
still works and the fix; each status row stays one line. The build bar names only the stages
a mesh folder runs and counts a dropped object as dropped, not done."""

import json
import re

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


def _warnings(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if "no CLIP embeddings" in ln]


def _check_warning(line: str, where) -> None:
    assert line.startswith(f"priorlib: warning: {where}: no CLIP embeddings ("), line
    assert "no weights for OpenCLIP ViT-B-32/" in line
    assert "geometry retrieval still works (priorlib-map --retrieval geometry)" in line
    assert "--clip-weights PATH" in line
    assert "refused" not in line and "open_clip.create_model" not in line  # no how-to essay
    assert len(line) - len(str(where)) < 280, line  # the path aside (was ~500)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("noweights")
    from tests.conftest import run_cli

    src = tmp / "meshes"
    src.mkdir()
    m = trimesh.creation.icosphere(2, radius=0.1)
    m.visual.vertex_colors = np.tile([200, 120, 50, 255], (len(m.vertices), 1))
    m.export(src / "ball.ply")
    trimesh.creation.box(extents=[0.1, 0.1, 0.1]).export(src / "tinybox.ply")  # 8 vertices
    wf = tmp / "wf.yaml"
    wf.write_text(WF.replace("CACHE", str(tmp / "empty-cache")))
    lib = tmp / "lib.h5"
    res = run_cli("build", src, "-o", lib, "--workflow", wf, env={"HF_HUB_OFFLINE": "1"})
    assert res.returncode == 0, res.stderr
    return lib, res


@pytest.mark.slow
def test_build_says_no_weights_once_and_bar_names_the_mesh_stages(built):
    lib, res = built
    (warn,) = _warnings(res.stderr)
    _check_warning(warn, lib)
    bar = [ln for ln in re.split(r"[\r\n]", res.stderr) if "object [" in ln]
    assert bar, res.stderr
    assert all(ln.startswith("clean → render → fit → embed: ") for ln in bar), bar
    assert not any("frames" in ln or "synth" in ln for ln in bar), bar
    assert "2/2 object" in bar[-1] and "1 done, 1 dropped" in bar[-1], bar[-1]


@pytest.mark.slow
def test_status_skipped_embed_and_one_line_rows(built, cli):
    lib, _ = built
    work = lib.parent / "lib.h5.work"
    doc = json.loads(cli("status", work, "--json", check=True).stdout)
    ball = next(o for o in doc["objects"] if o["id"] == "ball")
    st = ball["stages"]["embed"]
    assert st["state"] == "skipped" and st["path"] is None, st
    assert st["why"].startswith("no weights for OpenCLIP ViT-B-32/"), st["why"]
    assert "--clip-model ViT-B-32" not in st["why"]
    assert all(ball["stages"][s]["state"] == "done" for s in ("clean", "render", "fit"))
    res = cli("status", work, check=True)
    rows = {oid: [ln for ln in res.stdout.splitlines() if f" {oid} " in ln] for oid in ("ball",)}
    assert len(rows["ball"]) == 1 and "skipped (no weights)" in rows["ball"][0], res.stdout
    (drop,) = [ln for ln in res.stdout.splitlines() if " tinybox " in ln]
    assert "dropped" in drop and "tiny: 8 vertices < 50" in drop
    assert "OpenCLIP" not in res.stdout  # the reason is said once, below the table
    (warn,) = _warnings(res.stderr)
    _check_warning(warn, work)


@pytest.mark.slow
def test_inspect_says_no_weights_once(built, cli):
    lib, _ = built
    res = cli("inspect", lib, check=True)
    assert "embeddings none" in res.stdout
    (warn,) = _warnings(res.stderr)
    _check_warning(warn, lib)
