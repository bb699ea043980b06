"""Accuracy / completion / completion ratio between meshes (vMAP protocol)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pipeline.evaluation.metrics import crop_to_box, mesh_metrics, point_metrics


def test_identical_meshes_are_perfect():
    s = trimesh.creation.icosphere(4, radius=0.1)
    m = mesh_metrics(s, s, n_points=20000)  # sample spacing ~2.5 mm: mean NN distance ~1.3 mm
    assert m["accuracy_cm"] < 0.2 and m["completion_cm"] < 0.2
    assert m["cr_1cm"] == 100.0 and m["cr_5cm"] == 100.0


def test_concentric_spheres_give_the_gap():
    a = trimesh.creation.icosphere(5, radius=0.10)
    b = trimesh.creation.icosphere(5, radius=0.12)
    m = mesh_metrics(b, a, n_points=5000)
    assert m["accuracy_cm"] == pytest.approx(2.0, abs=0.05)
    assert m["completion_cm"] == pytest.approx(2.0, abs=0.05)
    assert m["cr_1cm"] == 0.0 and m["cr_5cm"] == 100.0


def test_partial_reconstruction_lowers_completion_only():
    gt = trimesh.creation.icosphere(5, radius=0.1)
    half = gt.submesh([np.flatnonzero(gt.triangles_center[:, 0] < 0)], append=True)
    m = mesh_metrics(half, gt, n_points=8000)
    assert m["accuracy_cm"] < 0.2
    assert m["completion_cm"] > 1.0 and 30 < m["cr_1cm"] < 80


def test_empty_prediction_and_crop():
    m = point_metrics(np.zeros((0, 3)), np.ones((5, 3)))
    assert m["accuracy_cm"] == float("inf") and m["cr_1cm"] == 0.0
    s = trimesh.creation.icosphere(3, radius=0.1)
    far = s.copy()
    far.apply_translation([1.0, 0, 0])
    both = trimesh.util.concatenate([s, far])
    cropped = crop_to_box(both, s.bounds[0], s.bounds[1])
    assert len(cropped.faces) == len(s.faces)
    assert mesh_metrics(both, s, crop=True)["accuracy_cm"] < 0.3
    with pytest.raises(ValueError, match="empty"):
        point_metrics(np.ones((3, 3)), np.zeros((0, 3)))


def test_point_sets_of_other_shapes_are_refused():
    """(6, 2) points once reshaped silently into (4, 3): now a ValueError with the shapes."""
    import numpy as np
    import pytest

    from pipeline.evaluation.metrics import crop_to_box, point_metrics

    with pytest.raises(ValueError, match=r"pred must be \(P, 3\), got \(6, 2\)"):
        point_metrics(np.zeros((6, 2)), np.zeros((5, 3)))
    assert point_metrics(np.zeros((0,)), np.zeros((5, 3)))["accuracy_cm"] == float("inf")
    with pytest.raises(ValueError, match=r"must be \(3,\), got \(2,\)"):
        crop_to_box(None, np.zeros(2), np.ones(2))


def test_match_by_geometry_by_hand():
    """Boxes: map 7 is ground truth 2's box moved 1 cm (IoU 0.9 / 1.1 ≈ 0.82), map 8 half
    overlaps ground truth 1 (IoU 1/3), map 9 lies far from both: 7 → 2, 8 → 1, 9 unmatched;
    one to one, so a second map object on ground truth 2 is left over too."""
    import trimesh

    from pipeline.evaluation.objects import match_by_geometry

    def box(x):
        return trimesh.creation.box((0.1, 0.1, 0.1)).apply_translation((x, 0, 0))

    gt = {1: box(0.0), 2: box(1.0)}
    pred = {7: box(1.01), 8: box(0.05), 9: box(5.0), 10: box(1.02)}
    assert match_by_geometry(pred, gt) == {7: 2, 8: 1}
    assert match_by_geometry({9: box(5.0)}, gt) == {}
