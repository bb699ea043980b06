"""The render stage: N views per object (colour, z-depth, mask, K, T_world_cam), one-sided.

Backends (``RenderConfig.backend``): ``raycast`` (Open3D ``RaycastingScene``, the default),
``mitsuba`` (Mitsuba 3) and ``blender`` (Cycles through ``bpy``). All three use the same cameras
(:mod:`pipeline.render.cameras`), sample each pixel at its centre, pass through faces seen
from behind, and produce the same data (see ``docs/render.md`` for the measured agreement).
Heavy modules are imported only when a backend runs.
"""

from __future__ import annotations

import importlib

from pipeline.render.cameras import cameras_for
from pipeline.render.render_config import BACKENDS, RenderConfig

__all__ = ["BACKENDS", "RenderConfig", "render_views", "render_object"]

_MODULES = {
    "raycast": "pipeline.render.raycast_backend",
    "mitsuba": "pipeline.render.mitsuba_backend",
    "blender": "pipeline.render.blender_backend",
}


def render_views(
    mesh,
    K,
    T_world_cam,
    width: int,
    height: int,
    cfg: RenderConfig,
    progress=None,
    uint8_color: bool = False,
):
    """Render ``mesh`` (a :class:`~pipeline.render.mesh.RenderMesh`) from the given cameras
    (K (N, 3, 3), T_world_cam (N, 4, 4)) with ``cfg.backend``. Returns a ViewSet, its colour
    float32 in [0, 1] or, with ``uint8_color``, uint8 (quantized view by view: what the render
    stage stores, at a quarter of the memory).

    ``progress()`` is called after each view. A backend whose package is missing raises
    :class:`~online.errors.MissingExtraError` naming the extra to install.
    """
    module = importlib.import_module(_MODULES[cfg.backend])
    return module.render_views(mesh, K, T_world_cam, width, height, cfg, progress, uint8_color)


def render_object(mesh, cfg: RenderConfig, progress=None, uint8_color: bool = False):
    """The ``cfg.views`` seeded cameras around ``mesh`` (:func:`cameras.cameras_for`), rendered
    (:func:`render_views`)."""

    K, T = cameras_for(mesh, cfg)
    return render_views(mesh, K, T, cfg.resolution, cfg.resolution, cfg, progress, uint8_color)
