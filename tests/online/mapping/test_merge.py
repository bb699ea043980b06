"""Tracks that ``--associate`` finds to be one object are merged, models too (issue 24 §1):
``ObjectTSDF.merge`` (weighted means of the voxels), ``ObjectMapper.merge`` (the real
keyframes move), and the association's fold reaching the mapper through
:class:`online.mapping.labelling.Labelling`.

The split is made by hand: the bunny (id 1) of the two-object scene is masked by its left
third in the first frames and by the rest in the next ones — two surfaces with (almost) no
common cells, so two tracks — and whole after that, which folds the younger track into the
older."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from online.mapping.associate import AssociateConfig
from online.mapping.labelling import Labelling
from online.mapping.tsdf import ObjectTSDF, TSDFConfig
from tests.online.mapping.scenes import _left_third


def _split(frames, a: int = 4, b: int = 8):
    """The frames with the bunny cut: its left third before ``a``, the other two thirds from
    ``a`` to ``b``, whole after; the cow (id 2) as it is."""
    out = []
    for k, f in enumerate(frames):
        inst = f.instances.copy()
        left = _left_third(f.instances) == 1
        if k < a:
            inst[(f.instances == 1) & ~left] = 0
        elif k < b:
            inst[left] = 0
        out.append(replace(f, instances=inst))
    return out


def _same_mesh(a, b) -> None:
    assert len(a.vertices) == len(b.vertices) > 100
    np.testing.assert_allclose(a.vertices, b.vertices, atol=1e-6)
    np.testing.assert_array_equal(a.faces, b.faces)


def test_tsdf_merge_equals_fusing_both_tracks_frames_into_one(scene):
    """Frames 0-3 fused as id 1, frames 4-7 as id 5, then merge(1, 5): the same volume (so the
    same mesh, colours too) as frames 0-7 fused as id 1 — a voxel's weighted mean over two
    volumes is its running mean over both sets of frames (weights count observations)."""
    _, frames = scene
    cfg = TSDFConfig(voxel=0.005)
    one, two = ObjectTSDF(cfg), ObjectTSDF(cfg)
    for k, f in enumerate(frames[:8]):
        one.add_frame(f)
        two.add_frame(f if k < 4 else replace(f, instances=np.where(f.instances == 1, 5, 0)))
    assert two.frames[1] == 4 and two.frames[5] == 4
    two.merge(1, 5)
    assert 5 not in two.volumes and two.frames[1] == 8
    _same_mesh(one.mesh(1), two.mesh(1))
    np.testing.assert_allclose(
        one.mesh(1).visual.vertex_colors, two.mesh(1).visual.vertex_colors, atol=1
    )
    np.testing.assert_allclose(two.bounds[1][0], one.bounds[1][0], atol=1e-6)
    two.merge(1, 7)  # a track it never fused: nothing to do
    three = ObjectTSDF(cfg)  # the older track never fused (too small): the younger becomes it
    for f in frames[4:8]:
        three.add_frame(replace(f, instances=np.where(f.instances == 1, 5, 0)))
    three.merge(1, 5)
    assert three.ids == [1] and three.frames[1] == 4


def test_a_split_object_folds_and_its_map_keeps_every_frame(scene):
    """The association makes two tracks of the bunny's two parts (frames 0-3, 4-7) and folds
    the younger into the older at frame 8, where the whole bunny is seen: the run merges their
    volumes, so the one object has the parts' frames too — its mesh is the mesh of the same
    masks fused under one id, and its log lists all 14 frames."""
    _, frames = scene
    cut = _split(frames[:14])
    labels = Labelling(associate=AssociateConfig(refine=0, planes=False))
    tsdf, log, pairs = ObjectTSDF(TSDFConfig(voxel=0.005)), {}, []
    relabelled = []
    for n, f in enumerate(cut):
        g = labels(n, f)
        pairs += labels.merge(tsdf, log)
        relabelled.append(g)
        for iid in tsdf.add_frame(g)["observed"]:
            log.setdefault(iid, {"frames": [], "keyframes": [], "restarts": 0, "prior": []})
            log[iid]["frames"].append(n)
    assert len(pairs) == 1, labels.assoc.summary()
    keep, gone = pairs[0]
    assert keep < gone and gone not in tsdf.volumes and gone not in log
    assert log[keep]["frames"] == list(range(14)) and log[keep]["merged"] == [f"obj_{gone:04d}"]
    # every bunny pixel went to keep or gone, so the merged volume is the one-id fusion
    for g, f in zip(relabelled, cut):
        assert set(np.unique(g.instances[f.instances == 1])) <= {keep, gone}
    same = ObjectTSDF(TSDFConfig(voxel=0.005))
    for f in cut:
        same.add_frame(f)
    _same_mesh(same.mesh(1), tsdf.mesh(keep))
    s = labels.assoc.summary()
    assert s["dropped"] == {str(gone): f"merged into obj_{keep:04d} (the same surface)"}
    assert {f for f, _ in s["segments"][f"obj_{keep:04d}"]} == set(range(14))
    assert labels.strips.frames(keep)[0] == 0 and gone not in labels.strips._kept


def test_mapper_merge_moves_the_real_keyframes(scene):
    """``ObjectMapper.merge``: the kept track takes the other's keyframes (world poses kept,
    ray pools in its box, which grows to hold their points), frames seen and bounds; the
    merged track leaves the mapper and the kept one goes on."""
    from online.camera import backproject_depth
    from online.mapping.config import KeyframeConfig
    from online.mapping.mapper import MapperConfig, ObjectMapper
    from online.model.config import FitConfig

    _, frames = scene
    cfg = MapperConfig(
        keyframes=KeyframeConfig(every=2), fit=FitConfig(rays=256, holdout_views=0, backend="cpu")
    )
    m = ObjectMapper(cfg)
    cut = _split(frames[:8])
    for k, f in enumerate(cut):
        m.add_frame(
            f if k < 4 else replace(f, instances=np.where(f.instances == 1, 9, f.instances))
        )
    k_views = [v for v, _ in m.tracks[1].keyframes]
    g_views = [v for v, _ in m.tracks[9].keyframes]
    seen = m.tracks[1].frames_seen + m.tracks[9].frames_seen
    m.merge(1, 9)
    t = m.tracks[1]
    assert 9 not in m.tracks and t.frames_seen == seen and 9 in t.merged
    views = [v for v, _ in t.keyframes]
    assert len(views) == len(k_views) + len(g_views)
    for v, r in zip(views[len(k_views) :], g_views):
        np.testing.assert_allclose(v.T_world_cam, r.T_world_cam, atol=1e-12)
    lo, hi = t.model.box_min, t.model.box_max
    for v in views:
        pts = backproject_depth(np.where(v.mask[0], v.depth[0], 0.0), v.K[0], v.T_world_cam[0])
        assert ((pts >= lo - 1e-6) & (pts <= hi + 1e-6)).all(1).mean() > 0.99
    steps = t.steps
    m.add_frame(frames[8])
    assert t.steps > steps and m.costs(1)["merged_steps"] == {"9": m.tracks[1].merged[9]}


def test_priors_are_tried_for_confirmed_tracks_only(monkeypatch, tmp_path):
    """With ``--associate``, a track is tried for a prior once it is confirmed (seen in
    ``min_frames`` = 3 frames), first in the frame that confirms it, keyframe or not, then on
    its keyframes; a blob seen in one frame is never tried. The search here records its calls
    (the mapping loop is what is tested, not retrieval)."""
    from online.mapping import run as run_mod
    from online.mapping.config import KeyframeConfig, MapperConfig, PriorsConfig, RunConfig
    from online.mapping.priors import PriorSearch
    from online.model.config import FitConfig
    from tests.online.mapping.scenes import _sequence, four_meshes

    frames = _sequence(four_meshes()[:2], 8)
    blob = frames[1].instances.copy()
    ys, xs = np.nonzero((frames[1].instances == 0) & (frames[1].depth > 0))
    blob[ys[:400], xs[:400]] = 77  # a spurious blob in frame 1 only
    frames[1] = replace(frames[1], instances=blob)
    calls = []

    def search(iid, frame, entry):
        calls.append((iid, len(calls)))
        return None

    monkeypatch.setattr(run_mod, "prior_search", lambda cfg: PriorSearch(search, tries=3))

    class Seq(list):
        def number(self, i):
            return i

    mapper_cfg = MapperConfig(
        steps_per_frame=1,
        keyframes=KeyframeConfig(every=4),
        fit=FitConfig(rays=64, holdout_views=0, backend="cpu"),
    )
    cfg = RunConfig(
        sequence=tmp_path,
        out=tmp_path / "out",
        mapper=mapper_cfg,
        associate=AssociateConfig(refine=0, planes=False),
        priors=PriorsConfig(library=tmp_path / "lib.h5"),
        quiet=True,
    )
    seq = Seq(frames)
    log, _, _ = run_mod.map_frames(
        cfg, seq, list(range(8)), run_mod.METHODS["neural"].make(mapper_cfg)
    )
    tried = {iid: [e["frame"] for e in o["prior"]] for iid, o in log.items()}
    # tracks 1, 2 from frame 0: confirmed at frame 2 (not a keyframe), keyframes 0, 4 → 2, 4
    assert tried[1] == [2, 4] and tried[2] == [2, 4], tried
    assert 3 not in log and 3 not in {i for i, _ in calls}  # the blob: dropped, never tried
