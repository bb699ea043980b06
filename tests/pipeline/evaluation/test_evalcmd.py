"""priorlib evaluate: mapped meshes against a Replica-format scene's ground-truth objects."""

import json

import numpy as np
import trimesh


def _gt_as_map(scene, out, shift=(0.0, 0.0, 0.0)):
    """A priorlib-map-like folder whose meshes are the scene's cleaned objects (moved)."""
    from pipeline.evaluation.groundtruth import ground_truth

    gt, _ = ground_truth(scene)
    (out / "meshes").mkdir(parents=True)
    for k, m in gt.items():
        m = m.copy()
        m.apply_translation(shift)
        m.export(out / "meshes" / f"obj_{k}.ply")
    return gt


def test_ground_truth_scores_zero_and_traps_are_left_out(replica_scene, tmp_path, cli):
    """The ground truth scored against itself: two independent samplings of N points on the
    same surface of area A, so the distances are nearest-neighbour distances of a 2-D Poisson
    process of density ρ = N / A: mean 1 / (2 √ρ), the protocol's floor (0.3–0.7 cm here at
    N = 4000), and P(d < 1 cm) = 1 − exp(−π ρ · 1 cm²). Whole and seen (sequence named by report.json). The scene's traps are left
    out with their reason; heat maps and the sheet are written."""
    src, truth = replica_scene
    seq, mapdir = tmp_path / "seq", tmp_path / "map"
    cli("make-sequence", src, "-o", seq, "--frames", "6", "--width", "160", check=True)
    gt = _gt_as_map(src, mapdir)
    assert set(gt) == set(truth["objects"])
    (mapdir / "report.json").write_text(json.dumps({"sequence": str(seq)}))
    cli("evaluate", mapdir, "--scene", src, "--points", "4000", check=True)
    doc = json.loads((mapdir / "eval" / "metrics.json").read_text())
    for proto in ("whole", "seen"):
        res = doc[proto]
        assert res["n_objects"] == len(gt) and res["missing"] == [] and res["unseen"] == []
        for k, m in res["objects"].items():
            rho = 4000 / (gt[int(k.removeprefix("obj_"))].area * 1e4)  # points per cm²
            floor, cr1 = 0.5 / np.sqrt(rho), 100 * (1 - np.exp(-np.pi * rho))
            assert 0.8 * floor < m["accuracy_cm"] < 1.2 * floor, (k, m, floor)
            assert 0.8 * floor < m["completion_cm"] < 1.2 * floor, (k, m, floor)
            assert abs(m["cr_1cm"] - cr1) < 5.0 and m["cr_5cm"] == 100.0, (k, m, cr1)
    whole = doc["whole"]
    # one frame of the circle (--stride 6) sees one side of each object: the rest is culled
    cli(
        "evaluate",
        mapdir,
        "--scene",
        src,
        "--protocol",
        "seen",
        "--stride",
        "6",
        "-o",
        tmp_path / "one",
        "--quiet",
        check=True,
    )
    one = json.loads((tmp_path / "one" / "metrics.json").read_text())["seen"]
    faces = {
        p: sum(m["gt_faces"] for m in r["objects"].values())
        for p, r in (("whole", whole), ("seen", doc["seen"]), ("one", one))
    }
    assert faces["one"] < 0.8 * faces["seen"] <= 0.8 * faces["whole"], faces
    assert one["mean"]["accuracy_cm"] < 1.3 * doc["seen"]["mean"]["accuracy_cm"]
    left = whole["left_out"]
    for kind, word in (
        ("tiny", "tiny"),
        ("flat", "flat"),
        ("background", "background"),
        ("no_class", "no class"),
    ):
        for iid in truth[kind]:
            assert word in left[f"obj_{iid:04d}"], (kind, left)
    k = next(iter(gt))
    heat = trimesh.load(mapdir / "eval" / "heatmaps" / f"obj_{k:04d}_accuracy.ply", process=False)
    blue = np.array([59, 76, 192])  # error_colors(0)
    assert np.abs(heat.visual.vertex_colors[:, :3].astype(int) - blue).max(axis=1).mean() < 30
    from PIL import Image

    sheet = Image.open(mapdir / "eval" / "sheet.png")
    assert sheet.size[1] > 160 * len(gt)
    scale = json.loads((mapdir / "eval" / "sheet.json").read_text())  # the report's colour bar
    assert scale["heat_max_m"] == 0.02 and len(scale["objects"]) == len(gt)
    md = (mapdir / "eval" / "summary.md").read_text()
    assert "## whole: 4 objects" in md and "## seen:" in md
    m = whole["mean"]
    assert f"| mean | {m['accuracy_cm']:.2f} | {m['completion_cm']:.2f} |" in md


