"""``priorlib evaluate --align-to``: a map in another world (its first camera's, as
``--odometry`` makes it) is moved onto the true poses before scoring. The map here is the
ground truth itself, moved by a known rigid motion: aligned, it scores as the truth (0 cm) and
the motion found is the one applied; unaligned it is far off."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from pipeline.cli import main

MOVE = np.eye(4)
MOVE[:3, :3] = Rotation.from_euler("zyx", [40, -15, 10], degrees=True).as_matrix()
MOVE[:3, 3] = [1.5, -0.4, 0.3]
"""The map's world ← the scene's."""


def _tum(path, stamps, poses) -> None:
    """A TUM trajectory written by hand: ``t tx ty tz qx qy qz qw``."""
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for t, T in zip(stamps, poses):
        q = Rotation.from_matrix(T[:3, :3]).as_quat()
        lines.append(f"{t:.6f} " + " ".join(f"{v:.9f}" for v in (*T[:3, 3], *q)))
    path.write_text("\n".join(lines) + "\n")


def _walk(n: int, line: bool = False) -> np.ndarray:
    """n camera poses on an arc, turning to keep the origin's area in view; or on a straight
    line, each looking along it (centres and look-at points all on one line)."""
    out = []
    for k in range(n):
        a = np.radians(10 * k)
        T = np.eye(4)
        if line:
            T[:3, :3] = Rotation.from_euler("y", 90, degrees=True).as_matrix()  # z_cam = x
            T[:3, 3] = [0.1 * k, 0.0, 1.0]
        else:
            T[:3, :3] = Rotation.from_euler("z", 10 * k, degrees=True).as_matrix()
            T[:3, 3] = [2 * np.cos(a), 2 * np.sin(a), 1.0]
        out.append(T)
    return np.stack(out)


def _setup(tmp_path, n=8, line=False):
    scene = tmp_path / "scene" / "meshes"
    scene.mkdir(parents=True)
    mesh = trimesh.creation.box((0.4, 0.3, 0.2))
    mesh.apply_translation([0.2, 0.1, 0.1])
    mesh.export(scene / "obj_1.ply")
    out = tmp_path / "map" / "meshes"
    out.mkdir(parents=True)
    mesh.copy().apply_transform(MOVE).export(out / "obj_1.ply")
    stamps = 1305031102.0 + np.arange(n) / 30.0
    G = _walk(n, line)
    _tum(tmp_path / "map" / "trajectory.txt", stamps, MOVE @ G)
    _tum(tmp_path / "truth.txt", stamps, G)
    return tmp_path / "scene", tmp_path / "map", tmp_path / "truth.txt"


def _eval(scene, mapdir, *flags):
    return main(["evaluate", str(mapdir), "--scene", str(scene), "--quiet", "--points", "0",
                 "--protocol", "whole", *flags])  # fmt: skip


@pytest.mark.parametrize("line", [False, True], ids=["arc", "straight line"])
def test_a_moved_map_aligned_scores_as_the_truth(tmp_path, line):
    scene, mapdir, truth = _setup(tmp_path, line=line)
    assert _eval(scene, mapdir, "--align-to", str(truth)) == 0
    doc = json.loads((mapdir / "eval" / "metrics.json").read_text())
    M = np.array(doc["aligned"]["T_scene_map"])
    np.testing.assert_allclose(M, np.linalg.inv(MOVE), atol=1e-6)
    assert doc["aligned"]["frames"] == 8 and doc["aligned"]["ate_rmse_cm"] < 1e-4
    assert ("orientations" in doc["aligned"]["by"]) == line
    m = doc["whole"]["mean"]
    assert m["accuracy_cm"] < 0.05 and m["completion_cm"] < 0.05
    # compare reads an aligned evaluation (its "aligned" record is not a protocol)
    assert main(["compare", str(mapdir), str(mapdir / "eval"), "-o", str(tmp_path / "c.md")]) == 0
    assert "whole: means over 1 common objects" in (tmp_path / "c.md").read_text()
    assert _eval(scene, mapdir, "-o", str(tmp_path / "raw")) == 0
    raw = json.loads((tmp_path / "raw" / "metrics.json").read_text())
    assert "aligned" not in raw and raw["whole"]["mean"]["accuracy_cm"] > 50


def test_truth_of_another_time_span_is_refused(tmp_path, capsys):
    scene, mapdir, truth = _setup(tmp_path)
    other = tmp_path / "other.txt"
    _tum(other, 1400000000.0 + np.arange(8), _walk(8))
    assert _eval(scene, mapdir, "--align-to", str(other)) == 2
    err = capsys.readouterr().err
    assert str(other) in err and "0 of the map's 8 frames" in err
    assert not (mapdir / "eval").exists()
    (mapdir / "trajectory.txt").unlink()
    assert _eval(scene, mapdir, "--align-to", str(truth)) == 2
    assert "no trajectory.txt" in capsys.readouterr().err
