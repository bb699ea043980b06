"""``priorlib report``: one self-contained HTML page per library / map / comparison, opened in
headless Chromium (no console errors, every image decodes and is not blank, a screenshot)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.report.plots import bar_chart, line_plot
from tests.browsercheck import check_page, chromium
from tests.conftest import ROOT, run_cli
from tests.pipeline.reporthelpers import scene_library_sequence

SHOTS = (
    Path(os.environ.get("PRIORLIB_REPORT_SHOTS", ""))
    if os.environ.get("PRIORLIB_REPORT_SHOTS")
    else None
)
"""Where to keep the screenshots (the docs' are made with this set); else the test's tmp."""

STATIC = {"PRIORLIB_MODEL_VIEWER": "/nonexistent/model-viewer.min.js"}
"""The pages here without 3D views (tests/pipeline/test_report3d.py checks those)."""


def test_line_plot_maps_data_to_the_box_by_hand():
    # default 420 × 220: plot box x0 = 56, w = 350, y0 = 10, h = 172; y from 0 to 1
    svg = line_plot({"a": ([0, 10], [0, 1])}, "step", "loss")
    assert 'points="56.0,182.0 406.0,10.0"' in svg
    # log y: 1 → bottom, 100 → top, 10 half way; a non-positive value is left out
    svg = line_plot({"a": ([0, 1, 2, 3], [1, 10, 100, 0])}, "step", "loss", log_y=True)
    assert 'points="56.0,182.0 231.0,96.0 406.0,10.0"' in svg and "(log)" in svg
    assert line_plot({"a": ([0], [float("nan")])}, "x", "y") == ""


def test_bar_chart_heights_by_hand():
    # 460 × 230: box y0 = 10, h = 168; the axis ends 10 % above the largest value (2.2)
    svg = bar_chart(["acc"], {"r1": [2.0], "r2": [1.0]}, "cm")
    bars = re.findall(r'height="([\d.]+)" fill="#\w+"><title>([^<]*)</title>', svg)
    assert bars == [("152.7", "2"), ("76.4", "1")]  # 2 / 2.2 · 168, 1 / 2.2 · 168


def test_bar_chart_legend_fits_five_runs():
    """Five series: legend rows at y = 10 + 168 + 32 + 13 k (k = 0, 1, 2), the last at 236, so
    the picture is 230 + 13 = 243 high and every label lies inside it (the demo's five runs)."""
    svg = bar_chart(["acc", "comp"], {f"run{i}": [1.0, 2.0] for i in range(5)}, "cm")
    total = float(re.search(r'<svg[^>]*height="([\d.]+)"', svg).group(1))
    assert total == 243
    ys = [float(y) for y in re.findall(r'<text x="[\d.]+" y="([\d.]+)">run', svg)]
    assert sorted(ys) == [210, 210, 223, 223, 236] and max(ys) + 4 <= total


def test_bad_inputs_exit_2_naming_the_path(tmp_path):
    (tmp_path / "junk.h5").write_text("not hdf5")
    r = run_cli("report", tmp_path / "junk.h5", "-o", tmp_path / "r.html")
    assert r.returncode == 2 and "junk.h5" in r.stderr and "HDF5" in r.stderr
    r = run_cli("report", tmp_path, "-o", tmp_path / "r.html")
    assert r.returncode == 2 and "neither a library" in r.stderr
    r = run_cli("report", tmp_path / "nope", "-o", tmp_path / "r.html")
    assert r.returncode == 2 and "no such file" in r.stderr
    r = run_cli("report", tmp_path / "junk.h5", "-o", tmp_path / "r.txt")
    assert r.returncode == 2 and "must end in .html" in r.stderr
    assert not (tmp_path / "r.html").exists()


def _map(*args) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "online.mapping.cli", *map(str, args), "--quiet"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A real small library (built with a fast workflow) and two TSDF maps (two voxel sizes) of
    a sequence of the same scene, both scored."""
    root = tmp_path_factory.mktemp("report")
    scene, lib, seq = scene_library_sequence(root, steps=30)
    _map(seq, "-o", root / "fine", "--method", "tsdf", "--voxel", 0.01)
    _map(seq, "-o", root / "coarse", "--method", "tsdf", "--voxel", 0.02)
    for m in ("fine", "coarse"):
        run_cli(
            "evaluate",
            root / m,
            "--scene",
            scene,
            "--protocol",
            "whole",
            "seen",
            "--points",
            2000,
            "--quiet",
            check=True,
        )
    return root, lib


def _open(page: Path, shot_name: str, tmp_path: Path) -> dict:
    if chromium() is None:
        pytest.skip(
            "chromium is not installed (scripts/system_deps.sh --test installs the Debian "
            "package); the page cannot be opened in a browser"
        )
    shot = (SHOTS or tmp_path) / shot_name
    doc = check_page(page, shot, height=1600)
    assert doc["errors"] == [] and doc["console"] == [], (doc["errors"], doc["console"])
    assert doc["images"], "no image on the page"
    bad = [i for i in doc["images"] if not i["ok"] or i["blank"]]
    assert not bad, bad
    assert shot.stat().st_size > 10_000  # a real screenshot, not an empty page
    return doc


def _self_contained(text: str) -> None:
    """Nothing the page would load from elsewhere: every src / href is a data URI or #anchor."""
    refs = re.findall(r'(?:src|href)="([^"]*)"', text)
    assert all(r.startswith(("data:", "#")) for r in refs), [r for r in refs if r[:5] != "data:"]
    assert "<script" not in text  # the page runs nothing


@pytest.mark.slow
def test_library_report_in_a_browser(runs, tmp_path):
    root, lib = runs
    out = tmp_path / "lib.html"
    run_cli("report", lib, "-o", out, check=True, env=STATIC)
    text = out.read_text()
    _self_contained(text)
    from online.library import Library

    with Library(lib) as L:
        ids = L.ids
    assert ids
    for oid in ids:  # every object: a card with its thumbnail, contact sheet, curve, metrics
        assert f'id="{oid}"' in text
        for what in ("thumbnail", "contact sheet"):
            assert f'alt="{oid} {what}"' in text
    assert text.count("fit loss") == len(ids) and text.count("mesh vs source") == len(ids)
    for oid in ids:  # what the fit stage recorded is on the page
        fit = json.loads(
            (root / "lib.h5.work" / "objects" / oid / "fit" / "fit_report.json").read_text()
        )
        if fit.get("heldout"):
            assert f"depth MAE {fit['heldout']['depth_mae_cm']:.2f} cm" in text, oid
    rows = re.findall(r"<td>mesh vs source</td><td>([^<]*(?:<span[^>]*>[^<]*</span>)?)", text)
    assert len(rows) == len(ids), rows
    for oid, r in zip(ids, rows):  # metrics, or the fit's empty surface said as such
        done = json.loads(
            (root / "lib.h5.work" / "objects" / oid / "fit" / "done.json").read_text()
        )
        empty = done["summary"]["preview_faces"] == 0
        assert ("is empty" in r) if empty else ("CR@1cm" in r), (oid, r)
    assert "Dropped instances" in text and "tiny:" in text  # the scene's traps, with reasons
    doc = _open(out, "report_library.png", tmp_path)
    # thumbnail and contact sheet each, and a prior's render (and its source's) where it has a
    # surface
    renders = re.findall(r'alt="[^"]* (?:prior|source) render"', text)
    assert len(doc["images"]) == 2 * len(ids) + len(renders) and doc["svgs"] == len(ids)


@pytest.mark.slow
def test_map_and_compare_reports_in_a_browser(runs, tmp_path):
    root, _ = runs
    out = tmp_path / "map.html"
    run_cli("report", root / "fine", "-o", out, check=True, env=STATIC)
    text = out.read_text()
    _self_contained(text)
    assert "Map " in text and "Evaluation " in text and "time per frame" in text
    for proto in ("whole", "seen"):
        assert f"<h3>{proto}:" in text
    doc = _open(out, "report_map.png", tmp_path)
    turns = [i for i in doc["images"] if i["alt"].endswith("turntable")]
    assert turns and all(i["w"] == 4 * i["h"] for i in turns)  # four views side by side
    assert any(i["alt"] == "heat-map sheet" for i in doc["images"])

    out = tmp_path / "compare.html"
    run_cli("report", root / "fine" / "eval", root / "coarse", "-o", out, check=True, env=STATIC)
    text = out.read_text()
    _self_contained(text)
    assert "Comparison" in text and "fine (tsdf)" in text and "coarse (tsdf)" in text
    doc = _open(out, "report_compare.png", tmp_path)
    # coarse's time per frame, a bar chart per shared protocol, each run's heat-map colour bar
    assert text.count('class="plot colorbar"') == 2 and doc["svgs"] == 1 + 2 + 2
