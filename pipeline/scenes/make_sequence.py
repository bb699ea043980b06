"""``priorlib make-sequence SCENE -o SEQ``: an RGB-D sequence of a Replica scene for mapping.

Renders a Replica-format scene (``habitat/mesh_semantic.ply`` + ``info_semantic.json``) along a
circle around its objects into vMAP's Replica sequence layout (:mod:`online.sequences`): colour
(vertex colours interpolated), z-depth, instance ids (the faces' ``object_id``), class ids
(``id_to_label``), the scene's class table (``info_semantic.json``: background classes by
name) and ``traj_w_c.txt``. Exact ray casting with priorlib's one caster
(:mod:`online.raycast.onesided`), one-sided like Replica's surfaces (a wall seen from behind
lets the view through). Cameras: ``frames`` poses on a
circle at ``elevation`` degrees, looking at the centre of the non-background objects (the box
of their 2–98 % vertex percentiles, so stray faces do not count), at a distance that fits
that box's sphere in view; Replica's camera (1200×680, fx = fy = 600)
scaled to ``width``. Real Replica sequences come with the dataset; this makes test and demo
sequences of any Replica-format scene.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from online.camera import camera_rays, look_at, scale_intrinsics
from online.errors import InputError
from online.raycast import OneSidedCaster
from online.sequences import REPLICA_K, VMAP_BACKGROUND_CLASS_IDS, Frame, write_vmap_replica
from pipeline.sources.ingest import load_replica_mesh


@dataclass
class SequenceSpec:
    """What :func:`make_sequence` renders."""

    frames: int = 60
    """Number of frames (poses on one circle)."""
    width: int = 600
    """Image width; height and intrinsics are Replica's scaled (1200×680 → width × 0.567 width)."""
    elevation: float = 30.0
    """Camera elevation above the objects' centre, degrees."""
    margin: float = 1.3
    """Distance factor over the one that just fits the objects' bounding sphere in view."""
    azimuth_start: float = 0.0
    """Azimuth of the first pose, degrees (0: +x of the objects' centre)."""
    azimuth_span: float = 360.0
    """Degrees of the circle the poses cover: pose i at start + span · i / frames (an arc of
    less than 360 sees some sides only: two trajectories, one of the fronts, one of the
    backs)."""


def make_sequence(src: str | Path, out: str | Path, spec: SequenceSpec | None = None) -> dict:
    """Render the sequence (module docstring). Returns a summary (frames, size, objects seen)."""

    spec = spec or SequenceSpec()
    if not -90.0 < spec.elevation < 90.0:  # also refuses NaN
        raise InputError(None, f"elevation must be in (-90, 90) degrees, got {spec.elevation}")
    if not (np.isfinite(spec.azimuth_start) and 0 < spec.azimuth_span <= 360):
        raise InputError(
            None,
            f"need a finite azimuth start and a span in (0, 360] degrees, got "
            f"{spec.azimuth_start}, {spec.azimuth_span}",
        )
    if spec.frames < 1 or not 8 <= spec.width <= 8192:
        raise InputError(
            None, f"need frames >= 1 and width in 8..8192, got {spec.frames}, {spec.width}"
        )
    m = load_replica_mesh(Path(src))
    V, C, tris, oid = m["vertices"], m["colors"], m["triangles"], m["object_id"]
    labels = _labels(m["info"], oid)
    obj = ~np.isin(labels, VMAP_BACKGROUND_CLASS_IDS) & (labels >= 0)  # (T,) object triangles
    if not obj.any():
        raise InputError(m["path"], "the scene has no non-background object to look at")
    pts = V[np.unique(tris[obj])].astype(np.float64)
    lo, hi = np.percentile(pts, 2, axis=0), np.percentile(pts, 98, axis=0)  # stray faces aside
    centre, radius = (lo + hi) / 2, np.linalg.norm(hi - lo) / 2
    s = spec.width / 1200.0
    K = scale_intrinsics(REPLICA_K, s)
    W, H = spec.width, int(round(680 * s))
    half_fov = np.arctan((H / 2) / K[1, 1])
    dist = spec.margin * radius / np.sin(half_fov)
    caster = OneSidedCaster(V, tris)
    col = C.astype(np.float32) / 255.0
    frames, classes, seen = [], [], set()
    el = np.deg2rad(spec.elevation)
    for i in range(spec.frames):
        a = np.deg2rad(spec.azimuth_start) + np.deg2rad(spec.azimuth_span) * i / spec.frames
        eye = centre + dist * np.array([np.cos(el) * np.cos(a), np.cos(el) * np.sin(a), np.sin(el)])
        T = look_at(eye, centre)
        o, d = camera_rays(K, T, W, H)
        t, prim, uv = caster.trace_world(o, d)
        hit = prim >= 0
        tri = tris[prim[hit]]
        b1, b2 = uv[hit, :1], uv[hit, 1:]
        color = np.zeros((H * W, 3), np.float32)
        color[hit] = (1 - b1 - b2) * col[tri[:, 0]] + b1 * col[tri[:, 1]] + b2 * col[tri[:, 2]]
        inst = np.zeros(H * W, np.int64)
        inst[hit] = oid[prim[hit]]
        cls = np.zeros(H * W, np.int64)
        cls[hit] = np.maximum(labels[prim[hit]], 0)
        depth = np.where(hit, t, 0.0).astype(np.float32)
        seen.update(np.unique(inst[hit & obj[np.where(hit, prim, 0)]]).tolist())
        frames.append(Frame(color.reshape(H, W, 3), depth.reshape(H, W), inst.reshape(H, W), K, T))
        classes.append(cls.reshape(H, W))
    table = [
        c
        for c in m["info"].get("classes") or []
        if isinstance(c, dict) and "id" in c and "name" in c
    ]
    write_vmap_replica(out, frames, classes, class_table=table or None)
    return {
        "frames": spec.frames,
        "width": W,
        "height": H,
        "K": K.tolist(),
        "objects_seen": sorted(int(x) for x in seen),
    }


def _labels(info: dict, tri_oid: np.ndarray) -> np.ndarray:
    """Class id of each triangle's instance (``id_to_label``, else ``objects[].class_id``; −1
    when unknown)."""
    table = {int(o["id"]): int(o.get("class_id", -1)) for o in info.get("objects", [])}
    id_to_label = info.get("id_to_label") or []
    for i, lab in enumerate(id_to_label):
        if lab is not None:
            table[i] = int(lab)
    uniq, inv = np.unique(tri_oid, return_inverse=True)
    return np.array([table.get(int(u), -1) for u in uniq], np.int64)[inv]
