"""Keyframes synthesized from a retrieved prior (paper §3.2, "Synthesizing keyframes on the fly").

Once an observed object is matched to a library object and registered — ``T_scene_lib`` maps
the library object's frame into the scene — the prior's model renders views from the poses it
was fitted on, moved into the scene:

    T_world_cam = T_scene_lib · T_lib_cam

The rendering itself happens in the library frame (where the model's box is), with 24 points
per ray stratified uniformly over the box (:meth:`ObjectModel.render_rays`, eqs. 1–3); a rigid
motion of camera and object together leaves every image unchanged, so only the poses move.

Targets per pixel, from the rendered colour Ĉ, depth D̂ and mask M̂ (Ĉ and D̂ are M̂-weighted
sums): mask = [M̂ > 0.5]; depth = D̂ / M̂ and colour = clip(Ĉ / M̂, 0, 1) on the mask, 0 elsewhere.
D̂ / M̂ is near the first sample inside the object, on average up to half a sample spacing
behind its surface (0.5–1.5 cm for 24 samples over a 0.3–0.7 m box segment).
Registration's prior points therefore take the depth where the occupancy first crosses ½
(``depth="surface"``, :func:`online.model.render.surface_depth`): with D̂ / M̂ they put
accepted priors 1–1.4 cm towards the camera (``benchmarks/retrieval_geometry.py``). The
mapper's synthesized keyframes keep eq. 2, which mapped priors' objects as well or better
(docs/benchmarks.md).
Views can be rendered smaller than the library's (``size``): K is scaled with
:func:`online.camera.scale_intrinsics`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from online.camera import scale_intrinsics
from online.shapes import check_shape
from online.views import ViewSet

__all__ = [
    "PriorCandidate",
    "check_rigid",
    "synthesize_keyframes",
    "library_prior",
    "library_keyframes",
]


@dataclass(frozen=True)
class PriorCandidate:
    """A library model as a prior for an object being mapped: the model and the views it was
    fitted on, in the library object's own frame — what registration renders points from and
    what :meth:`online.mapping.mapper.ObjectMapper.add_prior` synthesizes keyframes at."""

    model: object
    """The :class:`~online.model.field.ObjectModel` (K = 1)."""
    K: np.ndarray
    """(V, 3, 3) intrinsics of its fit views."""
    T_lib_cam: np.ndarray
    """(V, 4, 4) camera-to-library-frame poses of its fit views."""
    hw: tuple[int, int]
    """(height, width) of its fit views."""
    object_id: str | None = None
    """Its library id, when it came from a library."""

    def synthesize(
        self, T_scene_lib: np.ndarray, views=None, size: int | None = 64, depth: str = "composite"
    ):
        """:func:`synthesize_keyframes` at its fit poses (``views``: indices, None = all)."""
        sel = slice(None) if views is None else np.asarray(views, dtype=np.int64)
        return synthesize_keyframes(
            self.model, self.K[sel], self.T_lib_cam[sel], self.hw, T_scene_lib, size, depth=depth
        )


def check_rigid(T: np.ndarray, name: str = "T_scene_lib") -> np.ndarray:
    """A 4×4 rigid transform (rotation, det +1, and translation) as float64, else ValueError."""
    T = np.asarray(T, dtype=np.float64)
    check_shape(T, (4, 4), name)
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError(f"{name} must be rigid (orthonormal rotation, det +1); got R =\n{R}")
    if not np.allclose(T[3], [0, 0, 0, 1]):
        raise ValueError(f"{name} must end in the row [0, 0, 0, 1], got {T[3]}")
    return T


def synthesize_keyframes(
    model,
    K: np.ndarray,
    T_lib_cam: np.ndarray,
    hw: tuple[int, int],
    T_scene_lib: np.ndarray,
    size: int | None = None,
    n_samples: int = 24,
    depth: str = "composite",
) -> ViewSet:
    """Render a prior from its library poses, placed in the scene.

    Args:
        model: the prior (:class:`~online.model.field.ObjectModel`, K = 1, library frame).
        K: (V, 3, 3) intrinsics and T_lib_cam (V, 4, 4) poses of the views to synthesize
            (e.g. some of the views the prior was fitted on), images of size hw = (H, W).
        T_scene_lib: (4, 4) rigid transform of the library frame into the scene.
        size: render with the longer image side ``size`` (K scaled), None = hw.
        depth: ``composite``, D̂ / M̂ as the paper, or ``surface``, where the occupancy
            crosses ½ (module docstring; :meth:`~online.model.field.ObjectModel.render_rays`).
    Returns: a ViewSet in the scene frame; ``meta["synthetic"] = True``.
    """
    mode = depth
    K = np.asarray(K, dtype=np.float64)
    T_lib_cam = np.asarray(T_lib_cam, dtype=np.float64)
    check_shape(K, ("V", 3, 3), "K")
    check_shape(T_lib_cam, (len(K), 4, 4), "T_lib_cam")
    T = check_rigid(T_scene_lib)
    H, W = int(hw[0]), int(hw[1])
    s = 1.0 if size is None else float(size) / max(H, W)
    h, w = max(1, round(H * s)), max(1, round(W * s))
    Ks = scale_intrinsics(K, s)
    n = len(K)
    color = np.zeros((n, h, w, 3), np.float32)
    depth = np.zeros((n, h, w), np.float32)
    mask = np.zeros((n, h, w), bool)
    for i in range(n):
        r = model.render_view(Ks[i], T_lib_cam[i], w, h, n_samples=n_samples, depth=mode)
        m = r["mask"] > 0.5
        inv = 1.0 / np.maximum(r["mask"][m], 1e-6)
        mask[i] = m
        depth[i][m] = r["depth"][m] * (inv if mode == "composite" else 1.0)
        color[i][m] = np.clip(r["color"][m] * inv[:, None], 0.0, 1.0)
    meta = {"backend": "prior", "synthetic": True, "T_scene_lib": T.tolist()}
    return ViewSet(color, depth, mask, Ks, T @ T_lib_cam, meta=meta)


def library_prior(library, obj_id: str, backend: str = "auto", device: str = "cpu"):
    """A library object as a :class:`PriorCandidate`: its model and the poses it was fitted on
    (the stored model's ``views``)."""
    _, meta = library.model_state(obj_id)
    v = meta.get("views") or {}
    if not {"K", "T_world_cam", "hw"} <= set(v):
        raise ValueError(f"library object {obj_id!r} stores no fit views (K, T_world_cam, hw)")
    model = library.load_model(obj_id, backend=backend, device=device)
    K, T = np.asarray(v["K"], np.float64), np.asarray(v["T_world_cam"], np.float64)
    return PriorCandidate(model, K, T, (int(v["hw"][0]), int(v["hw"][1])), obj_id)


def library_keyframes(
    library,
    obj_id: str,
    T_scene_lib: np.ndarray,
    views=None,
    size: int | None = None,
    backend: str = "auto",
    device: str = "cpu",
) -> ViewSet:
    """:func:`synthesize_keyframes` for an object of an :class:`online.Library`
    (:func:`library_prior`). Args: views: indices of its fit poses (None = all)."""
    return library_prior(library, obj_id, backend, device).synthesize(T_scene_lib, views, size)
