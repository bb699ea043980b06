"""online.geometry_retrieval: priors found without CLIP weights (shortlist + registration).

The scene is test_mapper's (pymeshlab's bunny and cow ray cast on a circle, ids 1 and 2); the
library holds the bunny and the cow, each moved into a frame of its own (rotated about z,
centred at the origin), ray cast from 40 views all around and fitted there (one batched fit),
indexed by the real index stage without embeddings (no CLIP weights, as here)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from online.geometry_retrieval import GeometryConfig, GeometrySearch, describe, shortlist_score
from tests.online.mapping.scenes import _meshes, _sequence

LIB_IDS = ("obj_0000", "obj_0001")  # bunny, cow


def test_descriptor_and_score_by_hand():
    """A 0.4 × 0.2 × 0.1 m box grid of 101 × 21 × 11 points: extents 0.384 × 0.2 × 0.1 (the 2–98 %
    span of 101 even layers is 96 % of the side; an end layer of 21 or 11 holds over 2 % of the
    points, so those sides stay whole), in any rotation; half red, half blue: two bins of ½. Against
    itself the score is 1 (the grid twice, once per colour); twice as large, exp(−2·ln²2 / (2·0.3²)) = 0.0694; with all red,
    colour = √½ = 0.7071."""
    from scipy.spatial.transform import Rotation

    g = np.linspace(0, 1, 101)
    x, y, z = np.meshgrid(g * 0.4, g[::5] * 0.2, g[::10] * 0.1, indexing="ij")
    grid = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    pts = np.concatenate([grid, grid])  # the grid in red, and again in blue
    col = np.zeros((len(pts), 3))
    col[: len(grid), 0] = 1.0
    col[len(grid) :, 2] = 1.0
    cfg = GeometryConfig(max_points=10**6)
    d = describe(
        pts @ Rotation.from_euler("zyx", [30, 20, 10], degrees=True).as_matrix().T + 5, col, cfg
    )
    np.testing.assert_allclose(d.extents, [0.384, 0.2, 0.1], atol=1e-6)
    assert d.hist.shape == (64,) and sorted(d.hist[d.hist > 0]) == [0.5, 0.5]
    assert d.hist[3 * 16] == 0.5 and d.hist[3] == 0.5  # (r, g, b) bins (3, 0, 0) and (0, 0, 3)
    assert shortlist_score(d, d, cfg) == pytest.approx(1.0)
    big = describe(pts * 2, col, cfg)
    assert shortlist_score(d, big, cfg) == pytest.approx(np.exp(-2 * np.log(2) ** 2 / 0.18), 1e-3)
    red = describe(pts, np.tile([1.0, 0, 0], (len(pts), 1)), cfg)
    assert shortlist_score(d, red, cfg) == pytest.approx(np.sqrt(0.5), 1e-3)
    assert shortlist_score(d, describe(pts[:2], col[:2], cfg), cfg) == 0.0
    with pytest.raises(ValueError, match="candidates"):
        GeometryConfig(candidates=0)


@pytest.fixture(scope="module")
def scene():
    meshes = _meshes()
    return meshes, _sequence(meshes, 36)[3::6]  # 30° apart, as test_mapper's frames[3]


@pytest.fixture(scope="module")
def library(scene, tmp_path_factory):
    """A library (no embeddings) of the bunny and the cow, fitted in frames of their own."""
    import torch
    import trimesh

    from online.model.config import FitConfig
    from online.model.fitting import fit_objects
    from online.model.store import save_model
    from online.raycast import pattern_colors, raycast_views
    from online.views import write_views
    from pipeline.engine.stage import IndexEntry, ObjectInfo, StageContext
    from pipeline.stages.embed import EmbedConfig, EmbedStage
    from pipeline.stages.index import IndexConfig, IndexStage
    from tests.libhelpers import stage_record, write_clean

    torch.set_num_threads(2)
    meshes = list(scene[0])
    root = tmp_path_factory.mktemp("lib")
    views, objs = [], []
    for k, (m, name) in enumerate(zip(meshes, ("bunny", "cow"))):
        c, s = np.cos(0.7 + k), np.sin(0.7 + k)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        lib_v = (m.vertices - m.bounds.mean(0)) @ R  # R^T (v - centre)
        views.append(
            raycast_views(
                lib_v, m.faces, n_views=40, size=96, seed=k, colors=pattern_colors(m.vertices)
            )
        )
        objs.append(
            (
                ObjectInfo(id=LIB_IDS[k], class_name=name, source=name),
                trimesh.Trimesh(lib_v, m.faces, process=False),
            )
        )
    fits = fit_objects(
        views,
        fit_cfg=FitConfig(steps=300, rays=2048, holdout_views=0, backend="cpu"),
        progress=False,
    )
    entries = []
    for (obj, mesh), vs, fit in zip(objs, views, fits):
        base = root / obj.id
        write_clean(base / "clean", mesh, obj)
        (base / "render").mkdir()
        write_views(base / "render" / "views.h5", vs)
        (base / "fit").mkdir()
        save_model(base / "fit" / "model.safetensors", fit.model, {"views": fit.store_meta()})
        (base / "embed").mkdir()
        cfg = EmbedConfig(
            clip_model="ViT-B-32", download=False, optional=True, cache_dir=str(root / "no_weights")
        )
        EmbedStage().run(StageContext(obj, base / "embed", {"render": base / "render"}, cfg, root))
        dirs = {s: base / s for s in ("clean", "render", "fit", "embed")}
        entries.append(IndexEntry(obj, dirs, {s: stage_record(p) for s, p in dirs.items()}))
    path = root / "library.h5"
    IndexStage().run(entries, IndexConfig(), path, {})
    return path


OWN = {1: "obj_0000", 2: "obj_0001"}


@pytest.mark.slow
def test_no_wrong_prior_and_none_without_the_object(scene, library):
    """Bunny and cow, the score filter off (``min_score`` = 0) so that the registration tests
    alone decide: candidates are registered in score order until one passes, every
    registration is recorded (candidate, rank, score, fitness, mask ratio, accepted,
    seconds); no wrong object is ever accepted; with the bunny left out of the library no
    candidate passes for the bunny."""
    from online.library import Library

    _, frames = scene
    with Library(library) as L:
        assert not L.has_embeddings
        gs = GeometrySearch(L, GeometryConfig(min_score=0.0))
        for iid, right in OWN.items():
            for f in frames[:2]:
                entry = {}
                found = gs(iid, f, entry)
                tries = entry["candidates"]
                ranks = [t["rank"] for t in tries]
                assert ranks in ([0], [0, 1]), tries
                assert len(ranks) == 2 or tries[0]["accepted"], tries  # stops at a pass only
                assert {t["candidate"] for t in tries} <= set(LIB_IDS), tries
                assert [t["candidate"] for t in tries if t["accepted"]] in ([], [right]), tries
                assert not any(t["accepted"] for t in tries[:-1]), tries
                assert (
                    (found is not None)
                    == entry.get("accepted", False)
                    == any(t["accepted"] for t in tries)
                )
                for t in tries:
                    ps = t.get("pose_search")  # the multi-view search (GeometryConfig.pose_search)
                    assert ps is not None and {"explained", "violated", "views"} <= set(ps), t
                    assert isinstance(t["one_view_accepted"], bool)
                    assert set(t) - {"pose_search", "one_view_accepted"} == {
                        "candidate",
                        "rank",
                        "shortlist_score",
                        "fitness",
                        "mask_ratio",
                        "accepted",
                        "seconds",
                    }
                    assert 0 < t["seconds"] < 600 and 0 <= t["shortlist_score"] <= 1
        without = GeometrySearch(L, GeometryConfig(min_score=0.0), ids=["obj_0001"])
        for f in frames[:3]:
            entry = {}
            assert without(1, f, entry) is None, entry
            assert not any(t["accepted"] for t in entry["candidates"]), entry
        with pytest.raises(KeyError, match="obj_9"):
            GeometrySearch(L, ids=["obj_9"])


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="with this machine's packages (Open3D 0.20, pymeshlab 2025.7, scipy 1.17, ...) the "
    "cow's own prior fails the fitness test at frames 0-2 (0.75, 0.65 < 0.8); it passed on the "
    "packages of earlier sessions, and fails the same way on the code before the mapping wing; "
    "geometry retrieval now accepts by the multi-view pose search (GeometryConfig.pose_search), "
    "this test still reads the paper's one-view numbers; strict, so a pass is noticed",
)
def test_the_right_object_is_accepted(scene, library):
    """The bunny's and the cow's own library objects pass the paper's tests (fitness ≥ 0.8,
    ≥ 90 % reprojected inside the mask, the lookup with one pixel of tolerance:
    ``RegistrationConfig.mask_pixels``) at test_mapper's frame 3, and are the prior chosen."""
    from online.library import Library

    _, frames = scene
    with Library(library) as L:
        gs = GeometrySearch(L)
        for iid, right in OWN.items():
            entry = {}
            assert gs(iid, frames[0], entry) is not None and entry["match"] == right, entry
            own = next(t for t in entry["candidates"] if t["candidate"] == right)
            assert own["accepted"] and own["fitness"] >= 0.8 and own["mask_ratio"] >= 0.9, entry
            assert entry["candidates"][-1] is own  # the first to pass ends the try
            scores = [t["shortlist_score"] for t in entry["candidates"]]
            scores += [t["shortlist_score"] for t in entry["below_min_score"]]
            assert scores == sorted(scores, reverse=True), entry
        strict = GeometrySearch(L, GeometryConfig(min_score=1.0))  # nothing scores 1
        entry = {}
        assert strict(1, frames[0], entry) is None
        assert entry["candidates"] == [] and len(entry["below_min_score"]) == 2, entry


