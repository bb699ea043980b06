"""``priorlib-map --rerun OUT.rrd``: the recording is read back with rerun's own reader
(``rerun.chunk.RrdReader``) and checked against the frames that were mapped and the meshes
that were written. The scene is the mapping tests' bunny and cow (ids 1, 2), 6 frames 60° apart."""

from __future__ import annotations

import io
import os
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from online.camera import intrinsics_from_fov
from tests.maphelpers import map_argv
from tests.online.mapping.scenes import H, W, _meshes, _sequence

rr = pytest.importorskip("rerun", reason="the rerun extra: pip install 'priorlib[rerun]'")
DEMO = Path(os.environ.get("PRIORLIB_DEMO_OUT", "demo_out"))
"""``make demo``'s output (its first map is recorded: ``--rerun demo_out/map/run.rrd``)."""


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """(meshes, frames, the sequence folder)."""
    from online.sequences import write_vmap_replica

    meshes = _meshes()
    frames = _sequence(meshes, 36)[::6]
    seq = tmp_path_factory.mktemp("rerun_seq") / "seq"
    write_vmap_replica(seq, frames)
    return meshes, frames, seq


def read_rrd(path) -> dict[str, list[dict]]:
    """Per entity path (``/world/camera`` ...) its rows in frame order, each row a dict of its
    components (``Pinhole:image_from_camera`` ...) and ``frame`` (absent: static)."""
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    assert len(reader.recordings()) == 1
    rows = defaultdict(list)
    for chunk in reader.stream().to_chunks():
        rb = chunk.to_record_batch()
        keep = [n for n in rb.schema.names if n not in ("log_time", "rerun.controls.RowId")]
        rows[chunk.entity_path] += rb.select(keep).to_pylist()
    for r in rows.values():
        r.sort(key=lambda row: -1 if row.get("frame") is None else row["frame"])
    return dict(rows)


def column(rows: list[dict], component: str, whole: bool = False) -> list[tuple[int, object]]:
    """(frame, the first instance of ``component``, or all with ``whole``) of every row that
    holds it."""
    return [
        (r.get("frame"), r[component] if whole else r[component][0])
        for r in rows
        if r.get(component) is not None
    ]


def mat3(flat) -> np.ndarray:
    """rerun's 3×3 matrices are stored column by column."""
    return np.asarray(flat, np.float64).reshape(3, 3).T


def argv(seq, out, *flags) -> list[str]:
    """``priorlib-map SEQ -o OUT --method tsdf FLAGS`` with the scenes' intrinsics."""
    return map_argv(seq, out, "--method", "tsdf", *flags, K=intrinsics_from_fov(W, H, 60.0))


def _map(seq, out, *flags) -> int:
    from online.mapping.cli import main

    return main(argv(seq, out, *flags))


