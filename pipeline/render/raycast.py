"""The default backend: exact ray casting with Open3D's ``RaycastingScene`` (Embree inside).

One ray per pixel, through the pixel centre (``d = R·K⁻¹[u, v, 1]ᵀ``, so ``t`` = z-depth).

One-sided surfaces: a hit whose face normal ``n_f = (v1 − v0) × (v2 − v0)`` satisfies
``n_f · d > 0`` is a back face; the ray passes through it and is cast again from just past the
hit (``t ← t + t_hit + ε``, ε = 2·10⁻⁵ ρ with ρ the bounding radius), vectorised over the rays
still going, until it reaches a front face, misses, or has crossed ``max_passes`` back faces.

Colour at a front hit with barycentrics (1 − u − v, u, v) of vertices (0, 1, 2):
``albedo = (1 − u − v)·c0 + u·c1 + v·c2``; with ``shading="headlight"``
``colour = albedo · (a + (1 − a)·max(0, n·l)·[n·(−d) > 0])`` where n is the normalised
interpolated vertex normal, l = −z_cam (toward the camera) and a the ambient fraction.
"""

from __future__ import annotations

import time

import numpy as np

from online.camera import project
from pipeline.render.common import ViewBuffer, check_cameras, local_pose, pixel_dirs_cam
from pipeline.render.mesh import RenderMesh


