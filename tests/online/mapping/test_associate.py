"""online.mapping.associate: persistent ids from a simulated segmenter's per-frame masks.

The scene: pymeshlab's bunny and cow and two trimesh primitives (a box, a cylinder) standing
apart, ray cast by Open3D from a camera circling them. The "segmenter" is the ground truth
made bad as real ones are: new random ids every frame, 10 % of masks missed, a spurious blob
in 5 % of frames, every mask eroded or dilated by a pixel. Maps are Open3D TSDF volumes."""

from __future__ import annotations

import numpy as np
import pytest

from online.mapping.associate import AssociateConfig, Associator, cell_keys
from tests.online.mapping.scenes import (
    _sequence,
    four_meshes,
    fuse_tsdf,
    merged,
    on_floor_scene,
    only_tracks,
    segmenter,
    track_votes,
)


@pytest.fixture(scope="module")
def four():
    meshes = four_meshes()
    return meshes, _sequence(meshes, 40)


def _completion(mesh, gt) -> float:
    from pipeline.evaluation.metrics import surface_metrics

    return surface_metrics(mesh, gt)["completion_cm"]


def test_cell_keys_by_hand():
    """2 cm cells: (0.001, 0.001, 0.001) and (0.019, 0, 0) share cell (0, 0, 0); (-0.001, ...)
    is cell (-1, 0, 0); keys are unique and sorted."""
    k = cell_keys(np.array([[0.001, 0.001, 0.001], [0.019, 0.0, 0.0], [-0.001, 0.0, 0.0]]), 0.02)
    assert len(k) == 2
    b = 1 << 20
    assert list(k) == sorted([(b - 1) << 42 | b << 21 | b, b << 42 | b << 21 | b])


def test_one_mask_seen_twice_is_one_track_and_a_neighbour_is_another(four):
    """By hand: the same frame twice under different ids gives one track (every cell of the
    second sighting is the track's: score 1); a frame whose masks are swapped keeps each
    object's track (Hungarian on the shares, not the ids)."""
    _, frames = four
    from dataclasses import replace

    f = frames[0]
    a = Associator(AssociateConfig(refine=0, planes=False))  # the masks as given
    r1 = a(replace(f, instances=np.where(f.instances > 0, f.instances + 100, 0)))
    swapped = f.instances.copy()
    swapped[f.instances == 1], swapped[f.instances == 2] = 2, 1
    r2 = a(replace(f, instances=swapped))
    for true in np.unique(f.instances[f.instances > 0]):
        m = f.instances == true
        assert len(np.unique(r1.instances[m])) == 1
        np.testing.assert_array_equal(r1.instances[m], r2.instances[m])
    assert len(a.tracks) == len(np.unique(f.instances[f.instances > 0]))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_segmenters_masks_map_each_object_once(four, seed):
    """Every object the ground-truth-mask map has is exactly one kept track (no duplicates),
    at most one spurious track kept, and each object's completion within 10 % of the
    ground-truth-mask map's (and within 0.05 cm for maps under 0.5 cm)."""
    meshes, frames = four
    noisy, truth = segmenter(frames, seed)
    assoc = Associator(AssociateConfig())
    relabelled = merged([assoc(f) for f in noisy], assoc.aliases())
    drop = assoc.dropped()
    kept = [t for t in assoc.tracks if t not in drop]
    # which true object each kept track is: the majority of the true ids under its pixels
    votes = track_votes(frames, relabelled, kept)
    owner = {t: max(v, key=v.get) for t, v in votes.items()}
    gt_map = fuse_tsdf(frames)
    gt_objects = [i for i in (1, 2, 3, 4) if len(gt_map.mesh(i).faces)]
    assert len(gt_objects) == 4
    per_object = {i: [t for t, o in owner.items() if o == i] for i in gt_objects}
    assert all(len(ts) == 1 for ts in per_object.values()), (per_object, assoc.summary())
    spurious = [t for t, o in owner.items() if o not in gt_objects]
    assert len(spurious) <= 1, assoc.summary()
    ours = fuse_tsdf([only_tracks(r, kept) for r in relabelled])
    for i in gt_objects:
        (t,) = per_object[i]
        c_gt = _completion(gt_map.mesh(i), meshes[i - 1])
        c_us = _completion(ours.mesh(t), meshes[i - 1])
        assert c_us <= max(1.1 * c_gt, c_gt + 0.05), (i, c_gt, c_us)


