"""A recorded sequence as a library source: ingest per instance, frames stage, content keys,
provenance, libraries mixing mesh and sequence objects, bad sequences."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from PIL import Image

from pipeline.stages.frames import select_frames, union_rect
from tests.maphelpers import assert_map_ran

pytest.importorskip("open3d")
pytest.importorskip("h5py")

WORKFLOW = """
name: seqtest
ingest: {sequence: {min_pixels: 10}}
render: {backend: raycast, views: 4, resolution: 48}
embed: {clip_model: ViT-B-32, download: false, optional: true}
fit: {steps: 4, rays: 256, preview_mesh: false, holdout_views: 0}
frames: {max_views: 4, min_pixels: 10}
"""


def test_select_frames_hand_worked():
    # eligible (>= 100): track indices 1, 2, 3, 5; two spread over them: linspace(0, 3, 2) = 0, 3
    assert select_frames(np.array([50, 120, 300, 100, 99, 500]), 2, 100).tolist() == [1, 5]
    assert select_frames(np.array([50, 120, 300, 100, 99, 500]), 40, 100).tolist() == [1, 2, 3, 5]
    assert select_frames(np.array([5, 6]), 40, 100).tolist() == []
    # three of 1..5 → linspace(0, 4, 3) = 0, 2, 4
    assert select_frames(np.arange(1, 6) * 100, 3, 100).tolist() == [0, 2, 4]


def test_union_rect_hand_worked():
    rects = np.array([[10, 20, 19, 29], [30, 25, 39, 34]])  # union x 10..39 (30), y 20..34 (15)
    # margin 0.1: ceil(3.0) = 3 px in x, ceil(1.5) = 2 px in y, clipped to a 100 × 36 image
    assert union_rect(rects, 0.1, (36, 100)) == (7, 18, 42, 35)
    assert union_rect(rects, -1, (36, 100)) == (0, 0, 99, 35)


@pytest.fixture(scope="module")
def seq_root(tmp_path_factory):
    from pipeline.scenes.make_sequence import SequenceSpec, make_sequence
    from pipeline.scenes.synthetic import SceneSpec, write_scene

    root = tmp_path_factory.mktemp("seqsrc")
    write_scene(root / "scene", SceneSpec(n_objects=2, traps=False))
    make_sequence(root / "scene", root / "seq", SequenceSpec(frames=5, width=240))
    (root / "wf.yaml").write_text(WORKFLOW)
    return root


def _build(root, seq, lib, *extra):
    from pipeline.cli import main

    return main(
        ["build", str(seq), "-o", str(lib), "--workflow", str(root / "wf.yaml"), "--quiet", *extra]
    )


def _last_run(lib):
    doc = json.loads((lib.parent / (lib.name + ".work") / "last_run.json").read_text())
    return {(e["object"], e["stage"]): e["action"] for e in doc["events"]}


def test_ingest_splits_the_sequence_per_instance(seq_root, tmp_path):
    from online.sequences import VmapReplicaSequence
    from pipeline.sources.ingest import IngestConfig, ingest
    from pipeline.sources.sequence_source import SequenceIngestConfig, frame_crop, load_track

    cfg = IngestConfig(sequence=SequenceIngestConfig(min_pixels=10))
    objs = ingest(seq_root / "seq", tmp_path / "work", cfg)
    assert [o.info.id for o in objs] == ["obj_0003", "obj_0004"]
    assert all(o.keep and o.info.extra["kind"] == "sequence" for o in objs)
    seq = VmapReplicaSequence(seq_root / "seq")
    frames = [seq[i] for i in range(len(seq))]
    for o in objs:
        iid = o.info.instance_id
        tr = load_track(o.path)
        seen = [
            i for i, f in enumerate(frames) if ((f.instances == iid) & (f.depth > 0)).sum() >= 10
        ]
        assert tr["frames"].tolist() == seen
        for j, i in enumerate(seen):  # each crop holds the frame's masked pixels, exactly
            (x0, y0, x1, y1), c, d, m = frame_crop(tr, j)
            f = frames[i]
            full = f.instances == iid
            assert m.sum() == full.sum()  # no trap in this scene: no outlier pixel
            np.testing.assert_array_equal(m, full[y0 : y1 + 1, x0 : x1 + 1])
            # every pixel keeps its measured depth, off the mask too (issue 25); colour only on it
            np.testing.assert_array_equal(d, f.depth[y0 : y1 + 1, x0 : x1 + 1])
            assert (c[~m] == 0).all()
            assert (
                np.abs(c[m] / 255.0 - f.color[y0 : y1 + 1, x0 : x1 + 1][m]).max()
                <= 0.5 / 255 + 1e-6
            )
            np.testing.assert_array_equal(tr["T_world_cam"][j], f.T_world_cam)
    manifest = json.loads((tmp_path / "work" / "ingest" / "manifest.json").read_text())
    assert manifest["kind"] == "sequence"


def test_an_instance_never_big_enough_is_dropped_with_its_best_frame(seq_root, tmp_path):
    """Object 4 has at most n pixels with depth in any frame: with a minimum above n it is
    listed as dropped by ingest, its best count and frame in the reason, not left out."""
    from online.sequences import VmapReplicaSequence
    from pipeline.sources.ingest import IngestConfig, ingest
    from pipeline.sources.sequence_source import SequenceIngestConfig

    seq = VmapReplicaSequence(seq_root / "seq")
    counts = [int(((seq[i].instances == 4) & (seq[i].depth > 0)).sum()) for i in range(len(seq))]
    n, at = max(counts), int(np.argmax(counts))
    cfg = IngestConfig(sequence=SequenceIngestConfig(min_pixels=n + 1))
    objs = {o.info.id: o for o in ingest(seq_root / "seq", tmp_path / "work", cfg)}
    assert objs["obj_0003"].keep and not objs["obj_0004"].keep
    assert objs["obj_0004"].reason == (
        f"too small: never {n + 1} pixels with depth (at most {n}, frame {at}; "
        "ingest.sequence.min_pixels)"
    )


def test_build_content_key_provenance_and_oracle(seq_root, tmp_path):
    """A sequence builds a library; editing one object's pixels in one frame refits only that
    object; inspect --json shows the provenance; --oracle-priors finds the object by id."""
    seq = tmp_path / "seq"
    shutil.copytree(seq_root / "seq", seq)
    lib = tmp_path / "lib.h5"
    assert _build(seq_root, seq, lib) == 0
    ran = _last_run(lib)
    assert ran[("obj_0003", "frames")] == ran[("obj_0004", "fit")] == "ran"
    assert ("obj_0003", "clean") not in ran and ("obj_0003", "render") not in ran
    # a rerun with nothing changed does nothing
    assert _build(seq_root, seq, lib) == 0
    assert set(_last_run(lib).values()) == {"cached"}
    # edit frame 2: object 3's pixels only → object 3 refits, object 4 is cached
    inst = np.asarray(Image.open(seq / "semantic_instance" / "semantic_instance_2.png"))
    rgb = np.asarray(Image.open(seq / "rgb" / "rgb_2.png")).copy()
    rgb[inst == 3] = 255 - rgb[inst == 3]
    Image.fromarray(rgb).save(seq / "rgb" / "rgb_2.png")
    assert _build(seq_root, seq, lib) == 0
    ran = _last_run(lib)
    assert ran[("obj_0003", "frames")] == ran[("obj_0003", "fit")] == "ran", ran
    assert ran[("obj_0004", "frames")] == ran[("obj_0004", "fit")] == "cached", ran
    # background pixels of a frame: no object's data changes, nothing refits
    rgb = np.asarray(Image.open(seq / "rgb" / "rgb_1.png")).copy()
    inst = np.asarray(Image.open(seq / "semantic_instance" / "semantic_instance_1.png"))
    rgb[inst == 0] = 7
    Image.fromarray(rgb).save(seq / "rgb" / "rgb_1.png")
    assert _build(seq_root, seq, lib) == 0
    assert set(_last_run(lib).values()) == {"cached"}

    from pipeline.commands.inspect import describe

    doc = describe(lib)
    manifest = json.loads((tmp_path / "lib.h5.work" / "ingest" / "manifest.json").read_text())
    digests = {o["id"]: o["digest"] for o in manifest["objects"]}
    for o in doc["objects"]:
        p = o["provenance"]
        assert o["source"] == p["source"] == "sequence"
        assert p["path"] == str(seq.resolve()) and p["digest"] == digests[o["id"]]
        assert p["instance_id"] == o["instance_id"] == int(o["id"][4:])
        frames = json.loads(
            (tmp_path / "lib.h5.work" / "objects" / o["id"] / "frames" / "meta.json").read_text()
        )["provenance"]["frames"]
        assert p["frames"] == frames and len(frames) == o["views"] <= 4
    from online.library import Library

    with Library(lib) as L:
        r = L.info("obj_0003")
        np.testing.assert_array_equal(r.T_world_canonical, np.eye(4))  # the sequence's frame
        assert r.source_kind == "sequence"
    # the map of the same sequence with --oracle-priors starts each object from its entry
    from online.mapping.cli import main as map_main

    out = tmp_path / "map"
    rc = map_main(
        [
            str(seq),
            "-o",
            str(out),
            "--library",
            str(lib),
            "--oracle-priors",
            "--steps-per-frame",
            "0",
            "--max-frames",
            "1",
            "--quiet",
            "--voxel",
            "0.02",
        ]
    )
    assert_map_ran(rc, out)
    rep = json.loads((out / "report.json").read_text())["objects"]
    assert (
        rep["obj_0003"]["prior"][0]["match"] == "obj_0003"
        and rep["obj_0003"]["prior"][0]["accepted"]
    )


def test_mixed_library_mesh_and_sequence(seq_root, tmp_path, capsys):
    """A mesh build's and a sequence build's libraries merged into one (``priorlib merge``):
    each object keeps its own provenance and parameters, inspect shows both; an id in both
    libraries is refused."""
    from online.library import Library
    from pipeline.cli import main
    from pipeline.commands.inspect import describe
    from tests.libhelpers import sample_dir

    meshes = tmp_path / "meshes"
    meshes.mkdir()
    shutil.copy(sample_dir() / "bunny.obj", meshes / "bunny.obj")
    wf = str(seq_root / "wf.yaml")
    assert (
        main(["build", str(meshes), "-o", str(tmp_path / "m.h5"), "--workflow", wf, "--quiet"]) == 0
    )
    assert _build(seq_root, seq_root / "seq", tmp_path / "s.h5") == 0
    mixed = tmp_path / "mixed.h5"
    assert main(["merge", str(tmp_path / "m.h5"), str(tmp_path / "s.h5"), "-o", str(mixed)]) == 0
    doc = describe(mixed)
    kinds = {o["id"]: o["source"] for o in doc["objects"]}
    assert kinds == {"bunny": "mesh", "obj_0003": "sequence", "obj_0004": "sequence"}
    mesh = next(o for o in doc["objects"] if o["id"] == "bunny")["provenance"]
    assert mesh["path"] == str((meshes / "bunny.obj").resolve()) and mesh["frames"] == []
    assert len(mesh["digest"]) == 64 and mesh["instance_id"] is None
    seq_doc = describe(tmp_path / "s.h5")["objects"]
    assert [o for o in doc["objects"] if o["source"] == "sequence"] == seq_doc
    with Library(mixed) as L, Library(tmp_path / "s.h5") as S:
        a, b = L.model_state("obj_0003")[0], S.model_state("obj_0003")[0]
        assert all(np.array_equal(a[k], b[k]) for k in b)
    # the inspect --json printout carries the provenance
    from pipeline.commands.inspect import main as inspect_main

    capsys.readouterr()
    assert inspect_main(type("A", (), {"library": mixed, "json": True})()) == 0
    printed = json.loads(capsys.readouterr().out)
    assert {o["id"]: o["provenance"]["source"] for o in printed["objects"]} == kinds
    assert (
        main(
            ["merge", str(tmp_path / "s.h5"), str(tmp_path / "s.h5"), "-o", str(tmp_path / "x.h5")]
        )
        == 2
    )
    assert "also in" in capsys.readouterr().err and not (tmp_path / "x.h5").exists()


def _bad(seq_root, tmp_path, edit):
    seq = tmp_path / "seq"
    shutil.copytree(seq_root / "seq", seq)
    edit(seq)
    return seq


@pytest.mark.parametrize(
    "case", ["missing_depth", "bad_traj", "odd_size", "no_objects", "few_poses"]
)
def test_bad_sequences_exit_2_naming_the_file(seq_root, tmp_path, capsys, case):
    def edit(seq):
        if case == "missing_depth":
            (seq / "depth" / "depth_3.png").unlink()
        elif case == "bad_traj":
            (seq / "traj_w_c.txt").write_text("1 2 3\n")
        elif case == "odd_size":
            im = Image.open(seq / "rgb" / "rgb_1.png")
            im.resize((im.width // 2, im.height // 2)).save(seq / "rgb" / "rgb_1.png")
        elif case == "no_objects":
            for p in (seq / "semantic_instance").iterdir():
                a = np.zeros_like(np.asarray(Image.open(p)))
                Image.fromarray(a).save(p)
        else:
            lines = (seq / "traj_w_c.txt").read_text().splitlines()
            (seq / "traj_w_c.txt").write_text("\n".join(lines[:2]) + "\n")

    seq = _bad(seq_root, tmp_path, edit)
    lib = tmp_path / "lib.h5"
    assert _build(seq_root, seq, lib) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    named = {
        "missing_depth": "depth_3.png",
        "bad_traj": "traj_w_c.txt",
        "odd_size": "rgb_1.png",
        "no_objects": str(seq),
        "few_poses": "traj_w_c.txt",
    }[case]
    assert named in err[0], err
    assert not lib.exists() and not (tmp_path / "lib.h5.work").exists()


def test_the_instance_report_names_the_frames_stage(seq_root, tmp_path, capsys):
    """A sequence's instances are kept or dropped by the frames stage (no clean stage runs):
    the instance report says so, with the frames stage's reason for an object it drops."""
    lib = tmp_path / "lib.h5"
    assert _build(seq_root, seq_root / "seq", lib) == 0
    rep = json.loads((tmp_path / "lib.h5.work" / "reports" / "clean_report.json").read_text())
    rows = {r["id"]: r for r in rep["instances"]}
    assert {k: (r["kept"], r["stage"]) for k, r in rows.items()} == {
        "obj_0003": (True, "frames"),
        "obj_0004": (True, "frames"),
    }
    # a frames minimum above every object's pixels drops both, saying why; no library
    wf = tmp_path / "wf.yaml"
    wf.write_text(
        WORKFLOW.replace("frames: {max_views: 4, min_pixels: 10}", "frames: {min_pixels: 100000}")
    )
    lib2 = tmp_path / "lib2.h5"
    from pipeline.cli import main

    argv = ["build", str(seq_root / "seq"), "-o", str(lib2), "--workflow", str(wf), "--quiet"]
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no object kept, no library written" in err[0], err
    for oid in ("obj_0003", "obj_0004"):
        assert f"{oid} by frames: no frame with >= 100000 object pixels with depth" in err[0]
    assert not lib2.exists() and not (tmp_path / "lib2.h5.work").exists()
