"""priorlib-map's summary names every instance it saw but did not map, and why (an instance
under ``min_pixels`` with its pixel count, an ignored id); report.json's ``not_mapped`` holds
the same. Real frames (the mapper tests' ray-cast bunny and cow), the real TSDF method."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np

from tests.maphelpers import map_argv
from tests.online.mapping.scenes import _meshes, _sequence


def _relabel(frame, iid: int, n: int, new: int):
    """``frame`` with ``n`` of instance ``iid``'s pixels with depth given id ``new``."""
    inst = np.array(frame.instances, copy=True)
    ys, xs = np.nonzero((inst == iid) & (frame.depth > 0))
    inst[ys[:n], xs[:n]] = new
    return replace(frame, instances=inst)


def test_summary_lists_the_instances_not_mapped(tmp_path, capsys):
    from online.mapping.cli import main
    from online.sequences import write_vmap_replica

    frames = _sequence(_meshes(), 3)
    # instance 3: 20 pixels of the bunny in every frame (under min_pixels 100); 5: ignored
    frames = [_relabel(_relabel(f, 1, 20, 3), 2, 150, 5) for f in frames]
    write_vmap_replica(tmp_path / "seq", frames)
    out = tmp_path / "out"
    argv = map_argv(tmp_path / "seq", out, "--method", "tsdf", "--ignore", 5, K=frames[0].K)
    assert main(argv) == 0
    stdout = capsys.readouterr().out
    lines = stdout.splitlines()
    i = lines.index("2 instances seen but not mapped:")
    assert lines[i + 1 : i + 3] == [
        "  obj_0003: at most 20 pixels with depth in a frame, under min_pixels 100",
        "  obj_0005: ignored (--ignore)",
    ], stdout
    doc = json.loads((out / "report.json").read_text())
    assert sorted(doc["objects"]) == ["obj_0001", "obj_0002"]
    assert doc["not_mapped"] == {
        "obj_0003": "at most 20 pixels with depth in a frame, under min_pixels 100",
        "obj_0005": "ignored (--ignore)",
    }


def test_a_run_that_maps_everything_says_nothing_more(tmp_path, capsys):
    """... and without --quiet, the mesh extraction after mapping has its own bar."""
    from online.mapping.cli import main
    from online.sequences import write_vmap_replica

    frames = _sequence(_meshes(), 2)
    write_vmap_replica(tmp_path / "seq", frames)
    out = tmp_path / "out"
    argv = map_argv(tmp_path / "seq", out, "--method", "tsdf", K=frames[0].K)
    argv.remove("--quiet")
    assert main(argv) == 0
    res = capsys.readouterr()
    assert "not mapped" not in res.out
    bars = res.err.replace("\r", "\n").splitlines()
    assert any(ln.startswith("meshes: 100%") and "2/2 object" in ln for ln in bars), res.err
    assert json.loads((out / "report.json").read_text())["not_mapped"] == {}
