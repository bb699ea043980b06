"""Mesh extraction from an object model: marching cubes on its occupancy (level 0.5).

The box [b_min, b_max] (the model's, or a given ``box``) is sampled on a regular grid —
``voxel`` metres apart (5 mm default) or ``grid`` points per axis (64³, RO-MAP's protocol) —
padded with one layer of empty cells so surfaces touching the box still close. Per axis d,

    voxel mode:  n_d = min(max(ceil((hi_d − lo_d) / voxel) + 1, 2), max_side),
                 spacing_d = voxel, or (hi_d − lo_d) / (n_d − 1) where the cap applies;
    grid mode:   n_d = grid,  spacing_d = (hi_d − lo_d) / (grid − 1)

(``max_side`` = 256: the paper's vMAP protocol, "5 mm but at most 256 points per side"; vMAP
itself always meshes 256³). Vertices are placed in the scene's world frame and coloured by
the appearance head; vertices are placed in the scene's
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

__all__ = ["grid_layout", "occupancy_grid", "extract_mesh"]


def grid_layout(
    lo: np.ndarray,
    hi: np.ndarray,
    voxel: float | None = None,
    grid: int | None = None,
    max_side: int | None = None,
):
    """Points per axis n (3,) int and spacing (3,) float64 of the grid over [lo, hi] (3,)
    (the module docstring's formulas). Exactly one of ``voxel`` or ``grid``."""
    if (voxel is None) == (grid is None):
        raise ValueError(f"give exactly one of voxel or grid, got voxel={voxel}, grid={grid}")
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    if voxel is not None:
        if not voxel > 0:
            raise ValueError(f"voxel must be > 0, got {voxel}")
        n = np.maximum(np.ceil((hi - lo) / voxel - 1e-9).astype(int) + 1, 2)
        spacing = np.full(3, float(voxel))
        if max_side is not None:
            if max_side < 2:
                raise ValueError(f"max_side must be ≥ 2, got {max_side}")
            capped = n > max_side
            n = np.minimum(n, max_side)
            spacing = np.where(capped, (hi - lo) / (n - 1), spacing)
    else:
        if grid < 2:
            raise ValueError(f"grid must be ≥ 2, got {grid}")
        n = np.full(3, int(grid))
        spacing = (hi - lo) / (n - 1)
    return n, spacing


@torch.no_grad()
def occupancy_grid(
    model,
    voxel: float | None = None,
    grid: int | None = None,
    chunk: int = 262144,
    max_side: int | None = None,
    box=None,
    step=None,
    known=None,
):
    """Occupancy of a single-object model on a regular grid over its box (or ``box`` =
    (lo (3,), hi (3,)) in the model's frame). ``known(points (M, 3)) -> (M,) int8``, if
    given: 1 sets a point's occupancy to 1, 0 to 0, −1 keeps the model's
    (:mod:`online.mapping.unseen`).

    Exactly one of ``voxel`` (metres) or ``grid`` (points per axis) must be given;
    ``max_side`` caps the points per axis in voxel mode (:func:`grid_layout`).
    ``step(done, total)``, if given, is called after each slab of x values.
    Returns: occ (nx, ny, nz) float32, origin (3,) world of index (0, 0, 0), spacing (3,).
    """
    if box is None:
        lo, hi = model.box_min, model.box_max
    else:
        lo, hi = (np.asarray(b, np.float64).reshape(3) for b in box)
        if not np.all(hi > lo):
            raise ValueError(f"empty box: min {lo.tolist()} max {hi.tolist()}")
    n, spacing = grid_layout(lo, hi, voxel, grid, max_side)
    if int(np.prod(n.astype(object))) > 512**3:  # Python ints: no int64 overflow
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
        o = model.occupancy(torch.as_tensor(pts, device=dev)[None])[0].float().cpu().numpy()
        if known is not None:
            k = known(pts)
            o[k >= 0] = k[k >= 0]
        occ[a * len(yz) : a * len(yz) + len(pts)] = o
        if step is not None:
            step(a // per + 1, -(-int(n[0]) // per))
    return occ.reshape(n), lo.copy(), spacing


@torch.no_grad()
def extract_mesh(
    model,
    voxel: float | None = 0.005,
    grid: int | None = None,
    level: float = 0.5,
    color: bool = True,
    fill_cavities: bool = True,
    max_side: int | None = None,
    box=None,
    close_at_box: bool = True,
    desc: str | None = None,
    known=None,
):
    """Marching-cubes mesh of a single-object model, in world coordinates.

    Args: voxel (metres) or grid (points per axis; overrides voxel when given); level: the
    occupancy iso-value; color: colour vertices with the appearance head; fill_cavities: see
    the module docstring; max_side: at most this many points per axis in voxel mode; box:
    (lo, hi) to mesh instead of the model's box; close_at_box: pad the grid with one empty
    layer so a surface the box cuts is capped there (False: left open, no post-processing);
    desc: show a progress bar with this label
    (the occupancy grid's x slabs, then marching cubes and colours); known: see
    :func:`occupancy_grid` (what the views saw overrides the model).
    Returns: ``trimesh.Trimesh`` (vertex colours uint8 RGBA when ``color``); empty when the
    occupancy never crosses ``level``.
    """
    if grid is not None:
        voxel = None
    with _Steps(desc) as bar:
        occ, origin, spacing = occupancy_grid(
            model, voxel=voxel, grid=grid, max_side=max_side, box=box, step=bar.step, known=known
        )
        pad = 1 if close_at_box else 0
        return _surface(model, occ, origin, spacing, level, color, fill_cavities, bar, pad)


class _Steps:
    """extract_mesh's optional bar: the occupancy slabs, then 2 steps (marching cubes,
    colours); nothing shown without ``desc``."""

    def __init__(self, desc: str | None):
        self.desc, self.bar = desc, None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.close()

    def step(self, done: int, total: int | None = None) -> None:
        if self.desc is None:
            return
        if self.bar is None:
            from online.progress import progress

            self.bar = progress(total=total + 2, desc=self.desc, unit="step")
        self.bar.update(1)


def _surface(model, occ, origin, spacing, level, color, fill_cavities, bar: _Steps, pad: int = 1):
    """Marching cubes on the occupancy grid (padded with ``pad`` empty layers, cavities
    filled), vertex colours."""
    import trimesh
    from skimage.measure import marching_cubes

    vol = np.pad(occ, pad, constant_values=0.0)
    if fill_cavities:
        from scipy.ndimage import binary_fill_holes

        solid = vol > level
        holes = binary_fill_holes(solid) & ~solid
        vol[holes] = 1.0
    if not (vol.max() > level > vol.min()):
        return trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), process=False)
    verts, faces, _, _ = marching_cubes(vol, level=level, spacing=tuple(spacing))
    bar.step(0)
    verts = verts - pad * spacing + origin  # undo the padding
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
    bar.step(0)
    return mesh
