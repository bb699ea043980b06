"""Ray casting of triangle meshes (and analytic ellipsoids): one caster, one rule.

- :mod:`online.raycast.onesided`: :class:`OneSidedCaster`, the one-sided rule every renderer of
  priorlib follows (Open3D ``RaycastingScene``);
- :mod:`online.raycast.meshes`: views and mapping frames of meshes made with it;
- :mod:`online.raycast.analytic`: the same views of ellipsoids with NumPy alone (no Open3D).

The render stage's ray-cast backend (``pipeline.render.raycast_backend``) is this caster with
a compiled back-face test and a footprint that skips empty pixels; its views are the same.
"""

from online.raycast.analytic import ellipsoid_frame, ellipsoid_views, ray_ellipsoid
from online.raycast.meshes import (
    SceneRenderer,
    pattern_colors,
    raycast_views,
    render_mesh,
    scene_frames,
    sphere_poses,
)
from online.raycast.onesided import EPS_REL, MAX_PASSES, OneSidedCaster

__all__ = [
    "EPS_REL",
    "MAX_PASSES",
    "OneSidedCaster",
    "SceneRenderer",
    "ellipsoid_frame",
    "ellipsoid_views",
    "pattern_colors",
    "ray_ellipsoid",
    "raycast_views",
    "render_mesh",
    "scene_frames",
    "sphere_poses",
]