def test_a_second_piece_joins_its_track_and_a_blob_seen_once_is_dropped(on_floor):
    """Frame 2 gives the left third of object 1 a second id: one piece takes object 1's track
    (Hungarian), the other lies inside it (share >= ``inside``) and joins it, so object 1's
    pixels carry one id. Frame 3 adds a blob on the floor, where no object was: a track seen
    in 1 frame, left out of the map with that reason."""
    from dataclasses import replace

    from tests.online.mapping.scenes import _left_third

    _, frames = on_floor
    a = Associator(AssociateConfig(min_frames=3, refine=0, planes=False))  # masks as given
    out = []
    for k, f in enumerate(frames[:6]):
        inst = f.instances.copy()
        if k == 2:
            inst[(_left_third(f.instances) == 1)] = 99
        if k == 3:
            floor = (f.instances == 0) & (f.depth > 0)
            ys, xs = np.nonzero(floor)
            inst[ys[:300], xs[:300]] = 77
        out.append(a(replace(f, instances=inst)))
    assert len(np.unique(out[2].instances[frames[2].instances == 1])) == 1
    s = a.summary()
    assert s["frames"] == 6 and s["tracks"] == 5 and len(s["kept"]) == 4, s
    ((gone, why),) = s["dropped"].items()
    assert (out[3].instances == int(gone)).sum() == 300
    assert why == "seen in 1 frame < associate.min_frames 3"
    with pytest.raises(ValueError, match="associate.min_score"):
        AssociateConfig(min_score=0.0)


@pytest.fixture(scope="module")
def on_floor():
    """The four objects above a floor quad (rendered as id 5, made 0 in the ground truth)."""
    return on_floor_scene()


@pytest.mark.parametrize("radius", [0.55, 0.75])
def test_no_masks_geometric_segments_find_the_objects(radius):
    """``--segment geometric`` on frames with no masks (the floor taken off as a plane, the
    rest split at depth jumps, then associated): all but at most one object found, at most two
    spurious tracks, each found object's completion within 25 % of the ground-truth-mask map's
    (or 0.1 cm for maps under 0.4 cm)."""
    from dataclasses import replace

    from online.mapping.segment import GeometricSegmenter

    meshes, frames = on_floor_scene(radius, 30)
    seg = GeometricSegmenter()
    assoc = Associator(AssociateConfig(planes=False, refine=0))  # as --segment geometric
    relabelled = [assoc(seg(replace(f, instances=np.zeros_like(f.instances)))) for f in frames]
    kept = [t for t in assoc.tracks if t not in assoc.dropped()]
    votes = track_votes(frames, relabelled, kept)
    owner = {t: max(v, key=v.get) for t, v in votes.items()}
    found = {i: [t for t, o in owner.items() if o == i] for i in (1, 2, 3, 4)}
    assert sum(len(ts) == 0 for ts in found.values()) <= 1, (found, assoc.summary())
    assert all(len(ts) <= 1 for ts in found.values()), (found, assoc.summary())
    spurious = [t for t, o in owner.items() if o not in (1, 2, 3, 4)]
    assert len(spurious) <= 2, (owner, assoc.summary())
    gt_map = fuse_tsdf(frames)
    ours = fuse_tsdf([only_tracks(r, kept) for r in relabelled])
    for i, ts in found.items():
        if ts:
            c_gt = _completion(gt_map.mesh(i), meshes[i - 1])
            c_us = _completion(ours.mesh(ts[0]), meshes[i - 1])
            assert c_us <= max(1.25 * c_gt, c_gt + 0.1), (i, c_gt, c_us)


def test_a_plane_and_two_boxes_by_hand():
    """A fronto-parallel wall at 1 m with two 20×20 px boxes 10 cm in front of it: the wall is
    taken off as a plane, the boxes are two masks of 400 px each."""
    from online.mapping.segment import SegmentConfig, segment_depth

    H = W = 80
    K = np.array([[80.0, 0.0, 39.5], [0.0, 80.0, 39.5], [0.0, 0.0, 1.0]])
    depth = np.ones((H, W))
    depth[10:30, 10:30] = 0.9
    depth[50:70, 40:60] = 0.9
    ids = segment_depth(depth, K, SegmentConfig(min_pixels=50))
    assert sorted(np.unique(ids)) == [0, 1, 2]
    assert {int((ids == k).sum()) for k in (1, 2)} <= {400, 399, 381, 380, 361}
    assert (ids[depth == 1.0] == 0).all()