class RaycastRenderer:
    """One mesh in an Open3D ray-casting scene, in the mesh's centred frame."""

    def __init__(self, mesh: RenderMesh, cfg):
        import open3d as o3d

        self.cfg = cfg
        self.offset = mesh.center
        local = mesh.translated(-self.offset)
        self.vertices = local.vertices
        self.faces = local.faces
        self.colors = local.colors
        self.normals = local.normals
        self.face_normals = local.face_normals().astype(np.float32)  # (F, 3)
        self.eps = np.float32(2e-5 * max(mesh.radius, 1e-6))
        self.scene = o3d.t.geometry.RaycastingScene(nthreads=cfg.threads)
        self.scene.add_triangles(
            o3d.core.Tensor(local.vertices.astype(np.float32)),
            o3d.core.Tensor(local.faces.astype(np.uint32)),
        )
        self._o3d = o3d
        self._dirs_cache: dict = {}
        self.n_rays = 0
        self.cast_seconds = 0.0

    def _cast(self, rays: np.ndarray):
        t0 = time.perf_counter()
        ans = self.scene.cast_rays(
            self._o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays)), nthreads=self.cfg.threads
        )
        out = ans["t_hit"].numpy(), ans["primitive_ids"].numpy(), ans["primitive_uvs"].numpy()
        self.cast_seconds += time.perf_counter() - t0
        self.n_rays += len(rays)
        return out

    def trace(self, rays: np.ndarray):
        """First front-face hit of each ray, passing through back faces.

        Args: rays (R, 6) float32 origins and directions (local frame).
        Returns: t (R,) float32 (inf = miss), prim (R,) int64 (-1 = miss), uv (R, 2) float32.
        """
        t, prim, uv = self._cast(rays)
        prim = prim.astype(np.int64)
        hit = np.flatnonzero(np.isfinite(t))
        back = hit[np.einsum("ij,ij->i", self.face_normals[prim[hit]], rays[hit, 3:]) > 0]
        prim[np.isinf(t)] = -1
        t_acc = np.zeros(len(back), np.float32)
        idx = back
        for _ in range(self.cfg.max_passes - 1):
            if len(idx) == 0:
                break
            t_acc = t_acc + t[idx] + self.eps
            sub = rays[idx].copy()
            sub[:, :3] += t_acc[:, None] * sub[:, 3:]
            ts, ps, uvs = self._cast(sub)
            hit = np.isfinite(ts)
            is_back = np.zeros(len(idx), bool)
            is_back[hit] = np.einsum("ij,ij->i", self.face_normals[ps[hit]], sub[hit, 3:]) > 0
            front = hit & ~is_back
            t[idx] = np.where(front, t_acc + ts, np.inf)
            prim[idx] = np.where(front, ps, -1)
            uv[idx[front]] = uvs[front]
            idx, t_acc = idx[is_back], t_acc[is_back]
            t[idx] = ts[is_back]
        if len(idx):  # still behind back faces after max_passes: misses
            t[idx], prim[idx] = np.inf, -1
        return t, prim, uv

    def shade(self, prim: np.ndarray, uv: np.ndarray, dirs: np.ndarray, forward: np.ndarray):
        """Colour of front hits: prim (M,), uv (M, 2), dirs (M, 3), forward (3,). Returns (M, 3)."""
        f = self.faces[prim]  # (M, 3)
        w = np.stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)  # (M, 3)
        albedo = np.einsum("mk,mkc->mc", w, self.colors[f])
        if self.cfg.shading == "unlit":
            return albedo
        n = np.einsum("mk,mkc->mc", w, self.normals[f])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        cos_l = np.maximum(0.0, -(n @ forward.astype(np.float32)))
        facing = np.einsum("ij,ij->i", n, dirs) < 0
        a = self.cfg.ambient
        return albedo * (a + (1.0 - a) * cos_l * facing)[:, None]

    def footprint(self, K: np.ndarray, T_local: np.ndarray, width: int, height: int):
        """Pixel rectangle (u0, u1, v0, v1), end-exclusive, holding every projected vertex.

        Triangles project to triangles for a camera in front of all vertices, so no hit can fall
        outside the projected vertices' bounding box; a camera among the vertices gets the image.
        """
        uv, z = project(self.vertices, K, T_local)
        if (z <= 1e-9).any():
            return 0, width, 0, height
        lo = np.floor(uv.min(axis=0)).astype(int) - 1
        hi = np.ceil(uv.max(axis=0)).astype(int) + 2
        u0, v0 = np.maximum(lo, 0)
        u1, v1 = min(hi[0], width), min(hi[1], height)
        return int(u0), int(max(u1, u0)), int(v0), int(max(v1, v0))

    def render_view(self, K: np.ndarray, T_world_cam: np.ndarray, width: int, height: int, out):
        """Render one camera into ``out = (color (H, W, 3), depth (H, W), mask (H, W))``.

        The outputs must hold the background colour, 0 and False; only hits are written.
        """
        key = (K.tobytes(), width, height)
        if key not in self._dirs_cache:
            d = pixel_dirs_cam(K, width, height).astype(np.float32).reshape(height, width, 3)
            self._dirs_cache = {key: d}
        T = local_pose(T_world_cam, self.offset)
        u0, u1, v0, v1 = self.footprint(K, T, width, height)
        if u1 <= u0 or v1 <= v0:
            return
        d_cam = self._dirs_cache[key][v0:v1, u0:u1].reshape(-1, 3)
        rays = np.empty((len(d_cam), 6), np.float32)
        rays[:, :3] = T[:3, 3]
        rays[:, 3:] = d_cam @ T[:3, :3].T.astype(np.float32)
        t, prim, uv = self.trace(rays)
        hit = prim >= 0
        h, w = v1 - v0, u1 - u0
        color, depth, mask = (a[v0:v1, u0:u1] for a in out)
        mask[:] = hit.reshape(h, w)
        depth[:] = np.where(hit, t, 0.0).reshape(h, w)
        rgb = np.empty((len(hit), 3), np.float32)
        rgb[:] = self.cfg.background
        rgb[hit] = self.shade(prim[hit], uv[hit], rays[hit, 3:], T[:3, 2])
        color[:] = rgb.reshape(h, w, 3)


def render_views(mesh: RenderMesh, K, T_world_cam, width: int, height: int, cfg, progress=None):
    """Render every camera with :class:`RaycastRenderer`. Returns a ViewSet (meta has timings)."""
    K, T = check_cameras(K, T_world_cam)
    t0 = time.perf_counter()
    r = RaycastRenderer(mesh, cfg)
    buf = ViewBuffer(len(K), height, width, cfg.background)
    for i in range(len(K)):
        r.render_view(K[i], T[i], width, height, (buf.color[i], buf.depth[i], buf.mask[i]))
        if progress is not None:
            progress()
    seconds = time.perf_counter() - t0
    meta = {
        "backend": "raycast",
        "render_seconds": seconds,
        "rays": r.n_rays,
        "cast_seconds": r.cast_seconds,
        "rays_per_second": r.n_rays / max(r.cast_seconds, 1e-9),
    }
    return buf.viewset(K, T, meta)
