"""Mesh extraction from an object model: marching cubes on its occupancy (level 0.5).

The box [b_min, b_max] is sampled on a regular grid — ``voxel`` metres apart (5 mm default,
as vMAP) or ``grid`` points per axis (64³, RO-MAP's protocol) — padded with one layer of
empty cells so surfaces touching the box still close; vertices are placed in the scene's
world frame and coloured by the appearance head. Faces wind counter-clockwise seen from
outside (normals point towards decreasing occupancy).

Cavities: the inside of a closed object is never seen (rays stop at its surface, and surface
samples reach only ~3σ behind it), so its occupancy is unconstrained there and marching cubes
finds spurious inner surfaces. With ``fill_cavities`` (default) empty cells that are not
connected to the box's border (``scipy.ndimage.binary_fill_holes`` of occ > level) are set
to 1 first; open surfaces (one-sided renders) are not closed regions and stay as they are.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["occupancy_grid", "extract_mesh"]


@torch.no_grad()
def occupancy_grid(model, voxel: float | None = None, grid: int | None = None, chunk: int = 262144):
    """Occupancy of a single-object model on a regular grid over its box.

    Exactly one of ``voxel`` (metres) or ``grid`` (points per axis) must be given.
    Returns: occ (nx, ny, nz) float32, origin (3,) world of index (0, 0, 0), spacing (3,).
    """
    if (voxel is None) == (grid is None):
        raise ValueError(f"give exactly one of voxel or grid, got voxel={voxel}, grid={grid}")
    lo, hi = model.box_min, model.box_max
    if voxel is not None:
        if voxel <= 0:
            raise ValueError(f"voxel must be > 0, got {voxel}")
        n = np.maximum(np.ceil((hi - lo) / voxel).astype(int) + 1, 2)
        spacing = np.full(3, float(voxel))
    else:
        if grid < 2:
            raise ValueError(f"grid must be ≥ 2, got {grid}")
        n = np.full(3, int(grid))
        spacing = (hi - lo) / (n - 1)
    if int(np.prod(n)) > 512**3:
        raise ValueError(f"grid {n.tolist()} too large (voxel {voxel}); use a larger voxel")
    axes = [lo[d] + spacing[d] * np.arange(n[d]) for d in range(3)]
    dev = model.device
    occ = np.empty(int(np.prod(n)), np.float32)
    # Iterate over x slabs to keep memory flat.
    yz = np.stack(np.meshgrid(axes[1], axes[2], indexing="ij"), -1).reshape(-1, 2)
    per = max(1, chunk // len(yz))
    for a in range(0, n[0], per):
        xs = axes[0][a : a + per]
        pts = np.concatenate([np.column_stack([np.full(len(yz), x), yz]) for x in xs]).astype(
            np.float32
        )
        o = model.occupancy(torch.as_tensor(pts, device=dev)[None])[0]
        occ[a * len(yz) : a * len(yz) + len(pts)] = o.float().cpu().numpy()
    return occ.reshape(n), lo.copy(), spacing


@torch.no_grad()
def extract_mesh(
    model,
    voxel: float | None = 0.005,
    grid: int | None = None,
    level: float = 0.5,
    color: bool = True,
    fill_cavities: bool = True,
):
    """Marching-cubes mesh of a single-object model, in world coordinates.

    Args: voxel (metres) or grid (points per axis; overrides voxel when given); level: the
    occupancy iso-value; color: colour vertices with the appearance head; fill_cavities: see
    the module docstring.
    Returns: ``trimesh.Trimesh`` (vertex colours uint8 RGBA when ``color``); empty when the
    occupancy never crosses ``level``.
    """
    import trimesh
    from skimage.measure import marching_cubes

    if grid is not None:
        voxel = None
    occ, origin, spacing = occupancy_grid(model, voxel=voxel, grid=grid)
    vol = np.pad(occ, 1, constant_values=0.0)
    if fill_cavities:
        from scipy.ndimage import binary_fill_holes

        solid = vol > level
        holes = binary_fill_holes(solid) & ~solid
        vol[holes] = 1.0
    if not (vol.max() > level > vol.min()):
        return trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), process=False)
    verts, faces, _, _ = marching_cubes(vol, level=level, spacing=tuple(spacing))
    verts = verts - spacing + origin  # undo the padding
    # skimage winds faces clockwise seen along its (descent) normals: flip to counter-clockwise.
    faces = faces[:, ::-1].copy()
    mesh = trimesh.Trimesh(verts, faces, process=False)
    if color and len(verts):
        cols = []
        for a in range(0, len(verts), 262144):
            p = torch.as_tensor(verts[a : a + 262144], dtype=torch.float32, device=model.device)
            cols.append(model.color(p[None])[0].float().cpu().numpy())
        rgb = np.clip(np.round(np.concatenate(cols) * 255), 0, 255).astype(np.uint8)
        mesh.visual.vertex_colors = np.column_stack([rgb, np.full(len(rgb), 255, np.uint8)])
    return mesh
