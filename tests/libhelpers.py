"""Helpers of the embed/index/library tests: real meshes ray-cast into views, stage outputs.

Views are ray-cast here with Open3D (two-sided; the sample meshes are closed), so these tests
depend on neither the render nor the fit stage's code paths beyond their documented file
formats (``online.views``, ``online.model.store``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from online.camera import intrinsics_from_fov, look_at
from online.views import ViewSet, write_views
from pipeline.engine.stage import IndexEntry, ObjectInfo, StageContext


def sample_dir() -> Path:
    import pymeshlab

    return Path(pymeshlab.__file__).parent / "tests" / "sample_meshes"


def load_mesh(name: str, size: float = 0.3, centre=(0.0, 0.0, 0.0), hue: int = 0):
    """A pymeshlab sample mesh scaled to ``size`` metres, centred at ``centre``, with vertex
    colours (its own, or a smooth colouring from its normals rotated by ``hue``)."""
    import trimesh

    m = trimesh.load(sample_dir() / name, process=False, force="mesh")
    v = np.asarray(m.vertices, np.float64)
    v = (v - v.mean(0)) / np.ptp(v, axis=0).max() * size + np.asarray(centre)
    colors = None
    vc = getattr(m.visual, "vertex_colors", None)
    if m.visual.kind == "vertex" and vc is not None and np.ptp(vc[:, :3]) > 0:
        colors = np.asarray(vc[:, :3], np.uint8)
    mesh = trimesh.Trimesh(v, np.asarray(m.faces), process=False)
    if colors is None:
        n = np.asarray(mesh.vertex_normals)
        n = np.roll(n, hue, axis=1)
        colors = np.clip((n * 0.5 + 0.5) * 255, 0, 255).astype(np.uint8)
    mesh.visual.vertex_colors = np.concatenate([colors, np.full((len(v), 1), 255, np.uint8)], 1)
    return mesh


def ring_poses(centre, radius: float, n: int, seed: int = 0, elev=(15.0, 60.0)) -> np.ndarray:
    """(n, 4, 4) look-at poses on a sphere cap around ``centre`` (seeded)."""
    rng = np.random.default_rng(seed)
    az = rng.uniform(0, 2 * np.pi, n)
    el = np.deg2rad(rng.uniform(*elev, n))
    c = np.asarray(centre, np.float64)
    eyes = c + radius * np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], 1)
    return np.stack([look_at(e, c) for e in eyes])


def render(mesh, poses: np.ndarray, res: int = 96, fov: float = 45.0) -> ViewSet:
    """Ray-cast ``mesh`` (trimesh with vertex colours) from each pose: colour, z-depth, mask
    (:func:`online.raycast.render_mesh`)."""
    from online.raycast import render_mesh

    vc = np.asarray(mesh.visual.vertex_colors[:, :3], np.float32) / 255.0
    K = intrinsics_from_fov(res, res, fov)
    return render_mesh(mesh.vertices, mesh.faces, vc, K, np.asarray(poses, np.float64))


def write_clean(d: Path, mesh, obj: ObjectInfo) -> None:
    """A clean-stage-like output: mesh.ply and meta.json."""
    d.mkdir(parents=True, exist_ok=True)
    mesh.export(d / "mesh.ply", encoding="binary")
    lo, hi = mesh.bounds
    meta = {
        "id": obj.id,
        "class_name": obj.class_name,
        "box_min": lo.tolist(),
        "box_max": hi.tolist(),
    }
    (d / "meta.json").write_text(json.dumps(meta))


def write_fit(d: Path, mesh, views: ViewSet, seed: int = 0) -> None:
    """A fit-stage-like output: an (unfitted, seeded) object model saved with online.model.store."""
    import torch

    from online.model.config import ModelConfig
    from online.model.field import ObjectModel, box_from_points
    from online.model.store import save_model

    cfg = ModelConfig()
    bmin, bmax = box_from_points(np.asarray(mesh.vertices), cfg)
    torch.manual_seed(seed)
    model = ObjectModel(cfg, bmin, bmax)
    d.mkdir(parents=True, exist_ok=True)
    save_model(
        d / "model.safetensors",
        model,
        {
            "views": {
                "K": views.K.tolist(),
                "T_world_cam": views.T_world_cam.tolist(),
                "hw": list(views.hw),
            }
        },
    )


def stage_record(d: Path) -> dict:
    """A ``done.json``-like record with the folder digest (as the DAG runner computes it)."""
    from pipeline.engine.dag import dir_digest

    return {"status": "ok", "digest": dir_digest(d), "summary": {}}


def make_object(root: Path, obj: ObjectInfo, mesh, poses, res=96, embed_cfg=None) -> IndexEntry:
    """Every upstream output of the index for one object, under ``root/objects/<id>/``."""
    from pipeline.stages.embed import EmbedConfig, EmbedStage

    base = root / "objects" / obj.id
    write_clean(base / "clean", mesh, obj)
    views = render(mesh, poses, res)
    (base / "render").mkdir(parents=True, exist_ok=True)
    write_views(base / "render" / "views.h5", views)
    write_fit(base / "fit", mesh, views)
    (base / "embed").mkdir(parents=True, exist_ok=True)
    cfg = embed_cfg or EmbedConfig(clip_model="test-tiny")
    ctx = StageContext(
        obj=obj,
        out_dir=base / "embed",
        inputs={"render": base / "render"},
        config=cfg,
        workdir=root,
    )
    EmbedStage().run(ctx)
    dirs = {s: base / s for s in ("clean", "render", "fit", "embed")}
    return IndexEntry(obj=obj, dirs=dirs, records={s: stage_record(p) for s, p in dirs.items()})


SCENE = [  # (sample mesh, class name, centre, hue)
    ("cow.obj", "cow", (0.0, 0.0, 0.2), 0),
    ("bone.ply", "bone", (1.0, 0.5, 0.2), 1),
    ("colored_airplane.ply", "airplane", (-1.0, 0.3, 0.3), 0),
    ("bunny10k_textured.obj", "bunny", (0.4, -1.0, 0.2), 2),
]


def make_objects(root: Path, names=None, n_views: int = 6, res: int = 96, embed_cfg=None):
    """Index entries of SCENE objects (all, or those whose class is in ``names``)."""
    out = []
    for i, (fname, cls, centre, hue) in enumerate(SCENE):
        if names is not None and cls not in names:
            continue
        mesh = load_mesh(fname, centre=centre, hue=hue)
        obj = ObjectInfo(id=f"obj_{i:04d}", class_name=cls, source=fname, instance_id=i)
        poses = ring_poses(centre, 0.55, n_views, seed=i)
        out.append(make_object(root, obj, mesh, poses, res, embed_cfg))
    return out
