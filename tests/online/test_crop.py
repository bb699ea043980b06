"""The masked crop: what CLIP sees, identical offline and online, and equal to open_clip's own
preprocessing of the same square crop."""

from __future__ import annotations

import numpy as np
import pytest

from online.crop import CropConfig, Preprocess, mask_box, prepare, resize, square_crop


def _scene(h=120, w=160, top=30, left=50, size=40, seed=0):
    rng = np.random.default_rng(seed)
    color = rng.uniform(0, 1, (h, w, 3)).astype(np.float32)  # busy "scene" behind the object
    obj = np.linspace(0, 1, size * size * 3, dtype=np.float32).reshape(size, size, 3)
    mask = np.zeros((h, w), bool)
    yy, xx = np.mgrid[:size, :size]
    disc = (yy - size / 2 + 0.5) ** 2 + (xx - size / 2 + 0.5) ** 2 < (size / 2) ** 2
    color[top : top + size, left : left + size][disc] = obj[disc]
    mask[top : top + size, left : left + size] = disc
    return color, mask


def test_square_crop_geometry_and_background():
    color, mask = _scene()
    cfg = CropConfig(margin=0.25, background=(0.5, 0.5, 0.5))
    sq = square_crop(color, mask, cfg)
    assert sq.shape == (60, 60, 3)  # 40 px box · (1 + 2·0.25)
    r0, r1, c0, c1 = mask_box(mask)
    inner = sq[10:50, 10:50]
    m = mask[r0 : r1 + 1, c0 : c1 + 1]
    np.testing.assert_array_equal(inner[m], color[r0 : r1 + 1, c0 : c1 + 1][m])
    # everything off the mask is the neutral background: the busy scene never leaks in
    off = np.ones((60, 60), bool)
    off[10:50, 10:50] = ~m
    np.testing.assert_array_equal(sq[off], np.full((off.sum(), 3), 0.5, np.float32))


def test_crop_is_translation_invariant_and_pads_at_border():
    """The same object anywhere in the image (a render vs. a live view) gives the same input."""
    pre = Preprocess(size=32)
    a = prepare(*_scene(top=30, left=50, seed=0), CropConfig(), pre)
    b = prepare(*_scene(top=70, left=5, seed=1), CropConfig(), pre)
    np.testing.assert_array_equal(a, b)
    # touching the border: the square reaches outside the image, filled with background
    c = prepare(*_scene(top=0, left=0, seed=2), CropConfig(), pre)
    np.testing.assert_array_equal(a, c)


def test_too_small_mask_is_none():
    color, mask = _scene(size=8)  # ~50 px < 100
    assert square_crop(color, mask, CropConfig()) is None
    assert prepare(color, np.zeros_like(mask), CropConfig(), Preprocess()) is None
    assert square_crop(color, mask, CropConfig(min_pixels=10)) is not None


def test_matches_open_clip_preprocessing():
    """Our numpy resize + normalise ≈ open_clip's PIL transform of the same square crop."""
    pytest.importorskip("open_clip")
    from open_clip.transform import PreprocessCfg, image_transform_v2
    from PIL import Image

    rng = np.random.default_rng(3)
    base = rng.uniform(0, 1, (24, 24, 3))
    img = np.kron(base, np.ones((20, 20, 1))).astype(np.float32)  # 480², smooth patches
    img = (np.round(img * 255) / 255).astype(np.float32)
    pre = Preprocess(size=224)
    ours = prepare(img, np.ones(img.shape[:2], bool), CropConfig(margin=0.0), pre)
    tf = image_transform_v2(PreprocessCfg(size=224), is_train=False)
    theirs = tf(Image.fromarray(np.round(img * 255).astype(np.uint8))).numpy()
    assert ours.shape == theirs.shape == (3, 224, 224)
    diff = np.abs(ours - theirs)
    assert diff.mean() < 0.005, diff.mean()  # PIL rounds to uint8 between passes: ≤ 1/255
    assert diff.max() < 0.03, diff.max()


def test_resize_checks_shape():
    with pytest.raises(ValueError, match=r"\(S, S, 3\)"):
        resize(np.zeros((4, 5, 3), np.float32), 2)
    with pytest.raises(ValueError, match="interpolation"):
        Preprocess(interpolation="lanczos")
