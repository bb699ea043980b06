"""Object-level TSDF fusion: the baseline the paper compares with (TSDF-Fusion [3] in Open3D
[22], one volume per object, the same masks and depth preprocessing as the neural mapper).

Per frame and object k with at least ``min_pixels`` pixels with depth (the mapper's test), the
depth inside k's instance mask — 0 elsewhere, so other objects neither add surface nor carve
space — is fused into k's :class:`open3d.t.geometry.VoxelBlockGrid` (sparse voxel blocks allocated
near the observed surface: no box needed; Open3D's legacy ``ScalableTSDFVolume`` extracts
nothing from such crops in 0.20). For each voxel x the volume keeps the running weighted
mean of the truncated signed distance

    sdf(x) = clip(D(π(x)) − z_cam(x), −τ, τ) / τ,     τ = ``trunc_voxels`` · voxel,

and of the colour at π(x) (weight 1 per observation), over the frames whose pixel π(x) has
depth; its zero crossing, extracted by marching cubes, is the surface (Curless & Levoy).
Only the image rectangle around the mask is integrated (its ``K`` shifted): the same volume
as from the whole image (tested) at a fraction of the cost.

Background (``background=True``): the pixels of ``ignore_ids`` go to one more volume, track id
``BACKGROUND``, with its own voxel (``background_voxel``).

Scene level (:class:`SceneTSDF`, ``priorlib-map --method tsdf-scene``): the paper's TSDF row of
Table 3 is one volume for the whole scene at 1 cm — every pixel with depth, objects and
background alike, masks unused — meshed by marching cubes with no post-processing, track id
``SCENE`` (``meshes/scene.ply``).

:class:`ObjectTSDF` has the mapper's interface (``add_frame`` returns the same report keys,
``mesh`` a :class:`trimesh.Trimesh` in the world frame), so ``priorlib-map --method tsdf``
writes the same output for ``priorlib evaluate``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from online.camera import backproject_depth, invert_pose
from online.ids import BACKGROUND
from online.sequences.frame import Frame, check_frame
from online.views import to_uint8

__all__ = ["TSDFConfig", "ObjectTSDF", "SceneTSDF", "SCENE"]

SCENE = -2
"""Track id of the single scene volume of :class:`SceneTSDF`."""


@dataclass
class TSDFConfig:
    """Object-level TSDF fusion settings."""

    voxel: float = 0.005
    """Voxel edge in metres (the meshes' resolution; the paper's object meshes: 5 mm)."""
    trunc_voxels: float = 4.0
    """Truncation distance τ in voxels."""
    max_depth: float = 8.0
    """Depths beyond this (metres) are not fused."""
    min_pixels: int = 100
    """Pixels with depth an instance needs in a frame to be fused (the mapper's, paper: 100)."""
    pad: int = 4
    """Pixels kept around the mask's rectangle when cropping the image for fusion."""
    block_resolution: int = 8
    """Voxels per edge of a voxel block (the sparse grid allocates blocks near the surface)."""
    block_count: int = 4096
    """Blocks the hash map is first sized for (it grows as needed)."""
    min_weight: int = 1
    """Voxels fused fewer times are left out of the mesh (1: every observed voxel, as
    Open3D's legacy volumes; its tensor volumes default to more than 3)."""
    ignore_ids: tuple[int, ...] = (0,)
    """Instance ids that are not objects."""
    background: bool = False
    """Also fuse the pixels of ``ignore_ids`` into a background volume (id ``BACKGROUND``)."""
    background_voxel: float = 0.02
    """Voxel edge of the background volume in metres."""


class ObjectTSDF:
    """One TSDF volume per object (and optionally the background), fused frame by frame."""

    def __init__(self, cfg: TSDFConfig | None = None):
        self.cfg = cfg or TSDFConfig()
        if not self.cfg.voxel > 0 or not self.cfg.background_voxel > 0:
            raise ValueError(
                f"voxel sizes must be > 0, got {self.cfg.voxel}, {self.cfg.background_voxel}"
            )
        if not self.cfg.trunc_voxels > 0:
            raise ValueError(f"trunc_voxels must be > 0, got {self.cfg.trunc_voxels}")
        self.volumes: dict[int, object] = {}
        self.frames: dict[int, int] = {}
        self.bounds: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        """Per volume the (min, max) world corners of every point fused into it."""

    def _volume(self, iid: int):
        vol = self.volumes.get(iid)
        if vol is None:
            import open3d as o3d
            import open3d.core as o3c

            voxel = self.cfg.background_voxel if iid == BACKGROUND else self.cfg.voxel
            vol = o3d.t.geometry.VoxelBlockGrid(
                attr_names=("tsdf", "weight", "color"),
                attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
                attr_channels=((1), (1), (3)),
                voxel_size=voxel,
                block_resolution=self.cfg.block_resolution,
                block_count=self.cfg.block_count,
            )
            self.volumes[iid] = vol
        return vol

    def add_frame(self, frame: Frame) -> dict:
        """Fuse one frame. Returns ``{"observed": ids fused, "keyframes": [], "restarts": []}``
        (the mapper's report keys; TSDF fusion has neither keyframes nor box updates)."""
        color, depth, instances, K, T_world_cam = check_frame(frame)
        valid = (depth > 0) & (depth <= self.cfg.max_depth)
        ids, counts = np.unique(instances[valid], return_counts=True)
        ignore = np.asarray(self.cfg.ignore_ids)
        T_cam_world = invert_pose(T_world_cam)
        observed = []
        for iid, n in zip(ids.tolist(), counts.tolist()):
            if iid in self.cfg.ignore_ids or n < self.cfg.min_pixels:
                continue
            self._fuse(iid, color, depth, valid & (instances == iid), K, T_cam_world, T_world_cam)
            observed.append(iid)
        if self.cfg.background:
            bg = valid & np.isin(instances, ignore)
            if bg.sum() >= self.cfg.min_pixels:
                self._fuse(BACKGROUND, color, depth, bg, K, T_cam_world, T_world_cam)
                observed.append(BACKGROUND)
        for iid in observed:
            self.frames[iid] = self.frames.get(iid, 0) + 1
        return {"observed": observed, "keyframes": [], "restarts": []}

    def _fuse(self, iid: int, color, depth, mask, K, T_cam_world, T_world_cam) -> None:
        """Fuse the pixels of ``mask`` (depth elsewhere 0) in the mask's image rectangle.

        Voxel blocks are allocated around every masked pixel's back-projected point (Open3D's
        allocation from a depth image samples every 4th pixel, which leaves holes in small or
        distant objects)."""
        import open3d as o3d
        import open3d.core as o3c

        rows, cols = np.nonzero(mask)
        p, (H, W) = self.cfg.pad, mask.shape
        r0, r1 = max(0, rows.min() - p), min(H, rows.max() + p + 1)
        c0, c1 = max(0, cols.min() - p), min(W, cols.max() + p + 1)
        d = np.where(mask[r0:r1, c0:c1], depth[r0:r1, c0:c1], np.float32(0.0))
        img_d = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(d, np.float32)))
        img_c = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(color[r0:r1, c0:c1])))
        Kc = np.asarray(K, np.float64).copy()
        Kc[0, 2] -= c0
        Kc[1, 2] -= r0
        Kt, E = o3c.Tensor(Kc), o3c.Tensor(np.ascontiguousarray(T_cam_world))
        vol, zmax, mult = self._volume(iid), self.cfg.max_depth, float(self.cfg.trunc_voxels)
        pts = backproject_depth(d, Kc, T_world_cam).astype(np.float32)
        lo, hi = pts.min(0).astype(np.float64), pts.max(0).astype(np.float64)
        if iid in self.bounds:
            lo, hi = np.minimum(lo, self.bounds[iid][0]), np.maximum(hi, self.bounds[iid][1])
        self.bounds[iid] = (lo, hi)
        blocks = vol.compute_unique_block_coordinates(
            o3d.t.geometry.PointCloud(o3c.Tensor(pts)), mult
        )
        vol.integrate(blocks, img_d, img_c, Kt, Kt, E, 1.0, zmax, mult)

    def merge(self, keep: int, gone: int) -> None:
        """Volume ``gone`` is the same object as ``keep`` (``--associate`` folded it): its
        blocks join ``keep``'s, each voxel the weighted mean of the two — what fusing both
        tracks' frames into one volume gives (weights count observations) — and ``gone``
        leaves the map. When ``keep`` has no volume yet, ``gone``'s becomes it."""
        import open3d.core as o3c

        g = self.volumes.pop(gone, None)
        if g is None:
            return
        n, box = self.frames.pop(gone, 0), self.bounds.pop(gone)
        if keep not in self.volumes:
            self.volumes[keep], self.frames[keep], self.bounds[keep] = g, n, box
            return
        k = self.volumes[keep]
        hg, hk = g.hashmap(), k.hashmap()
        src = hg.active_buf_indices().to(o3c.int64)
        keys = hg.key_tensor()[src]
        _, had = hk.find(keys)
        hk.activate(keys)  # may grow (rehash) the table: its buffers are read after
        dst, _ = hk.find(keys)
        src, dst, had = src.numpy(), dst.to(o3c.int64).numpy(), had.numpy()
        wk, wg = k.attribute("weight").numpy(), g.attribute("weight").numpy()
        for name in ("tsdf", "color", "weight"):
            a = k.attribute(name).numpy()
            a[dst[~had]] = 0.0  # blocks new to keep hold nothing yet
        w0, w1 = wk[dst], wg[src]
        w = w0 + w1
        for name in ("tsdf", "color"):
            a, b = k.attribute(name).numpy(), g.attribute(name).numpy()
            a[dst] = np.where(w > 0, (a[dst] * w0 + b[src] * w1) / np.maximum(w, 1e-12), 0.0)
        wk[dst] = w
        self.frames[keep] = self.frames.get(keep, 0) + n
        lo, hi = self.bounds[keep]
        self.bounds[keep] = (np.minimum(lo, box[0]), np.maximum(hi, box[1]))

    @property
    def ids(self) -> list[int]:
        """Ids with a volume, sorted."""
        return sorted(self.volumes)

    def mesh(self, iid: int, voxel: float | None = None, grid: int | None = None):
        """The zero crossing of object ``iid``'s volume (marching cubes at the volume's voxel),
        vertex colours from the fused colour, world frame, as a :class:`trimesh.Trimesh` with
        vertices and faces in a canonical (sorted) order.
        ``voxel`` / ``grid`` are the neural mapper's; a TSDF's resolution is fixed when it is
        fused, so they must be None or equal to it."""
        import trimesh

        if iid not in self.volumes:
            raise KeyError(f"no volume for id {iid}; have {self.ids}")
        own = self.cfg.background_voxel if iid == BACKGROUND else self.cfg.voxel
        if grid is not None or (voxel is not None and not np.isclose(voxel, own)):
            raise ValueError(
                f"a TSDF mesh comes at its fusion voxel ({own} m), got voxel {voxel}, grid {grid}"
            )
        # Open3D keeps weight > threshold; weights count observations (1 each)
        vol = self.volumes[iid]
        m = vol.extract_triangle_mesh(weight_threshold=self.cfg.min_weight - 0.5).to_legacy()
        v, f, c = _canonical(
            np.asarray(m.vertices, np.float64),
            np.asarray(m.triangles, np.int64),
            np.asarray(m.vertex_colors),
        )
        rgb = to_uint8(c)
        rgba = np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], 1)
        return trimesh.Trimesh(v, f, vertex_colors=rgba, process=False)

    # --- what a run reads back (the Mapper interface of :mod:`online.mapping.run`) ----------
    @property
    def maps_background(self) -> bool:
        """Whether it fuses the background (``background``)."""
        return self.cfg.background

    def run_mesh(self, iid: int, mc=None):
        """Volume ``iid``'s mesh (at its fusion voxel, whatever a run's mesh settings)."""
        return self.mesh(iid)

    def why_empty(self, iid: int, o: dict) -> str:
        """Why a fused volume's mesh is empty."""
        return (
            f"fused from {len(o['frames'])} frame(s), its volume has no zero crossing with "
            f"weight >= {self.cfg.min_weight}"
        )

    def costs(self, iid: int) -> dict:
        """Nothing to count: fusion takes no optimisation steps."""
        return {}

    def background_box(self):
        """None: a TSDF has no box."""
        return None

    def box(self, iid: int):
        """The world box of the points fused into volume ``iid`` so far (identity pose)."""
        lo, hi = self.bounds[iid]
        return lo.copy(), hi.copy(), np.eye(4)

    def takes_priors(self, iid: int) -> bool:
        """No: priors are for the neural mapper."""
        return False


