"""The one ray caster of priorlib: exact, one-sided, Open3D's ``RaycastingScene`` (Embree).

The rule (every user follows it: the render stage, ``make-sequence``, ``import-niceslam``, the
evaluation sheet, the benchmarks and the tests):

- a hit whose face normal ``n_f = (v1 − v0) × (v2 − v0)`` satisfies ``n_f · d > 0`` is a back
  face (counter-clockwise = front); the ray passes through it and is cast again from just past
  the hit, ``t ← t + t_hit + ε`` with ``ε = 2·10⁻⁵ ρ`` (ρ the radius of the mesh's bounding
  sphere about its box centre), until it reaches a front face, misses, or has crossed
  ``max_passes − 1`` back faces (then it is a miss);
- the scene holds the mesh in its own centred frame (``vertices − centre``, float32), so hits
  keep their precision far from the origin; :meth:`OneSidedCaster.trace_world` takes world rays.

With ``d = R·K⁻¹[u, v, 1]ᵀ`` (camera-frame z = 1, :func:`online.camera.camera_rays`) the hit
distance ``t`` is the z-depth.
"""

from __future__ import annotations

import time

import numpy as np

from online.shapes import check_shape

EPS_REL = 2e-5
"""ε / ρ of the pass-through step (see the module docstring)."""
MAX_PASSES = 32
"""Casts per ray at most: the first and up to 31 past back faces."""


class OneSidedCaster:
    """A triangle mesh in a ray-casting scene, cast one-sided (module docstring).

    Args:
        vertices: (V, 3) float; faces: (F, 3) int (counter-clockwise = front).
        center: the frame the scene holds the mesh in (default: its box centre; pass zeros for
            vertices already centred).
        threads: Embree threads (0: all).
        max_passes: casts per ray at most (:data:`MAX_PASSES`).
    """

    def __init__(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        center: np.ndarray | None = None,
        threads: int = 0,
        max_passes: int = MAX_PASSES,
    ):
        import open3d as o3d

        v = check_shape(np.asarray(vertices, np.float64), ("V", 3), "vertices")
        f = check_shape(np.asarray(faces), ("F", 3), "faces")
        if len(v) == 0 or len(f) == 0:
            raise ValueError(
                f"need vertices (V > 0, 3) and faces (F > 0, 3), got {v.shape}, {f.shape}"
            )
        self.center = 0.5 * (v.min(0) + v.max(0)) if center is None else np.asarray(center, float)
        local = v - self.center
        self.radius = float(np.linalg.norm(local, axis=1).max())
        self.eps = np.float32(EPS_REL * max(self.radius, 1e-6))
        self.max_passes = int(max_passes)
        self.threads = int(threads)
        self.faces = np.ascontiguousarray(f, dtype=np.int64)  # (F, 3)
        v0, v1, v2 = (local[self.faces[:, k]] for k in range(3))
        self.face_normals = np.cross(v1 - v0, v2 - v0).astype(np.float32)  # (F, 3)
        self.scene = o3d.t.geometry.RaycastingScene(nthreads=self.threads)
        self.scene.add_triangles(
            o3d.core.Tensor(local.astype(np.float32)), o3d.core.Tensor(self.faces.astype(np.uint32))
        )
        self._o3d = o3d
        self.n_rays = 0
        self.cast_seconds = 0.0

    def cast(self, rays: np.ndarray):
        """One cast, two-sided: rays (R, 6) float32 (local frame). Returns t (R,) float32
        (inf = miss), prim (R,) int32 (−1 = miss), uv (R, 2) float32 barycentrics."""
        t0 = time.perf_counter()
        ans = self.scene.cast_rays(
            self._o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays)), nthreads=self.threads
        )
        t = ans["t_hit"].numpy()
        prim = ans["primitive_ids"].numpy().view(np.int32)  # INVALID_ID = 2³² − 1 reads as −1
        uv = ans["primitive_uvs"].numpy()
        self.cast_seconds += time.perf_counter() - t0
        self.n_rays += len(rays)
        return t, prim, uv

    def back_faces(self, prim: np.ndarray, rays: np.ndarray) -> np.ndarray:
        """Which hits (prim ≥ 0) of rays (R, 6) see their face from behind: ``n_f · d > 0``.
        Returns (R,) bool."""
        back = np.zeros(len(prim), bool)
        hit = np.flatnonzero(prim >= 0)
        back[hit] = np.einsum("ij,ij->i", self.face_normals[prim[hit]], rays[hit, 3:]) > 0
        return back

    def trace(self, rays: np.ndarray):
        """First front-face hit of each ray, passing through back faces (the rule above).

        Args: rays (R, 6) float32 origins and directions in the local (centred) frame.
        Returns: t (R,) float32 (inf = miss), prim (R,) int32 (−1 = miss), uv (R, 2) float32.
        """
        rays = np.ascontiguousarray(check_shape(rays, ("R", 6), "rays"), np.float32)
        t, prim, uv = self.cast(rays)
        idx = np.flatnonzero(self.back_faces(prim, rays))
        t_acc = np.zeros(len(idx), np.float32)
        for _ in range(self.max_passes - 1):
            if len(idx) == 0:
                break
            t_acc = t_acc + t[idx] + self.eps
            sub = rays[idx]
            sub[:, :3] += t_acc[:, None] * sub[:, 3:]
            ts, ps, uvs = self.cast(sub)
            is_back = self.back_faces(ps, sub)
            front = (ps >= 0) & ~is_back
            t[idx] = np.where(front, t_acc + ts, np.inf)
            prim[idx] = np.where(front, ps, -1)
            uv[idx[front]] = uvs[front]
            idx, t_acc = idx[is_back], t_acc[is_back]
            t[idx] = ts[is_back]
        if len(idx):  # still behind back faces after max_passes: misses
            t[idx], prim[idx] = np.inf, -1
        return t, prim, uv

    def trace_world(self, origins: np.ndarray, dirs: np.ndarray):
        """:meth:`trace` of world-frame rays: origins (R, 3), dirs (R, 3) (not normalised: t is
        in units of |d|, the z-depth for camera rays). Returns t (R,) float64 (inf = miss),
        prim (R,) int64 (−1 = miss), uv (R, 2) float32."""
        o = check_shape(np.asarray(origins, np.float64), ("R", 3), "origins") - self.center
        d = check_shape(np.asarray(dirs, np.float64), (len(o), 3), "dirs")
        t, prim, uv = self.trace(np.concatenate([o, d], 1).astype(np.float32))
        return t.astype(np.float64), prim.astype(np.int64), uv
