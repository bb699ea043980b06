"""benchmarks/retrieval_geometry.py's pose error of an accepted registration (issue 25 §1),
against hand-worked poses."""

import sys

import numpy as np

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT))


def _rz(deg: float) -> np.ndarray:
    a = np.radians(deg)
    T = np.eye(4)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return T


def test_pose_error_by_hand():
    """Ground truth: the entry at the identity, box [0, 1]³ (centre (0.5, 0.5, 0.5)).

    * 1 cm along x: 0°, the centre and every corner 1 cm off — within 5° / 1 cm;
    * 90° about z through the origin: the centre goes to (−0.5, 0.5, 0.5), 1 m off; the worst
      corner (1, 1, ·) → (−1, 1, ·), 2 m off;
    * 180° about z through the box centre (a symmetric box's twin pose): the centre stays, the
      corners move by the diagonal of the box's footprint, √2 m."""
    from benchmarks.retrieval_geometry import pose_error

    box = np.array([[0.0, 0, 0], [1, 1, 1]])
    T = np.eye(4)
    T[0, 3] = 0.01
    e = pose_error(T, np.eye(4), box)
    assert e == {
        "rotation_deg": 0.0,
        "translation_cm": 1.0,
        "corner_max_cm": 1.0,
        "within_5deg_1cm": True,
    }
    e = pose_error(_rz(90), np.eye(4), box)
    assert (e["rotation_deg"], e["translation_cm"], e["corner_max_cm"]) == (90.0, 100.0, 200.0)
    assert not e["within_5deg_1cm"]
    c = np.eye(4)
    c[:3, 3] = 0.5
    twin = c @ _rz(180) @ np.linalg.inv(c)
    e = pose_error(twin, np.eye(4), box)
    assert e["rotation_deg"] == 180.0 and e["translation_cm"] == 0.0
    assert e["corner_max_cm"] == round(100 * np.sqrt(2), 3)
    # the ground truth need not be the identity: both poses moved by one transform, same error
    G = _rz(30)
    G[:3, 3] = [2.0, -1.0, 0.3]
    world_box = np.array([[0.0, 0, 0], [1, 1, 1]])
    e2 = pose_error(G @ T, G, world_box)
    assert e2["rotation_deg"] == 0.0 and abs(e2["translation_cm"] - 1.0) < 1e-3


def test_surface_error_sees_through_symmetries():
    """A ring (radius 0.5 m, a point every degree) turned 90° about its axis lands on itself:
    surface error 0 despite 90° and 100 cm at the corners; an L of two 1 m bars turned 90° is
    a different surface: its points land 0.5 m away on average or more."""
    from benchmarks.retrieval_geometry import pose_error

    a = np.radians(np.arange(360))
    ring = np.stack([0.5 * np.cos(a), 0.5 * np.sin(a), np.zeros(360)], 1)
    box = np.array([[-0.5, -0.5, 0.0], [0.5, 0.5, 0.0]])
    e = pose_error(_rz(90), np.eye(4), box, ring)
    assert e["rotation_deg"] == 90.0 and e["surface_cm"] < 1e-3
    t = np.linspace(0, 1, 101)
    L = np.concatenate([np.stack([t, 0 * t, 0 * t], 1), np.stack([0 * t, t, 0 * t], 1)])
    flip = np.diag([-1.0, -1.0, 1.0, 1.0])  # 180° about z: the L goes to the other quadrant
    e = pose_error(flip, np.eye(4), np.array([[0.0, 0, 0], [1, 1, 0]]), L)
    assert e["surface_cm"] > 20.0


def _box_surface(ext, step=0.01) -> np.ndarray:
    """Points on the faces of the box [0, ext] (a grid of ``step``)."""
    ext = np.asarray(ext, float)
    out = []
    for axis in range(3):
        o = [i for i in range(3) if i != axis]
        a, b = np.meshgrid(
            np.arange(0, ext[o[0]] + 1e-9, step), np.arange(0, ext[o[1]] + 1e-9, step)
        )
        for side in (0.0, ext[axis]):
            p = np.zeros((a.size, 3))
            p[:, o[0]], p[:, o[1]], p[:, axis] = a.ravel(), b.ravel(), side
            out.append(p)
    return np.concatenate(out)


def test_error_up_to_the_priors_symmetries():
    """A 0.5 × 0.4 × 0.3 m box has four self-symmetries (the identity and 180° about each axis
    through its centre): a pose turned 180° about z through the centre is right up to symmetry
    (0°, 0 cm) though 180° off; one turned 90° is not a symmetry (the 0.5 and 0.4 sides swap)
    and stays 90° off; a cylinder turned 37° about its axis is right up to symmetry."""
    from benchmarks.retrieval_geometry import self_symmetries, symmetric_error

    box = _box_surface([0.5, 0.4, 0.3])
    assert len(self_symmetries(box)) == 4
    c = np.eye(4)
    c[:3, 3] = [0.25, 0.2, 0.15]
    e = symmetric_error(c @ _rz(180) @ np.linalg.inv(c), np.eye(4), box)
    assert e["rotation_sym_deg"] < 0.01 and e["translation_sym_cm"] < 0.01
    assert e["within_sym_5deg_1cm"]
    e = symmetric_error(c @ _rz(90) @ np.linalg.inv(c), np.eye(4), box)
    assert abs(e["rotation_sym_deg"] - 90.0) < 0.01 and not e["within_sym_5deg_1cm"]
    t = np.radians(np.arange(0, 360, 2.0))
    zs = np.arange(0, 0.3, 0.01)
    cyl = np.array([[0.2 * np.cos(a), 0.2 * np.sin(a), z] for a in t for z in zs])
    e = symmetric_error(_rz(37), np.eye(4), cyl)
    assert e["rotation_sym_deg"] <= 1.0 and e["within_sym_5deg_1cm"]  # 2° steps: 37 ≈ 36, 38