class SceneTSDF(ObjectTSDF):
    """One TSDF volume for the whole scene (track id ``SCENE``) at ``cfg.voxel`` (the paper's
    scene-level baseline: 1 cm): every pixel with depth in (0, ``max_depth``] is fused, the
    instance masks are not used. Same interface as :class:`ObjectTSDF`."""

    def add_frame(self, frame: Frame) -> dict:
        """Fuse one frame into the scene volume. Returns ``{"observed": [SCENE] (or [] when
        no pixel has depth), "keyframes": [], "restarts": []}``."""
        color, depth, instances, K, T_world_cam = check_frame(frame)
        valid = (depth > 0) & (depth <= self.cfg.max_depth)
        if not valid.any():
            return {"observed": [], "keyframes": [], "restarts": []}
        self._fuse(SCENE, color, depth, valid, K, invert_pose(T_world_cam), T_world_cam)
        self.frames[SCENE] = self.frames.get(SCENE, 0) + 1
        return {"observed": [SCENE], "keyframes": [], "restarts": []}


def _canonical(v: np.ndarray, f: np.ndarray, c: np.ndarray):
    """Vertices sorted by (x, y, z), faces re-indexed and sorted: Open3D's parallel hash map
    emits them in a different order each run; sorted, the same volume gives the same file
    (and the same sampled points in the evaluation)."""
    order = np.lexsort(v.T[::-1])
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    f = rank[f]
    return v[order], f[np.lexsort(f.T[::-1])], c[order]
