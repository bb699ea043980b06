"""priorlib compare: evaluations side by side, means over the objects all runs reconstructed."""

from __future__ import annotations

import json


def _run(root, name, objects, missing=(), method=None, scene="scene", proto="seen"):
    """A priorlib-map-like folder with eval/metrics.json (and report.json when ``method``)."""
    d = root / name
    (d / "eval").mkdir(parents=True)
    objs = {
        k: {"accuracy_cm": a, "completion_cm": c, "cr_1cm": r1, "cr_5cm": r5}
        for k, (a, c, r1, r5) in objects.items()
    }
    doc = {
        "map_path": str(d),
        "scene_path": str(root / scene),
        proto: {"objects": objs, "missing": list(missing), "n_objects": len(objs)},
    }
    (d / "eval" / "metrics.json").write_text(json.dumps(doc))
    if method:
        (d / "report.json").write_text(json.dumps({"method": method}))
    return d


def test_means_over_common_objects(tmp_path, cli):
    """By hand: run a has objects 3, 4 (acc 1, 3); run b only 3 (acc 2) and misses 4. Over
    the common object {3}: a 1.00, b 2.00 — not a's mean over both (2.00), which would make
    the runs look equal."""
    a = _run(
        tmp_path, "a", {"3": (1.0, 2.0, 90.0, 100.0), "4": (3.0, 4.0, 50.0, 80.0)}, method="neural"
    )
    b = _run(tmp_path, "b", {"3": (2.0, 1.0, 80.0, 99.0)}, missing=["4"], method="tsdf")
    out = tmp_path / "cmp.md"
    res = cli("compare", a, b / "eval", "-o", out, check=True)
    md = out.read_text()
    assert "## seen: means over 1 common objects" in md
    assert "| a (neural) | 1.00 | 2.00 | 90.00 | 100.00 | 2 | 0 |" in md
    assert "| b (tsdf) | 2.00 | 1.00 | 80.00 | 99.00 | 1 | 1 |" in md
    assert "Not in the means, as not every run has them: 4 (not in b (tsdf))." in md
    # first, the runs that have every object, over all of them: a's mean over 3 and 4
    first = md.index("## seen, runs with every object: means over 2 common objects")
    assert first < md.index("## seen: means over 1 common objects")
    assert "| a (neural) | 2.00 | 3.00 | 70.00 | 90.00 | 2 | 0 |" in md[first:]
    assert "a (neural)" in res.stdout and "4 (not in b (tsdf))" in res.stdout


def test_refuses_runs_it_cannot_compare(tmp_path, cli):
    a = _run(tmp_path, "a", {"3": (1.0, 1.0, 1.0, 1.0)})
    other = _run(tmp_path, "o", {"3": (1.0, 1.0, 1.0, 1.0)}, scene="elsewhere")
    whole = _run(tmp_path, "w", {"3": (1.0, 1.0, 1.0, 1.0)}, proto="whole")
    res = cli("compare", a, other, "-o", tmp_path / "x.md")
    assert res.returncode == 2 and "different scenes" in res.stderr
    res = cli("compare", a, whole, "-o", tmp_path / "x.md")
    assert res.returncode == 2 and "share no evaluated protocol" in res.stderr
    res = cli("compare", a, tmp_path / "nothing")
    assert res.returncode == 2 and "no metrics.json" in res.stderr and "nothing" in res.stderr
    assert not (tmp_path / "x.md").exists()


def test_malformed_metrics_name_their_file(tmp_path, cli):
    a = _run(tmp_path, "a", {"3": (1.0, 1.0, 1.0, 1.0)})
    for name, text, msg in (
        ("list", "[1, 2]", "holds a list, not a dict"),
        ("noscene", json.dumps({"seen": {"objects": {}, "missing": []}}), "names no 'scene_path'"),
        (
            "objs",
            json.dumps({"scene_path": "s", "seen": {"objects": [1], "missing": []}}),
            "protocol 'seen' is malformed",
        ),
        ("num", json.dumps({"scene_path": "s", "whole": 5}), "protocol 'whole' is malformed"),
    ):
        d = tmp_path / name
        d.mkdir()
        (d / "metrics.json").write_text(text)
        res = cli("compare", a, d)
        assert res.returncode == 2, res.stderr
        assert f"{name}/metrics.json" in res.stderr and msg in res.stderr, res.stderr