def test_a_tsdf_run_read_back_from_its_recording(scene, tmp_path):
    """Every frame's colour, depth, masks and camera at its frame number; the annotation
    context names the objects; each object's box every frame; meshes every 2nd frame (coarse)
    and the final ones, as many vertices as the files in meshes/; the report names it."""
    import trimesh
    from PIL import Image

    from online.views import to_uint8
    from pipeline.cli import main as priorlib

    meshes, frames, seq = scene
    out = tmp_path / "out"
    assert _map(seq, out, "--rerun", out / "run.rrd", "--rerun-mesh-every", 2) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no temporary file left
    rec = read_rrd(out / "run.rrd")
    img = "/world/camera/image"
    want = {"/world", "/world/camera", f"{img}/color", f"{img}/depth", f"{img}/masks"}
    want |= {f"/world/{k}/obj_000{i}" for k in ("objects", "meshes") for i in (1, 2)}
    assert want <= set(rec), sorted(rec)
    n = list(range(len(frames)))
    K = frames[0].K
    for _, pin in column(rec["/world/camera"], "Pinhole:image_from_camera"):
        np.testing.assert_allclose(mat3(pin), K, rtol=1e-6)
    assert [k for k, _ in column(rec["/world/camera"], "Pinhole:resolution")] == n
    poses = column(rec["/world/camera"], "Transform3D:mat3x3")
    shifts = column(rec["/world/camera"], "Transform3D:translation")
    assert [k for k, _ in poses] == [k for k, _ in shifts] == n
    for (k, R), (_, t) in zip(poses, shifts):  # T_world_cam, camera to world
        np.testing.assert_allclose(mat3(R), frames[k].T_world_cam[:3, :3], atol=1e-6)
        np.testing.assert_allclose(t, frames[k].T_world_cam[:3, 3], atol=1e-6)
    masks = column(rec[f"{img}/masks"], "SegmentationImage:buffer")
    depths = column(rec[f"{img}/depth"], "DepthImage:buffer")
    colours = column(rec[f"{img}/color"], "EncodedImage:blob")
    assert [k for k, _ in masks] == [k for k, _ in depths] == [k for k, _ in colours] == n
    for (k, m), (_, d), (_, c) in zip(masks, depths, colours):
        ids = np.asarray(m, np.uint8).view(np.uint16).reshape(H, W)
        np.testing.assert_array_equal(ids, frames[k].instances)
        mm = np.asarray(d, np.uint8).view(np.uint16).reshape(H, W)
        np.testing.assert_allclose(mm / 1000.0, frames[k].depth, atol=6e-4)
        jpeg = np.asarray(Image.open(io.BytesIO(bytes(c))).convert("RGB"))
        diff = np.abs(jpeg.astype(float) - to_uint8(frames[k].color).astype(float)).mean()
        assert jpeg.shape == (H, W, 3) and diff < 6.0, diff
    ctx = column(rec["/world"], "AnnotationContext:context")[-1][1]
    labels = {c["class_id"]: c["class_description"]["info"]["label"] for c in ctx}
    assert labels == {0: "background", 1: "obj_0001", 2: "obj_0002"}
    for i, gt in zip((1, 2), meshes):
        rows = rec[f"/world/objects/obj_000{i}"]
        boxes = column(rows, "Boxes3D:centers")
        assert [k for k, _ in boxes] == n
        lo = np.asarray(boxes[-1][1]) - column(rows, "Boxes3D:half_sizes")[-1][1]
        hi = np.asarray(boxes[-1][1]) + column(rows, "Boxes3D:half_sizes")[-1][1]
        # the box of the points fused: the seen surface, inside the mesh's box (+ a voxel)
        assert (lo >= gt.bounds[0] - 0.006).all() and (hi <= gt.bounds[1] + 0.006).all()
        assert (hi - lo >= 0.8 * gt.extents).all(), (hi - lo, gt.extents)
        logged = column(rec[f"/world/meshes/obj_000{i}"], "Mesh3D:vertex_positions", True)
        assert [k for k, _ in logged] == [1, 3, 5, 5]  # every 2nd frame, then the final
        final = trimesh.load(out / "meshes" / f"obj_000{i}.ply", process=False, force="mesh")
        assert len(logged[-1][1]) == len(final.vertices)
        np.testing.assert_allclose(
            np.asarray(logged[-1][1]).mean(0), final.vertices.mean(0), atol=1e-5
        )
        assert 0 < len(logged[0][1]) < len(final.vertices)  # at twice the voxel
    page = tmp_path / "report.html"
    assert priorlib(["report", str(out), "-o", str(page)]) == 0
    text = page.read_text()
    assert "rerun recording of the run" in text and f"rerun {out / 'run.rrd'}" in text


def test_recordings_outside_the_output_and_one_per_seed(scene, tmp_path):
    """A recording outside OUT is written where asked; with ``--seeds`` each run has its own
    (``OUT/seed_<k>/x.rrd`` inside, ``x.seed_<k>.rrd`` outside)."""
    _, frames, seq = scene
    away = tmp_path / "rec" / "x.rrd"
    assert _map(seq, tmp_path / "a", "--rerun", away, "--rerun-mesh-every", 0) == 0
    rec = read_rrd(away)
    assert len(column(rec["/world/camera/image/masks"], "SegmentationImage:buffer")) == len(frames)
    assert [
        k for k, _ in column(rec["/world/meshes/obj_0001"], "Mesh3D:vertex_positions", True)
    ] == [5]
    seeds = tmp_path / "s"
    assert (
        _map(seq, seeds, "--seeds", 2, "--rerun", seeds / "run.rrd", "--rerun-mesh-every", 0) == 0
    )
    assert _map(seq, tmp_path / "t", "--seeds", 2, "--rerun", away, "--rerun-mesh-every", 0) == 0
    for p in (seeds / "seed_0" / "run.rrd", seeds / "seed_1" / "run.rrd"):
        assert "/world/meshes/obj_0002" in read_rrd(p)
    assert sorted(p.name for p in away.parent.iterdir()) == [
        "x.rrd",
        "x.seed_0.rrd",
        "x.seed_1.rrd",
    ]


