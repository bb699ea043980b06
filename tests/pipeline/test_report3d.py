"""``priorlib report``'s 3D views and pictures of the priors: the learned prior rendered beside
its source mesh, ``<model-viewer>`` elements (the vendored script and the GLBs inlined) that
upgrade and draw in headless Chromium, the fallback without the script, the heat maps' colour
bar, the contact sheet's labels and the reference figures."""

from __future__ import annotations

import base64
import io
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.report import legends, viewer
from tests.browsercheck import chromium
from tests.conftest import ROOT, run_cli
from tests.pipeline.reporthelpers import TEST_MODEL, scene_library_sequence
from tests.viewercheck import check_viewers, problems

SHOTS = (
    Path(os.environ["PRIORLIB_REPORT_SHOTS"]) if os.environ.get("PRIORLIB_REPORT_SHOTS") else None
)
"""Where to keep the screenshot (``docs/images`` for the docs'); else the test's tmp."""


def test_heat_bar_stops_are_the_heat_maps_colours(tmp_path):
    from pipeline.evaluation.objects import error_colors

    ramp = error_colors(np.array([0.0, 0.01, 0.02, 0.05]), vmax=0.02)
    assert np.allclose(ramp[:3], legends.HEAT_STOPS, atol=1e-3) and np.allclose(ramp[3], ramp[2])
    (tmp_path / "sheet.json").write_text(json.dumps({"heat_max_m": 0.03}))
    svg = legends.heat_bar(tmp_path)
    assert [t for t in re.findall(r">([^<>]*cm)</text>", svg)] == ["0 cm", "1.5 cm", "≥ 3 cm"]
    # 420 wide: the bar runs from x 10 to 410, the middle tick at 210
    assert 'x1="210.0"' in svg and 'stop-color="rgb(59,76,192)"' in svg
    (tmp_path / "sheet.json").unlink()
    assert "no sheet.json" in legends.heat_bar(tmp_path)


def test_contact_sheet_labels_fit_its_layout(tmp_path):
    from PIL import Image

    for n, t in ((6, 20), (8, 32), (1, 16)):
        rows = -(-n // 4)
        w, h = 4 * (3 * t + 4) + 3 * 6, rows * t + (rows - 1) * 2  # contact_sheet's formula
        assert legends.sheet_tile(w, h, n) == t
        sheet = np.random.default_rng(n).integers(0, 255, (h, w, 3), np.uint8)
        Image.fromarray(sheet).save(tmp_path / "s.png")
        out = legends.labelled_sheet(tmp_path / "s.png", n)
        assert out.shape == (h + rows * 14, w, 3)
        assert (out[14 : 14 + t] == sheet[:t]).all()  # the first row moved under its labels
        assert (out[:14] != 255).any()  # text drawn in the strip
    assert legends.sheet_tile(100, 40, 6) is None  # not a sheet of 6 views


def test_glb_for_the_viewer_is_decimated_matte_and_linear():
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=4)  # 5120 faces
    mesh.visual.vertex_colors = np.tile([188, 64, 0, 255], (len(mesh.vertices), 1)).astype(np.uint8)
    uri, faces, size = viewer.glb_data_uri(mesh, max_faces=1000)
    assert uri.startswith("data:model/gltf-binary;base64,") and faces <= 1000
    data = base64.b64decode(uri.split(",", 1)[1])
    assert len(data) == size
    back = trimesh.load(io.BytesIO(data), file_type="glb", force="mesh")
    assert len(back.faces) == faces and faces > 500
    assert np.allclose(back.extents, mesh.extents, atol=0.05)
    n = int.from_bytes(data[12:16], "little")
    gltf = json.loads(data[20 : 20 + n])
    binary = data[20 + n + 8 :]
    acc = gltf["accessors"][gltf["meshes"][0]["primitives"][0]["attributes"]["COLOR_0"]]
    view = gltf["bufferViews"][acc["bufferView"]]
    assert acc["componentType"] == 5121 and acc["type"] == "VEC4"  # uint8 RGBA
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    rgba = np.frombuffer(binary[start : start + 4 * acc["count"]], np.uint8).reshape(-1, 4)
    # sRGB 188 -> linear 128, 64 -> 13: glTF's COLOR_0 is linear
    assert np.abs(rgba[:, :3].astype(int) - [128, 13, 0]).max() <= 2
    assert gltf["materials"][0]["pbrMetallicRoughness"]["metallicFactor"] == 0.0