def test_a_shifted_reconstruction_and_real_mapper_output(replica_scene, tmp_path, cli):
    """Moving every object 2 cm up gives accuracy ≈ completion ≈ 2 cm at most (closer where
    a surface runs vertically) and CR@5cm = 100 %; vMAP's protocol keeps what cleaning
    removes; priorlib-map's own output evaluates with the same ids."""
    src, truth = replica_scene
    shifted, exact = tmp_path / "shifted", tmp_path / "exact"
    _gt_as_map(src, shifted, shift=(0.0, 0.0, 0.02))
    cli("evaluate", shifted, "--scene", src, "--protocol", "whole", "--quiet", check=True)
    doc_whole = json.loads((shifted / "eval" / "metrics.json").read_text())["whole"]
    m = doc_whole["mean"]
    assert 0.5 < m["accuracy_cm"] <= 2.05 and 0.5 < m["completion_cm"] <= 2.05, m
    assert m["cr_5cm"] == 100.0
    # vmap scores uncleaned objects: the stray piece the clean stage removed from the first
    # object is ground truth there, far from the (cleaned) reconstruction; the objects the
    # clean stage drops (tiny, flat) are scored too: missing from this reconstruction
    _gt_as_map(src, exact)
    cli("evaluate", exact, "--scene", src, "--protocol", "vmap", "--quiet", check=True)
    vm = json.loads((exact / "eval" / "metrics.json").read_text())["vmap"]
    for k, m in vm["objects"].items():
        assert (m["cr_5cm"] < 99.9) == (int(k.removeprefix("obj_")) in truth["outlier_faces"]), (
            k,
            m,
        )
    assert {f"obj_{i:04d}" for i in set(truth["tiny"]) | set(truth["flat"])} <= set(vm["missing"])
    # ground truth given as a folder of meshes (other datasets): here the cleaned objects
    # themselves, so the scores equal those against the Replica scene, object for object
    cli(
        "evaluate",
        shifted,
        "--scene",
        exact,
        "--protocol",
        "whole",
        "-o",
        tmp_path / "byfolder",
        "--quiet",
        check=True,
    )
    byf = json.loads((tmp_path / "byfolder" / "metrics.json").read_text())["whole"]
    assert byf["objects"] == doc_whole["objects"] and byf["left_out"] == {}
    some = sorted(truth["objects"])[:2]
    cli(
        "evaluate",
        shifted,
        "--scene",
        exact,
        "--protocol",
        "whole",
        "--object",
        *some,
        "-o",
        tmp_path / "some",
        "--quiet",
        check=True,
    )
    sub = json.loads((tmp_path / "some" / "metrics.json").read_text())["whole"]
    names = [f"obj_{k:04d}" for k in some]  # --object took the instance numbers
    assert sub["objects"] == {n: doc_whole["objects"][n] for n in names}
    assert sub["extra"] == [] and sub["n_objects"] == 2
    res = cli("evaluate", shifted, "--scene", tmp_path / "seq_none")
    assert res.returncode == 2 and "neither a Replica scene" in res.stderr

    from online.mapping.cli import main

    seq, mapdir = tmp_path / "seq", tmp_path / "map"
    cli("make-sequence", src, "-o", seq, "--frames", "12", "--width", "320", check=True)
    assert (
        main(
            [
                str(seq),
                "-o",
                str(mapdir),
                "--rays",
                "2048",
                "--keyframe-every",
                "3",
                "--steps-per-frame",
                "4",
                "--background",
                "--quiet",
            ]
        )
        == 0
    )
    assert (mapdir / "meshes" / "background.ply").is_file()
    cli("evaluate", mapdir, "--scene", src, "--protocol", "seen", "scene", "--quiet", check=True)
    doc = json.loads((mapdir / "eval" / "metrics.json").read_text())
    res = doc["seen"]
    assert res["n_objects"] >= 2 and set(res["objects"]) <= {
        f"obj_{k:04d}" for k in truth["objects"]
    }
    assert res["mean"]["cr_5cm"] > 50.0, res  # 48 steps: coarse, but the same objects
    # scene level: the floor and wall are most of the scene; without the background mesh its
    # completion collapses
    (mapdir / "meshes" / "background.ply").unlink()
    cli(
        "evaluate",
        mapdir,
        "--scene",
        src,
        "--protocol",
        "scene",
        "-o",
        tmp_path / "nobg",
        "--quiet",
        check=True,
    )
    nobg = json.loads((tmp_path / "nobg" / "metrics.json").read_text())["scene"]
    assert doc["scene"]["background"] and not nobg["background"]
    with_bg, without = doc["scene"]["mean"], nobg["mean"]
    assert with_bg["cr_5cm"] > without["cr_5cm"] + 20.0, (with_bg, without)
    # compare reads real evaluate outputs, the protocol named "scene" included
    res = cli("compare", mapdir, tmp_path / "nobg", check=True)
    assert "scene: means over 1 common objects" in res.stdout
    assert doc["scene_path"] == str(src) and doc["map_path"] == str(mapdir)