def test_bad_recording_flags_are_one_line_and_exit_2(scene, tmp_path, capsys, monkeypatch):
    """A name not ending in .rrd, a folder, --rerun-spawn without a display, and rerun not
    installed: exit 2 with one line, before any frame is read; nothing is written."""
    _, _, seq = scene
    (tmp_path / "dir.rrd").mkdir()
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    for flags, message in (
        (["--rerun", tmp_path / "run.txt"], "must end in .rrd"),
        (["--rerun", tmp_path / "dir.rrd"], "is a folder"),
        (["--rerun-spawn"], "no display"),
        (["--rerun-mesh-every", "-1"], "--rerun-mesh-every"),
    ):
        out = tmp_path / "out"
        assert _map(seq, out, *flags) == 2, flags
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], (flags, err)
        assert not out.exists()
    # rerun not importable (a venv without the extra): the one line names the extra
    code = (
        "import sys; sys.modules['rerun'] = None\n"
        "from online.mapping.cli import main\n"
        f"sys.exit(main({argv(seq, tmp_path / 'out', '--rerun', tmp_path / 'r.rrd')!r}))"
    )
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    err = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(err) == 1, (p.returncode, p.stderr)
    assert "pip install 'priorlib[rerun]'" in err[0] and "--rerun" in err[0], err
    assert not (tmp_path / "out").exists() and not (tmp_path / "r.rrd").exists()


def test_the_background_points_lie_on_the_floor(tmp_path):
    """``--background``: the floor's pixels (id 0 with depth) are logged as world points each
    frame, every one at the floor's height, in the frame's colours; the background mesh at
    the end."""
    from online.sequences import write_vmap_replica
    from online.views import to_uint8
    from tests.online.mapping.scenes import _floor_scene

    _, _, z0, frames = _floor_scene()
    write_vmap_replica(tmp_path / "seq", frames)
    out = tmp_path / "out"
    rrd = out / "run.rrd"
    flags = ("--background", "--rerun", rrd, "--rerun-mesh-every", 0)
    assert _map(tmp_path / "seq", out, *flags) == 0
    rec = read_rrd(rrd)
    pts = column(rec["/world/background/points"], "Points3D:positions", True)
    cols = column(rec["/world/background/points"], "Points3D:colors", True)
    assert [k for k, _ in pts] == list(range(len(frames)))
    for _, p in pts:
        assert len(p) > 50
        np.testing.assert_allclose(np.asarray(p)[:, 2], z0, atol=2e-3)
    f = frames[0]  # every 4th pixel of every 4th row that is background with depth
    keep = (f.instances[::4, ::4] == 0) & (f.depth[::4, ::4] > 0)
    rgb = to_uint8(f.color)[::4, ::4][keep].astype(np.uint32)
    packed = (rgb[:, 0] << 24) | (rgb[:, 1] << 16) | (rgb[:, 2] << 8) | 0xFF  # rerun's RGBA
    np.testing.assert_array_equal(cols[0][1], packed)
    assert [
        k for k, _ in column(rec["/world/meshes/background"], "Mesh3D:vertex_positions", True)
    ] == [9]


@pytest.mark.skipif(
    not (DEMO / "map" / "run.rrd").is_file(), reason="no demo_out/map/run.rrd: run make demo"
)
def test_the_demos_recording():
    """``make demo``'s recording: every frame's colour, depth, masks and camera; the masks
    hold every mapped object, the annotation context names it; the final meshes have the
    vertex counts of the files in ``meshes/``."""
    import json

    from online.gltf import load_mesh

    rep = json.loads((DEMO / "map" / "report.json").read_text())
    rec = read_rrd(DEMO / "map" / "run.rrd")
    n = list(range(rep["frames_used"]))
    img = "/world/camera/image"
    for entity, comp in (
        (f"{img}/color", "EncodedImage:blob"),
        (f"{img}/depth", "DepthImage:buffer"),
        (f"{img}/masks", "SegmentationImage:buffer"),
        ("/world/camera", "Pinhole:image_from_camera"),
        ("/world/camera", "Transform3D:translation"),
    ):
        assert [k for k, _ in column(rec[entity], comp)] == n, entity
    ids = set()
    for (_, m), (_, f) in zip(
        column(rec[f"{img}/masks"], "SegmentationImage:buffer", True),
        column(rec[f"{img}/masks"], "SegmentationImage:format"),
    ):
        ids |= set(np.unique(np.asarray(m[0], np.uint8).view(np.uint16)).tolist())
        assert len(m[0]) == 2 * f["width"] * f["height"]
    ctx = column(rec["/world"], "AnnotationContext:context")[-1][1]
    labels = {c["class_id"]: c["class_description"]["info"]["label"] for c in ctx}
    for name in rep["objects"]:
        iid = int(name.split("_")[1])
        assert iid in ids and labels[iid].startswith(name), (name, labels)
    for path in sorted((DEMO / "map" / "meshes").iterdir()):
        logged = column(rec[f"/world/meshes/{path.stem}"], "Mesh3D:vertex_positions", True)
        assert logged[-1][0] == n[-1], path.name
        assert len(logged[-1][1]) == len(load_mesh(path).vertices), path.name
