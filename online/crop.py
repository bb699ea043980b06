"""The masked object crop that CLIP sees, offline (embed stage) and online (retrieval query).

Both sides call :func:`prepare_batch` with the same :class:`CropConfig` and the same
:class:`Preprocess` (both are stored in the library's attributes), so a library render and an
online query of the same pixels give bit-identical encoder inputs. numpy only.

Steps for one view (colour ``C`` (H, W, 3) in [0, 1], mask ``M`` (H, W) bool):

1. Box of the mask: rows ``r0..r1``, columns ``c0..c1`` (inclusive); centre
   ``(rc, cc) = ((r0 + r1 + 1) / 2, (c0 + c1 + 1) / 2)`` in pixel-edge coordinates.
2. Square side ``s = ceil(max(r1 - r0 + 1, c1 - c0 + 1) · (1 + 2 · margin))``, top-left
   ``(round(rc - s / 2), round(cc - s / 2))``; parts outside the image are background.
3. Composite: ``I = M · C + (1 − M) · background`` (the neutral background hides the scene).
4. Resize ``s × s → size × size`` with a separable, antialiased kernel (PIL's convention: output
   pixel i samples input coordinate ``(i + 0.5) · s / size``, the kernel is widened by the scale
   factor when shrinking; horizontal pass first, each pass clipped to [0, 1]). Since the crop
   is square this is exactly the model's own "resize shortest side + centre crop" preprocessing.
5. Normalise per channel: ``(I − mean) / std``, channels first → (3, size, size) float32.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field

import numpy as np

from online.shapes import check_shape

OPENAI_MEAN = (0.48145466, 0.4578275, 0.40821073)
OPENAI_STD = (0.26862954, 0.26130258, 0.27577711)

__all__ = [
    "CropConfig",
    "Preprocess",
    "mask_box",
    "square_crop",
    "resize",
    "normalize",
    "prepare",
    "prepare_batch",
    "thumbnail",
]


@dataclass
class CropConfig:
    """How the object is cut out of a view before it is shown to CLIP."""

    margin: float = 0.1
    """Margin added on each side of the mask's box, as a fraction of its longer side."""
    background: tuple[float, float, float] = (0.5, 0.5, 0.5)
    """Neutral RGB colour (in [0, 1]) painted where the mask is off."""
    min_pixels: int = 100
    """Views whose mask has fewer pixels are not embedded (the paper's 100-pixel rule)."""

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> CropConfig:
        d = json.loads(text)
        d["background"] = tuple(float(v) for v in d["background"])
        return cls(**d)


@dataclass
class Preprocess:
    """The image encoder's own input preprocessing (from open_clip's ``preprocess_cfg``)."""

    size: int = 224
    """Side of the square encoder input, in pixels."""
    mean: tuple[float, float, float] = OPENAI_MEAN
    """Per-channel mean subtracted after resizing."""
    std: tuple[float, float, float] = OPENAI_STD
    """Per-channel standard deviation divided by after subtracting the mean."""
    interpolation: str = "bicubic"
    """Resampling kernel: ``bicubic`` (a = −0.5, PIL's) or ``bilinear``."""
    extra: dict = field(default_factory=dict)
    """Anything else open_clip reports (kept for the record, unused)."""

    def __post_init__(self) -> None:
        if self.interpolation not in _KERNELS:
            raise ValueError(
                f"interpolation must be one of {sorted(_KERNELS)}, got {self.interpolation!r}"
            )
        if int(self.size) <= 0:
            raise ValueError(f"size must be positive, got {self.size}")
        self.size = int(self.size)
        self.mean = tuple(float(v) for v in self.mean)
        self.std = tuple(float(v) for v in self.std)

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> Preprocess:
        return cls(**json.loads(text))

    @classmethod
    def from_open_clip(cls, cfg: dict) -> Preprocess:
        """From open_clip's ``model.visual.preprocess_cfg`` dict (size may be an int or (H, W))."""
        size = cfg.get("size", 224)
        if isinstance(size, (list, tuple)):
            if size[0] != size[1]:
                raise ValueError(f"only square encoder inputs are supported, got size {size}")
            size = size[0]
        mean = cfg.get("mean", OPENAI_MEAN)
        std = cfg.get("std", OPENAI_STD)
        mean = (mean,) * 3 if isinstance(mean, (int, float)) else tuple(mean)
        std = (std,) * 3 if isinstance(std, (int, float)) else tuple(std)
        interp = cfg.get("interpolation", "bicubic")
        interp = interp if interp in _KERNELS else "bicubic"
        known = {"size", "mean", "std", "interpolation"}
        extra = {
            k: v for k, v in cfg.items() if k not in known and isinstance(v, (int, float, str))
        }
        return cls(size=int(size), mean=mean, std=std, interpolation=interp, extra=extra)


def _cubic(x: np.ndarray, a: float = -0.5) -> np.ndarray:
    x = np.abs(x)
    return np.where(
        x < 1.0,
        ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0,
        np.where(x < 2.0, (((x - 5.0) * x + 8.0) * x - 4.0) * a, 0.0),
    )


def _linear(x: np.ndarray) -> np.ndarray:
    return np.clip(1.0 - np.abs(x), 0.0, None)


_KERNELS = {"bicubic": (_cubic, 2.0), "bilinear": (_linear, 1.0)}


def _weights(n_in: int, n_out: int, interpolation: str) -> np.ndarray:
    """(n_out, n_in) float32 resampling matrix, rows summing to 1."""
    kernel, support = _KERNELS[interpolation]
    scale = n_in / n_out
    fscale = max(scale, 1.0)
    centre = (np.arange(n_out) + 0.5) * scale  # (n_out,)
    x = (np.arange(n_in)[None, :] + 0.5 - centre[:, None]) / fscale
    w = kernel(x) * (np.abs(x) < support)
    w /= w.sum(axis=1, keepdims=True)
    return w.astype(np.float32)


