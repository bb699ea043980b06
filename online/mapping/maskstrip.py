"""A strip of each associated object's masks over the run (``priorlib-map --associate`` /
``--segment``): what the association gave the object, frame by frame, to look at in the report.

Each time a track appears in a frame, its mask's box (grown by a quarter on each side) is cut
from the colour image, the mask tinted over it and the rest dimmed, scaled to ``height`` pixels.
At most ``most`` appearances are kept, spread over the run: every ``stride``-th, the stride
doubling (every other kept one dropped) when more would be kept. The strip is them side by
side, left to right in time, each with its frame number.
"""

from __future__ import annotations

import io

import numpy as np

__all__ = ["MaskStrips"]

TINT = np.array([1.0, 0.35, 0.1])
"""The mask's tint (orange), mixed half and half with the colour."""


class MaskStrips:
    """Per track the thumbnails of its masks (module docstring)."""

    def __init__(self, most: int = 12, height: int = 64, ignore=()):
        self.most, self.height, self.ignore = int(most), int(height), {0, *ignore}
        self._seen: dict[int, int] = {}  # track → appearances so far
        self._stride: dict[int, int] = {}
        self._kept: dict[int, list[tuple[int, np.ndarray]]] = {}

    def add(self, number: int, frame) -> None:
        """Frame ``number`` (its file number) after association: thumbnails of its tracks."""
        inst = np.asarray(frame.instances)
        for t in np.unique(inst).tolist():
            if t in self.ignore:
                continue
            k = self._seen.get(t, 0)
            self._seen[t] = k + 1
            stride = self._stride.setdefault(t, 1)
            if k % stride:
                continue
            kept = self._kept.setdefault(t, [])
            kept.append((number, self._thumb(frame.color, inst == t)))
            if len(kept) > self.most:  # spread thinner: every other one, twice the stride
                self._kept[t] = kept[::2]
                self._stride[t] = 2 * stride

    def merge(self, keep: int, gone: int) -> None:
        """Track ``gone``'s thumbnails join ``keep``'s (the association folded it), in frame
        order, spread thinner as :meth:`add` does when they are more than ``most``."""
        kept = sorted(self._kept.get(keep, []) + self._kept.pop(gone, []), key=lambda x: x[0])
        stride = max(self._stride.get(keep, 1), self._stride.pop(gone, 1))
        while len(kept) > self.most:
            kept, stride = kept[::2], 2 * stride
        if kept:
            self._kept[keep] = kept
        self._stride[keep] = stride
        self._seen[keep] = self._seen.get(keep, 0) + self._seen.pop(gone, 0)

    def _thumb(self, color: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """(height, w, 3) uint8: the mask's grown box, the mask tinted, the rest dimmed."""
        from PIL import Image

        v, u = np.nonzero(mask)
        H, W = mask.shape
        gv, gu = max(2, (v.max() - v.min()) // 4), max(2, (u.max() - u.min()) // 4)
        r0, r1 = max(0, v.min() - gv), min(H, v.max() + gv + 1)
        c0, c1 = max(0, u.min() - gu), min(W, u.max() + gu + 1)
        c = np.clip(np.asarray(color, np.float64)[r0:r1, c0:c1], 0.0, 1.0)
        m = mask[r0:r1, c0:c1, None]
        out = np.where(m, 0.5 * c + 0.5 * TINT, 0.45 * c)
        img = Image.fromarray((out * 255).round().astype(np.uint8))
        w = max(1, round(img.width * self.height / img.height))
        return np.asarray(img.resize((min(w, 3 * self.height), self.height), Image.BILINEAR))

    def strip(self, t: int) -> np.ndarray | None:
        """(height + 14, W, 3) uint8: track ``t``'s thumbnails side by side, each over its frame
        number; None when it was never seen."""
        from PIL import Image, ImageDraw

        kept = self._kept.get(t)
        if not kept:
            return None
        gap = 2
        W = sum(th.shape[1] for _, th in kept) + gap * (len(kept) - 1)
        canvas = Image.new("RGB", (W, self.height + 14), (255, 255, 255))
        draw = ImageDraw.Draw(canvas)
        x = 0
        for number, th in kept:
            canvas.paste(Image.fromarray(th), (x, 0))
            draw.text((x + 2, self.height + 1), str(number), fill=(60, 60, 60))
            x += th.shape[1] + gap
        return np.asarray(canvas)

    def png(self, t: int) -> bytes | None:
        """:meth:`strip` as PNG bytes (None when never seen)."""
        from PIL import Image

        a = self.strip(t)
        if a is None:
            return None
        buf = io.BytesIO()
        Image.fromarray(a).save(buf, format="PNG")
        return buf.getvalue()

    def frames(self, t: int) -> list[int]:
        """The frame numbers of track ``t``'s thumbnails, in order."""
        return [n for n, _ in self._kept.get(t, [])]
