"""Keyframes synthesized from a fitted prior placed in the scene (online.model.keyframes)."""

from __future__ import annotations

import numpy as np
import pytest

from online.camera import scale_intrinsics
from online.model.keyframes import check_rigid, synthesize_keyframes


def _rigid(seed: int = 3) -> np.ndarray:
    """A rotation of 70° about a tilted axis and a 1.5 m translation."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.deg2rad(70) * axis / np.linalg.norm(axis)).as_matrix()
    T[:3, 3] = [1.2, -0.4, 0.8]
    return T


def test_scale_intrinsics_keeps_pixel_centres():
    """Worked by hand: W = 4 (cx = 1.5) → W = 2: cx' = 0.5·(1.5 + 0.5) − 0.5 = 0.5 = (2 − 1)/2."""
    K = np.array([[10.0, 0, 1.5], [0, 10.0, 1.5], [0, 0, 1]])
    Ks = scale_intrinsics(K, 0.5)
    np.testing.assert_allclose(Ks, [[5.0, 0, 0.5], [0, 5.0, 0.5], [0, 0, 1]])
    with pytest.raises(ValueError, match="scale must be > 0"):
        scale_intrinsics(K, 0.0)


def _agreement(syn, vertices, faces, colors):
    """Per view: mask IoU, median |Δz| and mean |Δcolour| against exact ray casts of a mesh."""
    from online.raycast import render_mesh

    out = []
    for i in range(syn.n_views):
        gt = render_mesh(vertices, faces, colors, syn.K[i], syn.T_world_cam[i][None])
        a, b = syn.mask[i], gt.mask[0]
        both = a & b
        out.append(
            (
                (a & b).sum() / (a | b).sum(),
                np.median(np.abs(syn.depth[i][both] - gt.depth[0][both])),
                np.abs(syn.color[i][both] - gt.color[0][both]).mean(),
            )
        )
    return np.array(out)


def test_synthesized_keyframes_show_the_moved_object(bunny_fit, bunny):
    """Views synthesized from the bunny prior moved by T_scene_lib agree with exact ray casts of
    the moved bunny exactly as well as unmoved synthesized views agree with the bunny (so the
    pose composition is right), and that agreement is good: mask IoU ≥ 0.85, median depth
    error ≤ 4 mm, colour error < 0.1 (the prior is fitted at reduced settings: IoU ≈ 0.91,
    2 mm measured)."""
    from online.raycast import pattern_colors

    T = _rigid()
    idx = [0, 7, 15, 22]
    fit = bunny_fit
    syn = synthesize_keyframes(fit.model, fit.K[idx], fit.T_world_cam[idx], fit.hw, T, size=64)
    ref = synthesize_keyframes(
        fit.model, fit.K[idx], fit.T_world_cam[idx], fit.hw, np.eye(4), size=64
    )
    assert syn.hw == (64, 64) and syn.meta["synthetic"]
    np.testing.assert_allclose(syn.T_world_cam, T @ fit.T_world_cam[idx])
    assert np.array_equal(syn.mask, ref.mask) and np.array_equal(syn.depth, ref.depth)
    cols = pattern_colors(bunny.vertices)  # the colours travel with the object
    moved = bunny.vertices @ T[:3, :3].T + T[:3, 3]
    got = _agreement(syn, moved, bunny.faces, cols)
    base = _agreement(ref, bunny.vertices, bunny.faces, cols)
    np.testing.assert_allclose(got[:, 0], base[:, 0], atol=0.01)
    np.testing.assert_allclose(got[:, 1], base[:, 1], atol=5e-4)
    assert (got[:, 0] >= 0.85).all() and (got[:, 1] <= 0.004).all() and (got[:, 2] < 0.1).all()


def test_bad_inputs_are_named(bunny_fit):
    fit = bunny_fit
    shear = np.eye(4)
    shear[0, 1] = 0.3
    with pytest.raises(ValueError, match="must be rigid"):
        synthesize_keyframes(fit.model, fit.K[:1], fit.T_world_cam[:1], fit.hw, shear)
    mirror = np.diag([-1.0, 1, 1, 1])
    with pytest.raises(ValueError, match="det"):
        check_rigid(mirror)
    with pytest.raises(ValueError, match=r"T_lib_cam must be \(2, 4, 4\), got \(1, 4, 4\)"):
        synthesize_keyframes(fit.model, fit.K[:2], fit.T_world_cam[:1], fit.hw, np.eye(4))


def test_surface_depth_does_not_depend_on_the_sample_spacing(bunny_fit, bunny):
    """Eq. 2's depth of a synthesized view is near the first sample inside the bunny, so it moves
    behind the surface as the samples thin out: with 8 samples over the ~0.25 m box segment
    (3 cm apart) it is over 3 mm further behind than with 24. The depth where the occupancy
    crosses ½ (the default) stays where it was (within 1 mm) and within 2.5 mm of exact ray
    casts on average (this reduced fit's occupancy is soft: measured −1.9 mm)."""
    from online.raycast import pattern_colors, render_mesh

    fit = bunny_fit
    idx = [0, 7, 15, 22]
    cols = pattern_colors(bunny.vertices)
    bias = {}
    for mode in ("composite", "surface"):
        for n in (24, 8):
            syn = synthesize_keyframes(
                fit.model, fit.K[idx], fit.T_world_cam[idx], fit.hw, np.eye(4), 64, n, mode
            )
            errs = []
            for i in range(syn.n_views):
                gt = render_mesh(
                    bunny.vertices, bunny.faces, cols, syn.K[i], syn.T_world_cam[i][None]
                )
                both = syn.mask[i] & gt.mask[0]
                errs.append(syn.depth[i][both] - gt.depth[0][both])
            bias[mode, n] = float(np.mean(np.concatenate(errs)))
    assert bias["composite", 8] - bias["composite", 24] > 0.003, bias
    assert abs(bias["surface", 8] - bias["surface", 24]) < 0.001, bias
    assert abs(bias["surface", 24]) < 0.0025 and abs(bias["surface", 8]) < 0.0025, bias