def resize(img: np.ndarray, size: int, interpolation: str = "bicubic") -> np.ndarray:
    """Resize a square (S, S, 3) float image to (size, size, 3), antialiased, clipped to [0, 1]."""
    check_shape(img, ("S", "S", 3), "img")
    s = img.shape[0]
    img = np.ascontiguousarray(img, dtype=np.float32)
    if s == size:
        return np.clip(img, 0.0, 1.0)
    w = _weights(s, size, interpolation)  # (size, s)
    # horizontal pass first, clipped, then vertical (PIL's order and clamping)
    cols = np.clip(np.einsum("js,isc->ijc", w, img, optimize=True), 0.0, 1.0)  # (s, size, 3)
    out = (w @ cols.reshape(s, size * 3)).reshape(size, size, 3)
    return np.clip(out, 0.0, 1.0).astype(np.float32)


def mask_box(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """Inclusive box ``(r0, r1, c0, c1)`` of a (H, W) bool mask, None when it is empty."""
    mask = np.asarray(mask, bool)
    check_shape(mask, ("H", "W"), "mask")
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return int(rows[0]), int(rows[-1]), int(cols[0]), int(cols[-1])


def square_crop(color: np.ndarray, mask: np.ndarray, cfg: CropConfig) -> np.ndarray | None:
    """The object on the background, cut to a square around its mask (steps 1–3).

    Args:
        color: (H, W, 3) float in [0, 1] (uint8 is accepted and divided by 255).
        mask: (H, W) bool.

    Returns:
        (s, s, 3) float32, or None when the mask has fewer than ``cfg.min_pixels`` pixels.
    """
    color = _as_float_color(color)
    mask = np.asarray(mask, bool)
    check_shape(mask, color.shape[:2], "mask")
    mask = mask.astype(bool)
    box = mask_box(mask)
    if box is None or int(mask.sum()) < cfg.min_pixels:
        return None
    r0, r1, c0, c1 = box
    side = max(1, math.ceil(max(r1 - r0 + 1, c1 - c0 + 1) * (1.0 + 2.0 * cfg.margin)))
    top = int(round((r0 + r1 + 1) / 2.0 - side / 2.0))
    left = int(round((c0 + c1 + 1) / 2.0 - side / 2.0))
    out = np.empty((side, side, 3), np.float32)
    out[:] = np.asarray(cfg.background, np.float32)
    H, W = mask.shape
    ya, yb = max(top, 0), min(top + side, H)
    xa, xb = max(left, 0), min(left + side, W)
    m = mask[ya:yb, xa:xb]
    region = out[ya - top : yb - top, xa - left : xb - left]
    region[m] = color[ya:yb, xa:xb][m]
    return out


def normalize(img: np.ndarray, pre: Preprocess) -> np.ndarray:
    """(S, S, 3) in [0, 1] → (3, S, S) float32, ``(img − mean) / std`` per channel."""
    img = np.asarray(img, np.float32)
    check_shape(img, ("S", "S", 3), "img")
    mean = np.asarray(pre.mean, np.float32)
    std = np.asarray(pre.std, np.float32)
    return np.ascontiguousarray(((img - mean) / std).transpose(2, 0, 1), dtype=np.float32)


def prepare(
    color: np.ndarray, mask: np.ndarray, crop: CropConfig, pre: Preprocess
) -> np.ndarray | None:
    """One view → encoder input (3, size, size) float32, or None if the mask is too small."""
    sq = square_crop(color, mask, crop)
    if sq is None:
        return None
    return normalize(resize(sq, pre.size, pre.interpolation), pre)


def prepare_batch(
    colors: np.ndarray, masks: np.ndarray, crop: CropConfig, pre: Preprocess
) -> tuple[np.ndarray, np.ndarray]:
    """Views → encoder inputs.

    Args:
        colors: (N, H, W, 3) float in [0, 1] (or uint8).
        masks: (N, H, W) bool.

    Returns:
        ``(inputs, valid)``: (M, 3, size, size) float32 for the M views whose mask is big enough,
        and (N,) bool saying which views those are.
    """
    check_shape(colors, ("N", "H", "W", 3), "colors")
    check_shape(masks, colors.shape[:3], "masks")
    out, valid = [], np.zeros(colors.shape[0], bool)
    for i in range(colors.shape[0]):
        x = prepare(colors[i], masks[i], crop, pre)
        if x is not None:
            out.append(x)
            valid[i] = True
    s = pre.size
    arr = np.stack(out) if out else np.zeros((0, 3, s, s), np.float32)
    return arr, valid


def thumbnail(color: np.ndarray, mask: np.ndarray, size: int, crop: CropConfig) -> np.ndarray:
    """A (size, size, 3) uint8 picture of the object (its crop; the whole view if the mask is empty)."""
    sq = square_crop(color, mask, CropConfig(crop.margin, crop.background, min_pixels=1))
    if sq is None:
        color = _as_float_color(color)
        side = max(color.shape[:2])
        sq = np.empty((side, side, 3), np.float32)
        sq[:] = np.asarray(crop.background, np.float32)
        sq[: color.shape[0], : color.shape[1]] = color
    return np.round(resize(sq, size, "bilinear") * 255.0).astype(np.uint8)


def _as_float_color(color: np.ndarray) -> np.ndarray:
    check_shape(color, ("H", "W", 3), "color")
    if color.dtype == np.uint8:
        return color.astype(np.float32) / 255.0
    return np.asarray(color, np.float32)