@pytest.mark.slow
def test_map_command_geometry_retrieval_reports_every_try(scene, library, tmp_path):
    """priorlib-map --library (no encoder, so auto = geometry), inline and with
    --async-priors: report.json's priors lists every registration of the keyframes tried (at
    most both library objects each time), their mean seconds, and accepted priors only of the right
    objects; --retrieval clip without --encoder, or geometry with one, exits 2."""
    from online.mapping.cli import main
    from online.sequences import write_vmap_replica

    _, frames = scene
    write_vmap_replica(tmp_path / "seq", frames[:3])
    K = frames[0].K
    argv = [
        str(tmp_path / "seq"),
        "-o",
        "OUT",
        "--library",
        str(library),
        "--rays",
        "256",
        "--keyframe-every",
        "1",
        "--steps-per-frame",
        "1",
        "--quiet",
        "--prior-tries",
        "2",
        "--intrinsics",
        *map(str, (K[0, 0], K[1, 1], K[0, 2], K[1, 2])),
    ]
    from online.ids import object_name

    docs = []
    for name, extra in (("out", []), ("async", ["--async-priors", "--retrieval", "geometry"])):
        argv[2] = str(tmp_path / name)
        assert main(argv + extra) == 0
        docs.append(json.loads((tmp_path / name / "report.json").read_text()))
    for doc in docs:
        p = doc["priors"]
        assert p["retrieval"] == "geometry"
        assert set(p["accepted"].items()) <= {(object_name(k), v) for k, v in OWN.items()}, p
        n = 0
        for iid in ("obj_0001", "obj_0002"):
            tries = p["tries"][iid]
            n += len(tries)
            assert 1 <= len(tries) <= 4 and {t["frame"] for t in tries} <= {0, 1}, tries
            assert all(t["candidate"] in LIB_IDS for t in tries)
            assert (iid in p["accepted"]) == any(t["accepted"] for t in tries)
            assert all("candidates" not in e for e in doc["objects"][iid]["prior"])
        assert p["n_tries"] == n and p["seconds_per_try"] > 0
    assert all("applied_frame" in e for e in docs[1]["objects"]["obj_0001"]["prior"])
    for bad in (["--retrieval", "clip"], ["--retrieval", "geometry", "--encoder", "x.onnx"]):
        argv[2] = str(tmp_path / "bad")
        assert main(argv + bad) == 2
        assert not (tmp_path / "bad").exists()


