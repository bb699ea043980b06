"""online.mapping.maskstrip: the thumbnails of a track's masks, spread over the run."""

from __future__ import annotations

import numpy as np

from online.mapping.maskstrip import MaskStrips
from online.sequences import Frame


def _frame(ids: np.ndarray) -> Frame:
    h, w = ids.shape
    return Frame(
        np.full((h, w, 3), 0.5, np.float32), np.ones((h, w), np.float32), ids, np.eye(3), np.eye(4)
    )


def test_thirty_appearances_keep_eight_spread_evenly():
    """most = 12: appearances 0–12 kept, then every other one and stride 2 (0, 2, …, 12, then
    14 … 22), at 24 again every other one and stride 4: 0, 4, …, 24, then 28 (worked by hand)."""
    ids = np.zeros((20, 30), np.int64)
    ids[5:9, 10:14] = 7  # a 4×4 mask; track 3 appears in every third frame
    strips = MaskStrips(most=12, height=16)
    for n in range(30):
        frame_ids = ids.copy()
        if n % 3 == 0:
            frame_ids[12:16, 2:6] = 3
        strips.add(100 + n, _frame(frame_ids))
    assert strips.frames(7) == [100 + k for k in (0, 4, 8, 12, 16, 20, 24, 28)]
    assert strips.frames(3) == [100 + 3 * k for k in range(10)]  # 10 appearances: all kept
    a = strips.strip(7)
    # each thumbnail: the 4×4 box grown by 2 px a side (8×8), scaled to 16 px; 2 px gaps
    assert a.shape == (16 + 14, 8 * 16 + 7 * 2, 3)
    th = a[:16, :16].astype(int)
    # grey 0.5: in the mask half grey, half orange (0.75, 0.425, 0.3); outside 0.45 × 0.5
    np.testing.assert_allclose(th[8, 8], np.round(255 * np.array([0.75, 0.425, 0.3])), atol=3)
    np.testing.assert_allclose(th[0, 0], [57, 57, 57], atol=3)
    assert strips.strip(5) is None and strips.png(5) is None
    assert strips.png(7)[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_ignored_ids_and_no_object_get_no_strip():
    ids = np.zeros((10, 10), np.int64)
    ids[:5] = 9
    strips = MaskStrips(ignore=(9,))
    strips.add(0, _frame(ids))
    assert strips.frames(9) == [] and strips.frames(0) == []
