"""benchmarks/pose_truth.py: the pose error of an accepted registration (issue 25 §1) against
hand-worked poses, and the symmetries of a true mesh it is measured up to."""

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
    from benchmarks.pose_truth import pose_error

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
    from benchmarks.pose_truth import pose_error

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


def _turn(deg: float, axis, centre) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(deg) * np.asarray(axis, float)).as_matrix()
    T[:3, 3] = np.asarray(centre) - T[:3, :3] @ centre
    return T


def test_symmetries_of_a_box_by_hand():
    """A grey 0.5 × 0.4 × 0.3 m box at (1, 2, 0.15) has four symmetries: the identity and 180°
    about each axis through its centre; a 90° turn about z swaps the 0.5 and 0.4 sides and a
    2° turn moves its sides by up to 8 mm: neither is one. Painted red on its +x half, only
    the turn about x is left (it keeps the red half where it was)."""
    import trimesh

    from benchmarks.pose_truth import object_symmetries

    box = trimesh.creation.box([0.5, 0.4, 0.3])
    box = box.subdivide().subdivide().subdivide()  # colours per vertex need vertices
    box.apply_translation([1.0, 2.0, 0.15])
    grey = np.full((len(box.vertices), 3), 0.5)
    S = object_symmetries(box.vertices, box.faces, grey)
    assert len(S) == 4
    c = np.array([1.0, 2.0, 0.15])
    for axis in np.eye(3):
        assert any(np.allclose(Q, _turn(180, axis, c), atol=1e-6) for Q in S)
    red = grey.copy()
    red[box.vertices[:, 0] > 1.0] = [0.9, 0.1, 0.1]
    S = object_symmetries(box.vertices, box.faces, red)
    assert len(S) == 2 and np.allclose(S[1], _turn(180, [1, 0, 0], c), atol=1e-6)


def test_error_up_to_the_objects_symmetries():
    """The box of the test above placed by the entry's identity: an estimate turned 180° about
    z through the centre is right up to symmetry (0°, 0 cm) though 180° off; one turned 90° is
    not and stays 90° off. A grey cylinder turned 37° about its axis is right up to symmetry
    (its turns of 2° are symmetries: 36° and 38° are within 1°), a cylinder with a red stripe
    down one side is not."""
    import trimesh

    from benchmarks.pose_truth import object_symmetries, symmetric_error

    box = trimesh.creation.box([0.5, 0.4, 0.3]).subdivide().subdivide().subdivide()
    c = np.zeros(3)
    S = object_symmetries(box.vertices, box.faces, np.full((len(box.vertices), 3), 0.5))
    e = symmetric_error(_turn(180, [0, 0, 1], c), np.eye(4), c, S)
    assert e["rotation_sym_deg"] < 0.01 and e["translation_sym_cm"] < 0.01
    assert e["within_sym_5deg_1cm"]
    e = symmetric_error(_turn(90, [0, 0, 1], c), np.eye(4), c, S)
    assert abs(e["rotation_sym_deg"] - 90.0) < 0.01 and not e["within_sym_5deg_1cm"]
    cyl = trimesh.creation.cylinder(radius=0.2, height=0.3, sections=180)
    cyl = cyl.subdivide().subdivide()
    grey = np.full((len(cyl.vertices), 3), 0.5)
    S = object_symmetries(cyl.vertices, cyl.faces, grey)
    e = symmetric_error(_turn(37, [0, 0, 1], c), np.eye(4), c, S)
    assert e["rotation_sym_deg"] <= 1.0 and e["within_sym_5deg_1cm"]
    stripe = grey.copy()
    stripe[cyl.vertices[:, 0] > 0.15] = [0.9, 0.1, 0.1]
    S = object_symmetries(cyl.vertices, cyl.faces, stripe)
    e = symmetric_error(_turn(37, [0, 0, 1], c), np.eye(4), c, S)
    assert e["rotation_sym_deg"] > 30.0 and not e["within_sym_5deg_1cm"]
