"""Small scenes in Replica's exact file format, with the traps the clean stage must handle.

Writes ``<out>/habitat/mesh_semantic.ply`` (binary little-endian PLY, vertex ``x y z`` float +
``red green blue`` uchar, **quad** faces ``list uchar int vertex_indices`` + ``int object_id``)
and ``<out>/habitat/info_semantic.json`` (``objects[]`` with ``id``, ``class_id``,
``class_name``; ``classes[]``; ``id_to_label``). Gravity is −Z, as in Replica.

Objects are built from quad grids (as Replica's mesh is), as open surfaces (each instance is a
piece of one closed scene surface: no bottom face where it stands on the floor). Traps:

* background instances (floor, wall) — not library objects;
* a tiny object (fewer than 50 vertices);
* a flat product tag (thin, small);
* stray outlier faces: a few quads of a real object's instance id, far from its body;
* an instance with no class (``id_to_label`` = −1).

Used by the tests and to make the bundled demo scene (``assets/demo_scene``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from online.atomic import atomic_dir, write_text
from online.errors import InputError
from pipeline.sources.plyio import write_replica_ply

# Replica-like class table (ids of floor/wall/ceiling are in vMAP's background list)
CLASSES = {
    40: "floor",
    93: "wall",
    31: "ceiling",
    20: "chair",
    80: "table",
    91: "vase",
    7: "bin",
    64: "pillow",
    47: "lamp",
    77: "tag",
    3: "book",
    11: "box",
}


@dataclass
class SceneSpec:
    """What :func:`write_scene` puts in a scene."""

    n_objects: int = 4
    """Number of real (library) objects, cycling through box, vase, bin, pillow-like shapes."""
    traps: bool = True
    """Add the tiny object, the flat tag, stray outlier faces and a class-less instance."""
    background: bool = True
    """Add floor and wall instances."""
    resolution: int = 12
    """Quads per side of each object's grids (vertex count grows with its square)."""
    seed: int = 0
    """Random seed for placement, sizes and colours."""
    id_dtype: str = "i4"
    """PLY type of ``object_id``: ``i4`` (int) or ``u2`` (ushort, as some tools write)."""
    extra: dict = field(default_factory=dict)
    """Unused; room for callers' notes."""


