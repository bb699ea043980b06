"""The mapper's keyframe protocol (per-frame or per-object counting, pruning) and an online
background box (no look-ahead), on small hand-made frames whose keyframes can be worked out by
hand. Frames carry their number in their colour (uint8 value = frame), so a stored keyframe
says which frame it is."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from online.mapping.config import BackgroundConfig, KeyframeConfig
from online.mapping.mapper import BACKGROUND, MapperConfig, ObjectMapper
from online.model.config import FitConfig
from online.sequences.frame import Frame
from tests.maphelpers import assert_map_ran

H, W = 24, 32
K = np.array([[40.0, 0.0, 15.5], [0.0, 40.0, 11.5], [0.0, 0.0, 1.0]])


def _frame(f: int, ids=(1,), bg_depth: float = 2.0):
    """Frame f: object ids side by side (10×12 pixels at 1 m), background at
    ``bg_depth``, colour f / 255."""
    depth = np.full((H, W), bg_depth, np.float32)
    inst = np.zeros((H, W), np.int64)
    for j, iid in enumerate(ids):
        inst[6:18, 2 + 13 * j : 12 + 13 * j] = iid
    depth[inst > 0] = 1.0
    color = np.full((H, W, 3), f / 255.0, np.float32)
    return Frame(color, depth, inst, K, np.eye(4))


def _kept(mapper, iid):
    """The frame numbers of a track's keyframes, in buffer order."""
    return [int(v.color[0, 0, 0, 0]) for v, _ in mapper.tracks[iid].keyframes]


def _mapper(**kw):
    fit = FitConfig(rays=64, holdout_views=0, backend="cpu")
    return ObjectMapper(MapperConfig(steps_per_frame=0, fit=fit, **kw))


@pytest.mark.parametrize("count, expect", [("frame", [3, 4, 8]), ("object", [3, 7, 11])])
def test_keyframes_counted_per_frame_or_per_object(count, expect):
    """Object 1 is seen in frames 0–11, object 2 from frame 3 on; every 4th is a keyframe.
    Counting frames of the stream (priorlib's default), object 2 keyframes its first frame (3),
    then frames 4 and 8; counting its own observations (vMAP), observations 0, 4, 8 = frames
    3, 7, 11. Object 1 starts at frame 0: frames 0, 4, 8 either way."""
    m = _mapper(keyframes=KeyframeConfig(every=4, count=count))
    for f in range(12):
        m.add_frame(_frame(f, (1, 2) if f >= 3 else (1,)))
    assert _kept(m, 1) == [0, 4, 8]
    assert _kept(m, 2) == expect


def test_background_keyframes_count_its_own_observations():
    """The background (every 3rd, per object) first seen in frame 2 (frames 0–1 show no
    background: the object fills the image) keyframes frames 2, 5, 8."""
    m = _mapper(
        keyframes=KeyframeConfig(count="object"),
        background=BackgroundConfig(
            enabled=True, keyframe_every=3, box=((-5.0, -5.0, 0.0), (5.0, 5.0, 5.0))
        ),
    )
    for f in range(10):
        fr = _frame(f)
        inst = np.ones_like(fr.instances) if f < 2 else fr.instances
        depth = np.where(inst > 0, 1.0, fr.depth).astype(np.float32)
        m.add_frame(replace(fr, depth=depth, instances=inst))
    assert _kept(m, BACKGROUND) == [2, 5, 8]


def test_pruning_oldest_but_first_or_random_but_the_two_newest():
    """Every frame a keyframe, at most 3 kept. ``oldest``: after frame f the buffer is
    [0, f − 1, f]. ``random`` (vMAP): the two newest always stay, and the first may go."""
    m = _mapper(keyframes=KeyframeConfig(every=1, max=3))
    for f in range(8):
        m.add_frame(_frame(f))
        if f >= 2:
            assert _kept(m, 1) == [0, f - 1, f]
    first_dropped = []
    for seed in range(4):
        m = _mapper(keyframes=KeyframeConfig(every=1, max=3, prune="random"), seed=seed)
        for f in range(8):
            m.add_frame(_frame(f))
            kept = _kept(m, 1)
            assert len(kept) == min(f + 1, 3) and kept[-2:] == [max(f - 1, 0), f][-len(kept[-2:]) :]
            assert kept == sorted(kept)
        first_dropped.append(0 not in kept)
    assert any(first_dropped)