def test_without_the_script_the_reason_says_how_to_get_it(tmp_path, monkeypatch):
    monkeypatch.delenv(viewer.ENV, raising=False)
    monkeypatch.setattr(sys, "prefix", str(tmp_path))  # a venv without the vendored script
    text, why = viewer.load_script()
    js = tmp_path / "share" / "priorlib" / "js"
    assert text is None and f"bash scripts/vendor_js.sh {js}" in why and "\n" not in why
    (js / "model-viewer").mkdir(parents=True)
    (js / "model-viewer" / "model-viewer.min.js").write_text("customElements.define('x', 1)")
    assert viewer.load_script() == ("customElements.define('x', 1)", "")
    (js / "model-viewer" / "model-viewer.min.js").write_text("a = '</script>'")
    assert viewer.load_script()[0] is None  # cannot be inlined


@pytest.fixture(scope="module")
def scored(tmp_path_factory):
    """A real small library whose priors have a surface (200 fit steps), a sequence of its scene
    mapped with the library's priors (oracle), scored against the scene."""
    root = tmp_path_factory.mktemp("report3d")
    _, lib, _ = scene_library_sequence(root, steps=200)
    env = TEST_MODEL
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "online.mapping.cli",
            root / "seq",
            "-o",
            root / "map",
            "--library",
            lib,
            "--oracle-priors",
            "--rays",
            "512",
            "--steps-per-frame",
            "2",
            "--quiet",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=900,
        env={**os.environ, **env},
    )
    assert proc.returncode == 0, proc.stderr
    run_cli(
        "evaluate",
        root / "map",
        "--scene",
        root / "scene",
        "--protocol",
        "whole",
        "seen",
        "--points",
        2000,
        "--quiet",
        check=True,
    )
    return root, lib


def _script() -> Path:
    path = viewer.script_path()
    if not path.is_file():
        pytest.skip(f"{path}: no model-viewer (bash scripts/vendor_js.sh {path.parents[1]})")
    return path


@pytest.mark.slow
def test_report_3d_views_draw_in_a_browser(scored, tmp_path):
    root, lib = scored
    if chromium() is None:
        pytest.skip("chromium is not installed (scripts/system_deps.sh installs it)")
    env = {viewer.ENV: str(_script())}
    out = tmp_path / "report.html"
    r = run_cli("report", lib, root / "map", "-o", out, "--viewer-faces", 3000, check=True, env=env)
    assert "no interactive 3D views" not in r.stderr
    text = out.read_text()
    # self-contained: one script, the vendored one; every src a data URI
    assert text.count("<script") == 1 and 'id="model-viewer-js"' in text
    markup = re.sub(r"<script[^>]*>.*?</script>", "", text, flags=re.S)  # the page, not the JS
    refs = re.findall(r'(?:src|href)="([^"]*)"', markup)
    assert refs and all(s.startswith(("data:", "#")) for s in refs), refs
    from online.library import Library

    with Library(lib) as L:
        ids = L.ids
    for oid in ids:  # the prior's own render beside the source's, both in 3D
        for what in ("prior render", "source render"):
            assert f'alt="{oid} {what}"' in text, (oid, what)
        assert f'alt="{oid} prior 3D view"' in text and f'alt="{oid} source 3D view"' in text
    rep = json.loads((root / "map" / "report.json").read_text())
    mapped = [k for k, o in rep["objects"].items() if k != "background"]
    acc = [k for k in mapped if any(p.get("accepted") for p in rep["objects"][k]["prior"] or [])]
    assert acc, "no prior accepted: the fixture no longer shows the prior / map / truth row"
    for k in acc:  # prior, map and ground truth side by side
        for what in (f"prior {k}", "map", "ground truth"):
            assert f'alt="{k} {what}' in text, (k, what)
    assert "colorbar" in text and "make demo, scratch" in text and "↓" in text
    assert "view 0 colour" not in text  # the labels are drawn into the picture, not text
    shot = (SHOTS or tmp_path) / "report.png"
    doc = check_viewers(out, shot, height=1400)
    assert problems(doc) == [], problems(doc)
    assert len(doc["viewers"]) == 2 * len(ids) + 3 * len(acc)
    assert all(v["canvas"] and v["drawn"] > 0.02 for v in doc["viewers"]), doc["viewers"]
    assert shot.stat().st_size > 20_000


@pytest.mark.slow
def test_report_without_the_viewer_script_keeps_its_pictures(scored, tmp_path):
    root, lib = scored
    out = tmp_path / "report.html"
    env = {viewer.ENV: str(tmp_path / "missing" / "model-viewer.min.js")}
    r = run_cli("report", lib, root / "map", "-o", out, check=True, env=env)
    lines = [ln for ln in r.stderr.splitlines() if "3D" in ln]
    assert len(lines) == 1 and "PRIORLIB_MODEL_VIEWER names" in lines[0], r.stderr
    text = out.read_text()
    assert "<script" not in text and "<model-viewer" not in text
    assert "no interactive 3D views" in text and "prior render" in text