def quad_grid(points: np.ndarray, wrap_u: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Quads of a (nv, nu, 3) grid of points. Returns vertices (nv*nu, 3), quads (F, 4).

    Quad (i, j) = (p[i,j], p[i,j+1], p[i+1,j+1], p[i+1,j]) — counter-clockwise seen from the
    side the grid's ∂u × ∂v points to.
    """
    nv, nu, _ = points.shape
    idx = np.arange(nv * nu).reshape(nv, nu)
    cols = nu if wrap_u else nu - 1
    i, j = np.meshgrid(np.arange(nv - 1), np.arange(cols), indexing="ij")
    j1 = (j + 1) % nu
    q = np.stack([idx[i, j], idx[i, j1], idx[i + 1, j1], idx[i + 1, j]], axis=-1).reshape(-1, 4)
    return points.reshape(-1, 3), q


def _revolve(profile_r: np.ndarray, profile_z: np.ndarray, n: int) -> np.ndarray:
    """Surface of revolution about +z, outward normals. Returns (len(profile), n, 3)."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    x = profile_r[:, None] * np.cos(t)[None]
    y = profile_r[:, None] * np.sin(t)[None]
    z = np.broadcast_to(profile_z[:, None], x.shape)
    return np.stack([x, y, z], -1)


WALL = 0.01
"""Wall thickness (metres) of the open-topped shapes (vase, bin)."""


def _walled(r: np.ndarray, z: np.ndarray, res: int, wall: float):
    """Revolved profile (r, z) going up, made a wall of thickness ``wall``: the outer surface
    up, the rim inward across the top, the inner surface (radius r − wall) back down. Normals
    point out of the wall's material everywhere (into the hollow on the inner surface), so a
    one-sided renderer sees the inside of the object through its open top, as a camera does."""
    pr = np.concatenate([r, (r - wall)[::-1]])
    pz = np.concatenate([z, z[::-1]])
    return quad_grid(_revolve(pr, pz, 2 * res), wrap_u=True)


def make_vase(res: int, h: float, wall: float = WALL) -> tuple[np.ndarray, np.ndarray]:
    """An open-topped, open-bottomed vase-like surface of revolution (height ``h``) with a
    wall of thickness ``wall`` (0: one surface, seen from outside only)."""
    s = np.linspace(0, 1, res + 1)
    r = h * (0.22 + 0.12 * np.sin(np.pi * s * 1.5))
    if wall > 0:
        return _walled(r, h * s, res, wall)
    return quad_grid(_revolve(r, h * s, 2 * res), wrap_u=True)


def make_bin(res: int, h: float, wall: float = WALL) -> tuple[np.ndarray, np.ndarray]:
    """A cylinder without bottom (open where it stands and at the top) with a wall of
    thickness ``wall`` (0: one surface, seen from outside only)."""
    s = np.linspace(0, 1, res + 1)
    r = np.full_like(s, 0.3 * h)
    if wall > 0:
        return _walled(r, h * s, res, wall)
    return quad_grid(_revolve(r, h * s, 2 * res), wrap_u=True)


def make_dome(res: int, h: float) -> tuple[np.ndarray, np.ndarray]:
    """A pillow / lamp-shade like dome: upper hemisphere-ish, open at the bottom."""
    s = np.linspace(0, np.pi / 2, res + 1)
    return quad_grid(_revolve(h * np.cos(s), 0.6 * h * np.sin(s), 2 * res), wrap_u=True)


def make_box(res: int, size: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """An open box (five faces, no bottom), outward normals."""
    sx, sy, sz = size
    u = np.linspace(-0.5, 0.5, res + 1)
    vs, qs, off = [], [], 0

    def add(p):
        nonlocal off
        v, q = quad_grid(p)
        vs.append(v)
        qs.append(q + off)
        off += len(v)

    a, b = np.meshgrid(u, u, indexing="ij")
    one = np.ones_like(a)
    # top (+z): grid axes x then y → ∂u × ∂v = +z  (p[i, j]: i along y, j along x)
    add(np.stack([b * sx, a * sy, one * sz], -1))
    w = (u + 0.5) * sz
    aa, zz = np.meshgrid(u, w, indexing="ij")
    o = np.ones_like(aa)
    add(np.stack([aa.T * sx, -0.5 * sy * o.T, zz.T], -1))  # -y side
    add(np.stack([-aa.T * sx, 0.5 * sy * o.T, zz.T], -1))  # +y side
    add(np.stack([0.5 * sx * o.T, aa.T * sy, zz.T], -1))  # +x side
    add(np.stack([-0.5 * sx * o.T, -aa.T * sy, zz.T], -1))  # -x side
    return np.concatenate(vs), np.concatenate(qs)


def _colors(rng, v: np.ndarray) -> np.ndarray:
    base = rng.uniform(40, 220, 3)
    stripe = 30 * np.sin(v[:, 2] * 40)[:, None]
    return np.clip(base[None] + stripe + rng.normal(0, 4, (len(v), 3)), 0, 255).astype(np.uint8)


def _object_shapes(spec: SceneSpec, rng):
    kinds = [("box", 11), ("vase", 91), ("bin", 7), ("pillow", 64), ("lamp", 47), ("table", 80)]
    for k in range(spec.n_objects):
        kind, cls = kinds[k % len(kinds)]
        h = rng.uniform(0.25, 0.45)
        if kind in ("box", "table"):
            v, q = make_box(spec.resolution, (rng.uniform(0.3, 0.5), rng.uniform(0.3, 0.5), h))
        elif kind == "vase":
            v, q = make_vase(spec.resolution, h)
        elif kind == "bin":
            v, q = make_bin(spec.resolution, h)
        else:
            v, q = make_dome(spec.resolution, h)
        yield cls, v, q


def write_scene(out: str | Path, spec: SceneSpec | None = None) -> dict:
    """Write a Replica-format scene into ``out``; return what it holds (for tests).

    Returns a dict: ``objects`` (instance id → class name of real objects), ``background``,
    ``tiny``, ``flat``, ``no_class`` (instance ids), ``outlier_faces`` (instance id → number of
    stray quads added), ``path``.
    """
    spec = spec or SceneSpec()
    if spec.n_objects < 0 or spec.resolution < 2 or spec.seed < 0:
        raise InputError(
            None,
            f"need objects >= 0, resolution >= 2, seed >= 0, got "
            f"{spec.n_objects}, {spec.resolution}, {spec.seed}",
        )
    rng = np.random.default_rng(spec.seed)
    out = Path(out)
    verts, cols, quads, oids = [], [], [], []
    info_objects, id_to_label = [], {}
    truth = {
        "objects": {},
        "background": [],
        "tiny": [],
        "flat": [],
        "no_class": [],
        "outlier_faces": {},
        "path": str(out),
    }
    nxt = [1]

    def add(v, q, cls, kind="objects"):
        iid = nxt[0]
        nxt[0] += 1
        base = sum(len(x) for x in verts)
        verts.append(v)
        cols.append(_colors(rng, v))
        quads.append(q + base)
        oids.append(np.full(len(q), iid))
        id_to_label[iid] = cls
        if cls >= 0:
            info_objects.append({"id": iid, "class_id": cls, "class_name": CLASSES[cls]})
        return iid

    if spec.background:
        g = np.linspace(-2.5, 2.5, 11)
        a, b = np.meshgrid(g, g, indexing="ij")
        v, q = quad_grid(np.stack([b, a, np.zeros_like(a)], -1))
        truth["background"].append(add(v, q, 40))
        zz = np.linspace(0, 2.5, 6)
        a, z = np.meshgrid(g, zz, indexing="ij")
        v, q = quad_grid(np.stack([a.T, np.full_like(a.T, 2.5), z.T], -1))
        truth["background"].append(add(v, q, 93))
    for k, (cls, v, q) in enumerate(_object_shapes(spec, rng)):
        ang = 2 * np.pi * k / max(spec.n_objects, 1)
        pos = np.array([1.3 * np.cos(ang), 1.3 * np.sin(ang), 0.0]) + rng.normal(0, 0.05, 3) * [
            1,
            1,
            0,
        ]
        iid = add(v + pos, q, cls)
        truth["objects"][iid] = CLASSES[cls]
    if spec.traps:
        _add_traps(spec, rng, add, truth, verts, quads, oids, cols)
    V = np.concatenate(verts)
    classes = [{"id": c, "name": n} for c, n in sorted(CLASSES.items())]
    info = {
        "classes": classes,
        "objects": info_objects,
        "id_to_label": [id_to_label.get(i, -1) for i in range(nxt[0])],
    }
    with atomic_dir(out, "habitat") as tmp:  # the whole scene or nothing
        write_replica_ply(
            tmp / "habitat" / "mesh_semantic.ply",
            V,
            np.concatenate(cols),
            np.concatenate(quads),
            np.concatenate(oids),
            id_dtype=spec.id_dtype,
        )
        write_text(tmp / "habitat" / "info_semantic.json", json.dumps(info, indent=1))
    return truth


def _add_traps(spec, rng, add, truth, verts, quads, oids, cols):
    # tiny: a 3x3-quad patch = 16 vertices
    g = np.linspace(0, 0.03, 4)
    a, b = np.meshgrid(g, g, indexing="ij")
    v, q = quad_grid(np.stack([b, a, np.full_like(a, 0.4)], -1))
    truth["tiny"].append(add(v + [0.2, -0.3, 0.3], q, 3))
    # flat tag: 7 x 5 cm, 0.4 mm thick double-sided card with 10x10 quads per side
    g1, g2 = np.linspace(-0.035, 0.035, 11), np.linspace(-0.025, 0.025, 11)
    a, b = np.meshgrid(g2, g1, indexing="ij")
    top, q1 = quad_grid(np.stack([b, a, np.full_like(a, 0.0002)], -1))
    bot, q2 = quad_grid(np.stack([b, -a, np.full_like(a, -0.0002)], -1))
    v = np.concatenate([top, bot]) + [-0.4, 0.4, 0.75]
    truth["flat"].append(add(v, np.concatenate([q1, q2 + len(top)]), 77))
    # class-less instance (id_to_label = -1): a small box
    v, q = make_box(4, (0.1, 0.1, 0.1))
    truth["no_class"].append(add(v + [0.0, 0.0, 0.05], q, -1))
    # stray outlier faces: a few quads with the first real object's id, 1.5 m above it
    if not truth["objects"]:
        return
    first = next(iter(truth["objects"]))
    g = np.linspace(0, 0.04, 3)
    a, b = np.meshgrid(g, g, indexing="ij")
    v, q = quad_grid(np.stack([b, a, np.zeros_like(a)], -1))
    body = verts[[int(o[0]) for o in oids].index(first)]
    v = v + body.mean(0) + [0.0, 0.0, 1.5]
    base = sum(len(x) for x in verts)
    verts.append(v)
    cols.append(_colors(rng, v))
    quads.append(q + base)
    oids.append(np.full(len(q), first))
    truth["outlier_faces"][first] = len(q)
