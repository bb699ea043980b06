"""One posed RGB-D frame with instance ids, and the depth clean-ups that map a frame to a frame."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from online.shapes import check_shape


@dataclass
class Frame:
    """One posed RGB-D frame with instance ids (conventions of :mod:`online.camera`)."""

    color: np.ndarray
    """(H, W, 3) float32 in [0, 1]."""
    depth: np.ndarray
    """(H, W) float32 z-depth in metres, 0 where invalid."""
    instances: np.ndarray
    """(H, W) int64 instance ids, 0 = none / background."""
    K: np.ndarray
    """(3, 3) float64."""
    T_world_cam: np.ndarray
    """(4, 4) float64 camera-to-world."""
    classes: dict | None = None
    """Per instance id of this frame its class name, when the masks came with them (a
    segmenter's per-frame ``<stem>.json``); None: not known."""

    @property
    def hw(self) -> tuple[int, int]:
        """(H, W) of the images."""
        return tuple(np.shape(self.depth)[:2])


def check_frame(frame: Frame):
    """A frame's fields as mapping and fusion use them, checked: colour float32 (H, W, 3) in
    [0, 1] (uint8 is scaled by 1/255), depth float32 (H, W) with non-finite values 0, instances
    (H, W), K (3, 3) and T_world_cam (4, 4) float64. ValueError naming the field otherwise.

    Returns (color, depth, instances, K, T_world_cam)."""
    if not isinstance(frame, Frame):
        raise TypeError(f"need an online.sequences.Frame, got {type(frame).__name__}")
    depth = np.asarray(check_shape(frame.depth, ("H", "W"), "depth"), np.float32)
    H, W = depth.shape
    instances = np.asarray(check_shape(frame.instances, (H, W), "instances"))
    color = np.asarray(check_shape(frame.color, (H, W, 3), "color"))
    K = np.asarray(check_shape(frame.K, (3, 3), "K"), np.float64)
    T = np.asarray(check_shape(frame.T_world_cam, (4, 4), "T_world_cam"), np.float64)
    if color.dtype == np.uint8:
        color = color.astype(np.float32) / np.float32(255.0)
    color = np.asarray(color, np.float32)
    return color, np.nan_to_num(depth, nan=0.0, posinf=0.0, neginf=0.0), instances, K, T


def eroded(frame: Frame, pixels: int, ignore_ids=(0,)) -> Frame:
    """The frame with object depths near another id dropped (:func:`erode_object_depth`; 0
    pixels: the frame itself)."""
    if pixels <= 0:
        return frame
    return replace(
        frame, depth=erode_object_depth(frame.depth, frame.instances, pixels, ignore_ids)
    )


def filter_object_depth(
    depth: np.ndarray,
    instances: np.ndarray,
    alpha: float = 1.5,
    bins: int = 15,
    depth_range: tuple[float, float] = (0.0, 6.0),
    min_share: float = 0.05,
    ignore_ids=(0,),
) -> np.ndarray:
    """The paper's depth outlier removal for real sequences (ScanNet, §3.3), per object k:

    1. drop depths outside [m_k − α s_k, m_k + α s_k] (mean, std of the mask's depths; α = 1.5);
    2. histogram the mask's depths in ``bins`` (15) bins over ``depth_range`` ([0, 6] m) and keep
       only bins holding at least ``min_share`` (5 %) of them.

    Both statistics are taken over the object's valid (> 0) depths before filtering. Dropped
    depths become 0 (invalid). Args: depth (H, W) metres; instances (H, W). Returns a copy.
    """
    depth = np.asarray(depth, np.float32)
    instances = np.asarray(instances)
    check_shape(depth, ("H", "W"), "depth")
    check_shape(instances, depth.shape, "instances")
    out = depth.copy()
    lo, hi = depth_range
    for iid in np.unique(instances):
        if iid in ignore_ids:
            continue
        sel = (instances == iid) & (depth > 0)
        d = depth[sel]
        if len(d) == 0:
            continue
        m, s = float(d.mean()), float(d.std())
        keep = (d >= m - alpha * s) & (d <= m + alpha * s)
        counts, edges = np.histogram(d, bins=bins, range=(lo, hi))
        b = np.clip(np.searchsorted(edges, d, side="right") - 1, 0, bins - 1)
        keep &= (counts[b] >= min_share * len(d)) & (d >= lo) & (d <= hi)
        vals = out[sel]
        vals[~keep] = 0.0
        out[sel] = vals
    return out


def erode_object_depth(
    depth: np.ndarray, instances: np.ndarray, pixels: int, ignore_ids=(0,)
) -> np.ndarray:
    """The paper's mask erosion for real sequences (§3.3, "erode object masks by few pixels"):
    depths of object pixels within ``pixels`` (Chebyshev distance) of a pixel of another id are
    dropped (set to 0). Ids and ignored pixels are kept, so the dropped band is neither object
    surface nor empty space for the mapper (as any depth hole in a mask). A pixel is in the
    band when the (2·pixels + 1)² window around it holds more than one id (image borders do not
    count). Args: depth (H, W) metres; instances (H, W). Returns a copy."""
    from scipy import ndimage

    depth = np.asarray(depth, np.float32)
    instances = np.asarray(instances)
    check_shape(depth, ("H", "W"), "depth")
    check_shape(instances, depth.shape, "instances")
    if pixels < 0:
        raise ValueError(f"pixels must be >= 0, got {pixels}")
    out = depth.copy()
    if pixels == 0:
        return out
    size = 2 * pixels + 1
    lo = ndimage.minimum_filter(instances, size=size, mode="nearest")
    hi = ndimage.maximum_filter(instances, size=size, mode="nearest")
    band = (lo != hi) & ~np.isin(instances, list(ignore_ids))
    out[band] = 0.0
    return out
