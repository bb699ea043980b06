"""Pieces shared by the three backends: camera checks, pixel rays, output buffers."""

from __future__ import annotations

import numpy as np

from online.views import ViewSet


def check_cameras(K: np.ndarray, T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validate stacked cameras: K (N, 3, 3), T_world_cam (N, 4, 4). Returns float64 copies."""
    K = np.asarray(K, dtype=np.float64)
    T = np.asarray(T_world_cam, dtype=np.float64)
    if K.ndim != 3 or K.shape[1:] != (3, 3):
        raise ValueError(f"K must be (N, 3, 3), got {K.shape}")
    if T.ndim != 3 or T.shape[1:] != (4, 4) or len(T) != len(K):
        raise ValueError(f"T_world_cam must be ({len(K)}, 4, 4), got {T.shape}")
    if not (np.isfinite(K).all() and np.isfinite(T).all()):
        raise ValueError("K and T_world_cam must be finite")
    return K, T


def check_square_pixels(K: np.ndarray, backend: str) -> None:
    """Mitsuba and Blender cameras take one focal length: require fx == fy and no skew."""
    for k in np.asarray(K).reshape(-1, 3, 3):
        if abs(k[0, 0] - k[1, 1]) > 1e-9 * k[0, 0] or abs(k[0, 1]) > 1e-12:
            raise ValueError(
                f"the {backend} backend needs fx == fy and zero skew, got K={k.tolist()}"
            )


def pixel_dirs_cam(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """Camera-frame ray directions ``K⁻¹ [u, v, 1]ᵀ`` through every pixel centre, row-major.

    Their z component is 1, so a hit's ray parameter is its z-depth. Returns: (H*W, 3) float64.
    """
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
    return pix @ np.linalg.inv(np.asarray(K, dtype=np.float64)).T


def zdepth_from_distance(distance: np.ndarray, K: np.ndarray, z0: float = 0.0) -> np.ndarray:
    """Convert ray distance (H, W) to z-depth: ``z = z0 + dist / ‖K⁻¹ [u, v, 1]ᵀ‖``.

    ``z0`` is the z-depth of the ray origins (Mitsuba starts camera rays on the near plane).
    """
    H, W = distance.shape
    norm = np.linalg.norm(pixel_dirs_cam(K, W, H), axis=1).reshape(H, W)
    return (z0 + distance / norm).astype(np.float32)


class ViewBuffer:
    """Preallocated output arrays of N views, filled one view at a time."""

    def __init__(self, n: int, height: int, width: int, background=(0.0, 0.0, 0.0)):
        self.background = np.asarray(background, np.float32)
        self.color = np.zeros((n, height, width, 3), np.float32)  # (N, H, W, 3)
        if self.background.any():
            self.color[:] = self.background
        self.depth = np.zeros((n, height, width), np.float32)  # (N, H, W)
        self.mask = np.zeros((n, height, width), bool)  # (N, H, W)

    def put(self, i: int, color: np.ndarray, depth: np.ndarray, mask: np.ndarray) -> None:
        """Store view ``i``; colour and depth are reset to background / 0 outside the mask."""
        mask = np.asarray(mask, bool)
        self.mask[i] = mask
        self.depth[i] = np.where(mask, depth, 0.0)
        self.color[i] = np.where(mask[..., None], np.clip(color, 0.0, 1.0), self.background)

    def viewset(self, K: np.ndarray, T_world_cam: np.ndarray, meta: dict) -> ViewSet:
        """The filled buffers as a :class:`~online.views.ViewSet`."""
        return ViewSet(self.color, self.depth, self.mask, K, T_world_cam, meta=dict(meta))


def local_pose(T_world_cam: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Pose in the object-centred frame used inside the renderers (world minus ``offset``)."""
    T = np.array(T_world_cam, dtype=np.float64)
    T[:3, 3] -= offset
    return T