def test_bad_input_exits_2_and_writes_nothing(replica_scene, tmp_path, cli):
    src, _ = replica_scene
    res = cli("evaluate", tmp_path, "--scene", src)
    assert res.returncode == 2 and "no meshes/ folder" in res.stderr
    bad = tmp_path / "bad"
    (bad / "meshes").mkdir(parents=True)
    (bad / "meshes" / "obj_3.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nend")
    res = cli("evaluate", bad, "--scene", src)
    assert res.returncode == 2 and "obj_3.ply" in res.stderr
    res = cli("evaluate", bad, "--scene", src, "--protocol", "seen")
    assert res.returncode == 2
    assert not (bad / "eval").exists() and not (tmp_path / "eval").exists()


def _scannet_scan(scene, out):
    """The Replica-format scene rewritten as a ScanNet scan: one vertex set per instance, two
    over-segments per instance (vertex parity), segGroups with objectId = id − 1 and the class
    name as label."""
    from pipeline.sources.ingest import load_replica_mesh

    m = load_replica_mesh(scene)
    names = {int(o["id"]): o["class_name"] for o in m["info"]["objects"]}
    verts, cols, faces, seg, groups = [], [], [], [], []
    n = 0
    for k, iid in enumerate(np.unique(m["object_id"])):
        tri = m["triangles"][m["object_id"] == iid]
        used, inv = np.unique(tri, return_inverse=True)
        verts.append(m["vertices"][used])
        cols.append(m["colors"][used])
        faces.append(inv.reshape(-1, 3) + n)
        seg.append(10 * k + np.arange(len(used)) % 2)
        groups.append(
            {
                "id": int(iid) - 1,
                "objectId": int(iid) - 1,
                "segments": [10 * k, 10 * k + 1],
                "label": names.get(int(iid), "unknown"),
            }
        )
        n += len(used)
    out.mkdir(parents=True)
    mesh = trimesh.Trimesh(
        np.concatenate(verts),
        np.concatenate(faces),
        vertex_colors=np.concatenate(cols),
        process=False,
    )
    mesh.export(out / "scene0000_00_vh_clean_2.ply")
    (out / "scene0000_00_vh_clean_2.0.010000.segs.json").write_text(
        json.dumps({"segIndices": np.concatenate(seg).tolist()})
    )
    (out / "scene0000_00.aggregation.json").write_text(json.dumps({"segGroups": groups}))


def test_scannet_scan_ground_truth(replica_scene, tmp_path, cli):
    """A ScanNet scan's instances (objectId + 1, segments → vertices → faces) are the ground
    truth: the scene's objects, walls and floors left out as background; scored as they are
    (uncleaned), so the cleaned reconstruction of the outlier object misses its stray piece.
    A scan without its aggregation exits 2 naming the file."""
    src, truth = replica_scene
    scan, mapdir = tmp_path / "scan", tmp_path / "map"
    _scannet_scan(src, scan)
    gt = _gt_as_map(src, mapdir)
    cli("evaluate", mapdir, "--scene", scan, "--protocol", "whole", "scene", "--quiet", check=True)
    doc = json.loads((mapdir / "eval" / "metrics.json").read_text())
    res = doc["whole"]
    assert set(res["objects"]) == {f"obj_{k:04d}" for k in gt}
    lost = set(truth["tiny"]) | set(truth["flat"]) | set(truth["no_class"])
    assert set(res["missing"]) == {f"obj_{k:04d}" for k in lost}
    for iid in truth["background"]:
        assert res["left_out"][f"obj_{iid:04d}"].startswith("background: label"), res["left_out"]
    for k, m in res["objects"].items():
        assert (m["cr_5cm"] < 99.9) == (int(k.removeprefix("obj_")) in truth["outlier_faces"]), (
            k,
            m,
        )
    assert doc["scene"]["n_objects"] == 1
    (scan / "scene0000_00.aggregation.json").unlink()
    res = cli("evaluate", mapdir, "--scene", scan)
    assert res.returncode == 2 and "aggregation.json" in res.stderr