def test_priorlib_map_associate_and_evaluate_match_by_geometry(four, tmp_path, capsys):
    """End to end on disk: the segmenter's masks in vMAP's Replica layout, ``priorlib-map
    --associate --method tsdf``, ``priorlib evaluate`` (matching by geometry, as report.json
    says the ids are tracks): the four objects, each matched to its own ground truth, the
    mean whole-object completion within 10 % of the ground-truth-mask map's; the tracks the
    map left out are said."""
    import json

    from online.mapping.cli import main as map_main
    from online.sequences.replica import write_vmap_replica
    from pipeline.cli import main as cli_main
    from tests.maphelpers import map_argv

    meshes, frames = four
    noisy, _ = segmenter(frames, 3)
    write_vmap_replica(tmp_path / "gt_seq", frames)
    write_vmap_replica(tmp_path / "seg_seq", noisy)
    gt_dir = tmp_path / "gt"
    gt_dir.mkdir()
    for i, m in enumerate(meshes, start=1):
        m.export(gt_dir / f"obj_{i}.ply")
    flags = ("--method", "tsdf", "--voxel", "0.005")
    assert map_main(map_argv(tmp_path / "gt_seq", tmp_path / "m_gt", *flags)) == 0
    assert map_main(map_argv(tmp_path / "seg_seq", tmp_path / "m_seg", *flags, "--associate")) == 0
    err = capsys.readouterr().err
    assert "--associate:" in err and "-> " in err
    rep = json.loads((tmp_path / "m_seg" / "report.json").read_text())
    assert rep["run"]["associate"] is True and len(rep["objects"]) == 4
    a = rep["association"]
    assert a["frames"] == len(frames) and sorted(a["segments"]) == sorted(rep["objects"])
    for name, pairs in a["segments"].items():  # each (frame, segment id) names a given mask
        assert {f for f, _ in pairs} == set(rep["objects"][name]["frames"])
        f, sid = pairs[0]
        assert (noisy[f].instances == sid).sum() > 0
    # each object's mask strip: a PNG of its masks over the run, named in report.json
    from PIL import Image

    assert sorted(a["strips"]) == sorted(rep["objects"])
    for name, s in a["strips"].items():
        png = Image.open(tmp_path / "m_seg" / s["file"])
        assert png.height == 64 + 14 and set(s["frames"]) <= set(rep["objects"][name]["frames"])
    from pipeline.report.mapview import mask_strips

    html = mask_strips(tmp_path / "m_seg", rep)
    assert html.count("<figure>") == 4 and "data:image/png;base64," in html
    assert (
        mask_strips(tmp_path / "m_gt", json.loads((tmp_path / "m_gt" / "report.json").read_text()))
        == ""
    )
    docs = {}
    for name in ("m_gt", "m_seg"):
        rc = cli_main(["evaluate", str(tmp_path / name), "--scene", str(gt_dir), "--quiet",
                       "--protocol", "whole", "--points", "0"])  # fmt: skip
        assert rc == 0
        docs[name] = json.loads((tmp_path / name / "eval" / "metrics.json").read_text())
    seg = docs["m_seg"]["whole"]
    assert sorted(seg["matched"].values()) == [f"obj_{i:04d}" for i in (1, 2, 3, 4)]
    assert seg["n_objects"] == 4 and seg["missing"] == [] and seg["extra"] == []
    c_gt = docs["m_gt"]["whole"]["mean"]["completion_cm"]
    c_seg = seg["mean"]["completion_cm"]
    assert c_seg <= 1.1 * c_gt, (c_gt, c_seg)
    with pytest.raises(SystemExit):  # --segment without a choice
        map_main(map_argv(tmp_path / "seg_seq", tmp_path / "m_x", "--segment"))


def test_refine_by_hand():
    """A 10×10 px box at 0.5 m on a wall at 1 m, its mask eroded by a pixel and bleeding two
    pixels onto the wall on its right: refining puts the eroded ring back (its depth is the
    box's) and takes the bled columns off (they lie 0.5 m behind), the box's 100 px exactly."""
    from online.mapping.segment import refine_masks

    depth = np.ones((40, 40))
    depth[10:20, 10:20] = 0.5
    box = np.zeros((40, 40), np.int64)
    box[10:20, 10:20] = 1
    given = np.zeros_like(box)
    given[11:19, 11:22] = 7  # eroded at the top, bottom and left, bled onto the wall right
    out = refine_masks(given, depth, pixels=2)
    np.testing.assert_array_equal(out == 7, box == 1)