def test_a_bad_keyframe_policy_is_refused():
    from online.configs import from_dict

    with pytest.raises(ValueError, match="keyframe_prune"):
        from_dict(MapperConfig, {"keyframe_prune": "newest"})


def _small(tmp_path) -> str:
    """A mapper config with a small background model and no distillation on box growth."""
    p = tmp_path / "small.yaml"
    p.write_text("transfer_steps: 0\nbackground: {model: {log2_table_size: 10, hidden: 16}}\n")
    return str(p)


def test_the_background_box_never_reads_a_later_frame(tmp_path, monkeypatch):
    """priorlib-map --background reads each frame once, in order, when it maps it (before, the
    box came from percentiles over the whole sequence). Frame 3's background is 4× farther:
    the box grown online holds it at the end, and after frames 0–2 it did not."""
    from online.mapping import cli as mapcmd
    from online.mapping import run
    from online.sequences import VmapReplicaSequence, write_vmap_replica

    frames = [_frame(f, bg_depth=8.0 if f == 3 else 2.0) for f in range(4)]
    seq = tmp_path / "seq"
    write_vmap_replica(seq, frames)
    reads = []

    class Recording(VmapReplicaSequence):
        def __getitem__(self, i):
            reads.append(("frame", i))
            return super().__getitem__(i)

        def depth_frame(self, i):
            reads.append(("depth", i))
            return super().depth_frame(i)

    monkeypatch.setattr(run, "open_sequence", lambda path, layout, K=None, **kw: Recording(path))
    out = tmp_path / "map"
    args = [
        "--background",
        "--rays",
        "64",
        "--steps-per-frame",
        "1",
        "--quiet",
        "--device",
        "cpu",
        "--voxel",
        "0.05",
        "--background-voxel",
        "0.25",
        "--config",
        _small(tmp_path),
    ]
    assert_map_ran(mapcmd.main([str(seq), "-o", str(out), "--max-frames", "3", *args]), out)
    assert reads == [("frame", i) for i in range(3)]
    import json

    box3 = json.loads((out / "report.json").read_text())["background"]["box"]
    reads.clear()
    assert_map_ran(mapcmd.main([str(seq), "-o", str(out), *args]), out)
    assert reads == [("frame", i) for i in range(4)]
    box4 = json.loads((out / "report.json").read_text())["background"]["box"]
    assert box3[1][2] < 7.0 < 8.0 <= box4[1][2], (box3, box4)


def test_a_given_background_box_is_used_as_is(tmp_path):
    from online.mapping.cli import main
    from online.sequences import write_vmap_replica

    seq = tmp_path / "seq"
    write_vmap_replica(seq, [_frame(f) for f in range(2)])
    out = tmp_path / "map"
    rc = main(
        [
            str(seq),
            "-o",
            str(out),
            "--background",
            "--rays",
            "64",
            "--steps-per-frame",
            "0",
            "--quiet",
            "--config",
            _small(tmp_path),
            "--voxel",
            "0.05",
            "--background-voxel",
            "0.25",
            "--background-box",
            "-3",
            "-3",
            "0",
            "3",
            "3",
            "4",
        ]
    )
    assert_map_ran(rc, out)
    import json

    box = json.loads((out / "report.json").read_text())["background"]["box"]
    assert box == [[-3.0, -3.0, 0.0], [3.0, 3.0, 4.0]]
    assert main([str(seq), "-o", str(out), "--background-box", "0", "0", "0", "1", "-1", "1"]) == 2


def test_keyframes_keep_the_depth_the_occluder_rule_needs():
    """A keyframe of object 1 keeps the depth its mask-0 pixels measured (object 2 at 1 m, the
    background at 2 m): under ``free_space="to_depth"`` (the paper profile) its pool bounds
    mask-0 rays by it; the object's own rays are unchanged."""
    fit = FitConfig(rays=64, holdout_views=0, backend="cpu", free_space="to_depth")
    m = ObjectMapper(MapperConfig(steps_per_frame=1, fit=fit))
    m.add_frame(_frame(0, (1, 2)))
    view, pool = m.tracks[1].keyframes[0]
    d = view.depth[0]
    assert (d[view.mask[0]] == 1.0).all() and set(np.unique(d[~view.mask[0]])) <= {1.0, 2.0}
    assert pool.free_margin == 0.05 and pool.n_free > 0
    assert set(np.unique(pool.free_depth)) <= {1.0, 2.0}