def test_seen_protocol_uses_the_camera_and_frames_the_map_used(replica_scene, tmp_path, cli):
    """A vMAP Replica sequence without camera.json (real vMAP data has none), mapped with
    --intrinsics: evaluate culls with the camera report.json records, not Replica's 1200×680
    (which scored 0 objects, exit 0), and with the frame files the map used; without a known
    camera, or with images of another size than the map's, it refuses (exit 2)."""
    src, truth = replica_scene
    seq, mapdir = tmp_path / "seq", tmp_path / "map"
    info = json.loads(
        cli("make-sequence", src, "-o", seq, "--frames", "6", "--width", "160", check=True).stdout
    )
    (seq / "camera.json").unlink()
    gt = _gt_as_map(src, mapdir)
    camera = {"K": info["K"], "width": info["width"], "height": info["height"]}
    report = {"sequence": str(seq), "camera": camera, "frame_numbers": list(range(6))}
    (mapdir / "report.json").write_text(json.dumps(report))
    cli("evaluate", mapdir, "--scene", src, "--protocol", "seen", "--quiet", check=True)
    doc = json.loads((mapdir / "eval" / "metrics.json").read_text())
    assert doc["seen"]["n_objects"] == len(gt) and doc["seen"]["unseen"] == []
    assert (
        doc["seen"]["culling"]["camera"]["K"] == info["K"] and doc["seen"]["culling"]["frames"] == 6
    )
    all_faces = sum(m["gt_faces"] for m in doc["seen"]["objects"].values())
    # the map used one frame file only: culling sees one side of each object
    (mapdir / "report.json").write_text(json.dumps({**report, "frame_numbers": [3]}))
    cli("evaluate", mapdir, "--scene", src, "--protocol", "seen", "--quiet", check=True)
    one = json.loads((mapdir / "eval" / "metrics.json").read_text())
    assert one["seen"]["culling"]["frames"] == 1
    assert sum(m["gt_faces"] for m in one["seen"]["objects"].values()) < 0.9 * all_faces
    # a frame the sequence does not have: not the sequence the map ran on
    (mapdir / "report.json").write_text(json.dumps({**report, "frame_numbers": [0, 9]}))
    res = cli("evaluate", mapdir, "--scene", src, "--protocol", "seen", "-o", tmp_path / "e1")
    assert res.returncode == 2 and "report.json" in res.stderr and "[9]" in res.stderr
    # no camera recorded, none in the sequence: refused, not scored with the default camera
    (mapdir / "report.json").write_text(json.dumps({"sequence": str(seq)}))
    res = cli("evaluate", mapdir, "--scene", src, "--protocol", "seen", "-o", tmp_path / "e2")
    assert res.returncode == 2 and "depth_0.png: images are 160×91" in res.stderr, res.stderr
    assert "--intrinsics" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    K = np.asarray(info["K"])
    res = cli(
        "evaluate",
        mapdir,
        "--scene",
        src,
        "--protocol",
        "seen",
        "-o",
        tmp_path / "e3",
        "--quiet",
        "--intrinsics",
        K[0, 0],
        K[1, 1],
        K[0, 2],
        K[1, 2],
        check=True,
    )
    e3 = json.loads((tmp_path / "e3" / "metrics.json").read_text())
    assert e3["seen"]["n_objects"] == len(gt)
    assert e3["seen"]["objects"] == doc["seen"]["objects"]
    # the map ran on other images (another size): refused
    (mapdir / "report.json").write_text(json.dumps({**report, "camera": {**camera, "width": 320}}))
    res = cli("evaluate", mapdir, "--scene", src, "--protocol", "seen", "-o", tmp_path / "e4")
    assert res.returncode == 2 and "the map ran on 320×" in res.stderr
    for d in ("e1", "e2", "e4"):
        assert not (tmp_path / d).exists()