@pytest.mark.slow
def test_a_contradicted_prior_is_dropped_and_a_right_one_followed(scene, library):
    """After the bunny's prior is accepted, its next real view follows it (not dropped: no
    ``drop``; a refinement moves it less than 3 cm); a view that puts the bunny 30 cm away (its
    camera pose shifted) contradicts it: ``follow`` says ``drop`` with little explained, and the
    prior is no longer placed (a later view says nothing)."""
    from dataclasses import replace

    from online.library import Library

    _, frames = scene
    with Library(library) as L:
        gs = GeometrySearch(L)
        found = None
        for f in frames[:3]:
            found = gs(1, f, {})
            if found is not None:
                break
        assert found is not None
        out = gs.follow(1, frames[3])
        assert out is None or ("move" in out and out["moved_cm"] < 3.0), out
        T = np.array(frames[4].T_world_cam, np.float64)
        T[0, 3] += 0.3
        out = gs.follow(1, replace(frames[4], T_world_cam=T))
        assert out is not None and "drop" in out and out["drop"]["explained"] < 0.6, out
        assert gs.follow(1, frames[5]) is None  # nothing placed any more


def test_accepted_poses_of_real_meshes_are_right(scene, library):
    """The bunny and the cow have no symmetry, so an accepted pose has one right answer: the
    frame each was fitted in (turned 0.7 + k rad about z, centred on its bounds' centre:
    T_scene_lib = [R | centre]). The multi-view search's pose at acceptance (within three
    views) is within 5° and 1 cm of it (issue 25's bar), and stays so when the next view
    refines it."""
    from online.library import Library

    meshes, frames = scene
    with Library(library) as L:
        gs = GeometrySearch(L)
        for k, (iid, right) in enumerate(OWN.items()):
            c, s = np.cos(0.7 + k), np.sin(0.7 + k)
            T_gt = np.eye(4)
            T_gt[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
            T_gt[:3, 3] = meshes[k].bounds.mean(0)
            found, used = None, 0
            for f in frames[:3]:
                used += 1
                entry = {}
                found = gs(iid, f, entry)
                if found is not None:
                    break
            assert found is not None and found[0].object_id == right, entry
            poses = [found[1]]
            out = gs.follow(iid, frames[used])
            assert out is None or "drop" not in out, out
            poses.append(gs._placed[iid][1])
            for T in poses:
                R = np.asarray(T)[:3, :3] @ T_gt[:3, :3].T
                deg = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
                cm = 100 * np.linalg.norm(np.asarray(T)[:3, 3] - T_gt[:3, 3])
                assert deg <= 5.0 and cm <= 1.0, (right, deg, cm)