def test_a_border_bled_onto_the_floor_is_taken_off(on_floor):
    """Masks dilated by 2 px onto the floor they stand on (no depth edge there): with
    ``planes`` the floor is taken off first, so no floor pixel is in any mask; without, the
    bled floor pixels stay."""
    from dataclasses import replace

    from scipy import ndimage

    _, frames = on_floor
    f = frames[3]
    grown = ndimage.grey_dilation(f.instances, size=5)
    bled = replace(f, instances=np.where(f.instances > 0, f.instances, grown))
    floor = (f.instances == 0) & (f.depth > 0)
    assert (floor & (bled.instances > 0)).sum() > 50
    on = Associator(AssociateConfig(refine=0))(bled)
    off = Associator(AssociateConfig(refine=0, planes=False))(bled)
    assert (floor & (on.instances > 0)).sum() == 0
    assert (floor & (off.instances > 0)).sum() > 50
    for i in (1, 2, 3, 4):  # each object keeps (nearly) all its own pixels
        m = f.instances == i
        assert (on.instances[m] > 0).mean() > 0.9
    # the floor is taken off within plane_margin (5 mm) of it: an object's pixels 6-9 mm
    # above the floor stay in its mask, and go at a 1 cm margin
    from online.camera import backproject_depth

    kept, gone, n = 0, 0, 0
    for g in frames[::2]:
        h = backproject_depth(g.depth, g.K, g.T_world_cam)[:, 2]  # row-major, pixels with depth
        height = np.zeros(g.depth.shape)
        height[g.depth > 0] = h - np.median(h[(g.instances == 0)[g.depth > 0]])
        low = (g.instances > 0) & (height > 0.0055) & (height < 0.0095)
        n += low.sum()
        kept += (Associator(AssociateConfig(refine=0))(g).instances[low] > 0).sum()
        wide = Associator(AssociateConfig(refine=0, plane_margin=0.01))(g)
        gone += (wide.instances[low] == 0).sum()
    assert n >= 10 and kept == n and gone > 0.8 * n, (n, kept, gone)


def test_a_tum_recording_with_rgb_ids_past_16_bits_some_masks_missing(four, tmp_path, capsys):
    """A TUM folder whose masks are a segmenter's with ids past 16 bits (70000 + a random id
    per frame) in RGB PNGs as COCO panoptic writes them (R + 256 G + 256² B), three frames
    without a mask: ``--associate`` maps the four objects,
    the frames without a mask are counted on stderr and mapped without objects; a mask of
    another size is exit 2 with one line naming it, nothing written."""
    from PIL import Image

    from online.mapping.cli import main as map_main
    from tests.maphelpers import map_argv
    from tests.online.sequences.writers import write_tum

    meshes, frames = four
    frames = frames[::2]
    noisy, _ = segmenter(frames, 4)
    root = write_tum(tmp_path / "rec", frames)
    masks = sorted((root / "masks").glob("*.png"))
    for p, f in zip(masks, noisy):
        ids = np.where(f.instances > 0, f.instances + 70000, 0)
        rgb = np.stack([ids % 256, ids // 256 % 256, ids // 65536], axis=-1).astype(np.uint8)
        Image.fromarray(rgb).save(p)
    assert (np.asarray(Image.open(masks[0]))[..., 2] > 0).any()  # past 16 bits
    for p in masks[5:8]:
        p.unlink()
    K = frames[0].K
    flags = ("--masks", root / "masks", "--associate", "--method", "tsdf", "--voxel", "0.005")
    assert map_main(map_argv(root, tmp_path / "out", *flags, K=K)) == 0
    err = capsys.readouterr().err
    assert "3 " in err and "mask" in err, err
    rep = __import__("json").loads((tmp_path / "out" / "report.json").read_text())
    assert len(rep["objects"]) == 4
    Image.fromarray(np.zeros((10, 10, 3), np.uint8)).save(masks[0])
    assert map_main(map_argv(root, tmp_path / "bad", *flags, K=K)) == 2
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if "note:" not in ln]
    assert len(err) == 1 and masks[0].name in err[0] and "10×10" in err[0], err
    assert not (tmp_path / "bad").exists()


def test_one_mask_over_two_tracked_objects_is_split_between_them(four):
    """Frames 0-4: objects 1 and 2 under masks of their own (two tracks, seen together).
    Frames 5-6: a segmenter gives both one mask. Its cells lie half in each track, so it is
    split by them: each object's pixels keep its own track, no fold, both objects kept, and
    the pixels go where the ground truth says. With ``split: 1`` (never) the mask goes to one
    track, which then holds the other's surface and folds it in: one object for two."""
    _, frames = four

    def run(cfg):
        a, out = Associator(cfg), []
        for k, f in enumerate(frames[:7]):
            inst = np.where(np.isin(f.instances, (1, 2)), f.instances, 0)
            if k >= 5:
                inst = np.where(inst > 0, 50, 0)  # one mask over both
            out.append(a(replace(f, instances=inst)))
        return a, out

    from dataclasses import replace

    a, out = run(AssociateConfig(refine=0, planes=False))
    s = a.summary()
    assert s["kept"] == [1, 2] and s["folded"] == {} and s["masks_split"] == 2, s
    for k in (5, 6):
        gt, got = frames[k].instances, out[k].instances
        for i in (1, 2):
            m = gt == i
            assert (got[m] == i).mean() > 0.9, (k, i, np.unique(got[m], return_counts=True))
        assert not np.isin(got[gt == 1], 2).any() and not np.isin(got[gt == 2], 1).any()
    never, _ = run(AssociateConfig(refine=0, planes=False, split=1.0))
    assert len(never.summary()["kept"]) == 1 and never.summary()["folded"], never.summary()
