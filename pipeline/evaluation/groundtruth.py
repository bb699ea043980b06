"""Ground-truth objects for ``priorlib evaluate``: a Replica scene, a ScanNet scan, or meshes.

* **Replica** (``habitat/mesh_semantic.ply`` + ``info_semantic.json``): split per face
  ``object_id`` as the ingest stage does (background classes and class-less instances left out),
  cleaned with the clean stage's defaults unless asked not to;
* **ScanNet scan** (``<scan>_vh_clean_2.ply``, ``<scan>_vh_clean_2.0.010000.segs.json``,
  ``<scan>.aggregation.json``): each ``segGroups`` entry is an instance of id ``objectId + 1``
  (the ids of the exported ``instance-filt`` images), its vertices those whose ``segIndices``
  is one of its ``segments``, its faces those with all three vertices in it; walls, floors and
  ceilings are background;
* **a folder of meshes** ``obj_<id>.ply|glb`` (+ ``background.ply|glb``), in ``SCENE/`` or
  ``SCENE/meshes/``: taken as they are.

Errors name the file and the problem (InputError).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from online.atomic import read_json
from online.errors import InputError
from online.gltf import load_mesh
from online.shapes import shape_matches
from pipeline.engine.stage import Dropped
from pipeline.sources.ingest import IngestConfig, is_replica, load_replica_mesh, read_replica
from pipeline.stages.clean import CleanConfig, clean_arrays

SCANNET_BACKGROUND = ("wall", "floor", "ceiling")
"""ScanNet labels that are background, not objects."""


def load_reconstructions(map_dir: Path) -> dict:
    """``{instance id: trimesh}`` of ``map_dir/meshes/obj_<id>.ply|.glb``, the background's
    (``background.ply|.glb``) under ``"background"`` and a scene-level mesh
    (``scene.ply|.glb``, ``priorlib-map --method tsdf-scene``) under ``"scene"``."""
    if not (map_dir / "meshes").is_dir():
        raise InputError(map_dir, "no meshes/ folder: not an output of priorlib-map")
    return load_meshes(map_dir / "meshes")


def load_meshes(folder: Path) -> dict:
    """The ``obj_<id>.ply|.glb`` (and ``background.ply|.glb``) meshes of a folder, as
    :func:`load_reconstructions` returns them, in the scene frame (GLB files are Y-up glTF:
    :func:`online.gltf.load_mesh`). Unreadable or non-finite meshes raise
    InputError naming the file."""

    out = {}
    for path in sorted(folder.iterdir()):
        m = re.fullmatch(r"(?:obj_(\d+)|(background|scene))\.(ply|glb)", path.name)
        if m is None:
            continue
        try:
            mesh = load_mesh(path)  # a GLB is Y-up: rotated back into the scene frame
        except Exception as exc:  # trimesh raises many kinds on a corrupt file
            raise InputError(path, f"cannot read mesh ({exc})") from exc
        if not np.isfinite(np.asarray(mesh.vertices)).all():
            raise InputError(path, "mesh has non-finite vertices")
        out[int(m.group(1)) if m.group(1) else m.group(2)] = mesh
    return out


def _gt_folder(scene: Path) -> Path | None:
    """The mesh folder of a ground truth given as meshes (``SCENE/meshes/`` or ``SCENE/``), None
    for a Replica scene or a ScanNet scan."""

    if is_replica(scene) or _scannet_files(scene) is not None:
        return None
    folder = scene / "meshes" if (scene / "meshes").is_dir() else scene
    if not folder.is_dir() or not any(folder.glob("obj_*.*")):
        raise InputError(scene, "neither a Replica scene (habitat/) nor a folder of obj_<id>.ply")
    return folder


def scene_mesh(scene: Path):
    """The whole scene mesh (every triangle, vertex colours) as one trimesh; for a folder of
    meshes, all of them (a ``background`` mesh included)."""
    import trimesh

    folder = _gt_folder(scene)
    if folder is not None:
        return trimesh.util.concatenate(list(load_meshes(folder).values()))
    files = _scannet_files(scene)
    if files is not None:
        return _read_scannet_mesh(files[0])
    m = load_replica_mesh(scene)
    return trimesh.Trimesh(m["vertices"], m["triangles"], vertex_colors=m["colors"], process=False)


def ground_truth(scene: Path, clean: bool = True) -> tuple[dict[int, object], dict[int, str]]:
    """The scene's non-background objects ``{instance id: trimesh}`` and why others were left
    out (``{id: reason}``): background, no class and, when ``clean``, what the clean stage drops.
    A folder of ``obj_<id>`` meshes is taken as it is (no cleaning).
    """
    import trimesh

    folder = _gt_folder(scene)
    if folder is not None:
        gt = load_meshes(folder)
        return {k: v for k, v in gt.items() if k != "background"}, {}
    files = _scannet_files(scene)
    if files is not None:
        return scannet_objects(*files)

    gt, left = {}, {}
    for obj, arrays in read_replica(scene, IngestConfig()):
        iid = int(obj.info.instance_id)
        if arrays is None:
            left[iid] = obj.reason
            continue
        if not clean:
            gt[iid] = trimesh.Trimesh(
                arrays["vertices"], arrays["faces"], vertex_colors=arrays["colors"], process=False
            )
            continue
        try:
            gt[iid] = clean_arrays(
                arrays["vertices"], arrays["faces"], arrays["colors"], CleanConfig()
            )[0]
        except Dropped as exc:
            left[iid] = f"cleaned away: {exc}"
    return gt, left


def _scannet_files(scan: Path) -> tuple[Path, Path, Path] | None:
    """(mesh, segs, aggregation) of a ScanNet scan folder, or None when it is not one."""
    mesh = sorted(scan.glob("*_vh_clean_2.ply")) if scan.is_dir() else []
    if not mesh:
        return None
    stem = mesh[0].name[: -len("_vh_clean_2.ply")]
    segs = scan / f"{stem}_vh_clean_2.0.010000.segs.json"
    agg = scan / f"{stem}.aggregation.json"
    for p in (segs, agg):
        if not p.is_file():
            raise InputError(p, "missing: a ScanNet scan needs its segments and aggregation")
    return mesh[0], segs, agg


def _read_scannet_mesh(path: Path):
    import trimesh

    try:
        mesh = trimesh.load(path, process=False, force="mesh")
    except Exception as exc:  # trimesh raises many kinds on a corrupt file
        raise InputError(path, f"cannot read mesh ({exc})") from exc
    if len(mesh.faces) == 0 or not np.isfinite(np.asarray(mesh.vertices)).all():
        raise InputError(path, "empty mesh or non-finite vertices")
    return mesh


def _json(path: Path) -> dict:

    return read_json(path)


def scannet_objects(mesh_path: Path, segs_path: Path, agg_path: Path):
    """``({id: trimesh}, {id: reason left out})`` of a ScanNet scan (module docstring)."""
    mesh = _read_scannet_mesh(mesh_path)
    seg = np.asarray(_json(segs_path).get("segIndices", []), dtype=np.int64)
    if not shape_matches(seg.shape, (len(mesh.vertices),)):
        raise InputError(
            segs_path, f"segIndices has {seg.size} entries for {len(mesh.vertices)} vertices"
        )
    groups = _json(agg_path).get("segGroups")
    if not isinstance(groups, list):
        raise InputError(agg_path, "has no 'segGroups' list")
    gt, left = {}, {}
    for g in groups:
        try:
            iid, label, segments = int(g["objectId"]) + 1, str(g["label"]), g["segments"]
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(
                agg_path, f"a segGroup lacks objectId / label / segments ({exc})"
            ) from exc
        if label.lower() in SCANNET_BACKGROUND:
            left[iid] = f"background: label '{label}'"
            continue
        inside = np.isin(seg, np.asarray(segments, dtype=np.int64))
        faces = np.flatnonzero(inside[mesh.faces].all(axis=1))
        if len(faces) == 0:
            left[iid] = "no face with all its vertices in the instance"
            continue
        gt[iid] = mesh.submesh([faces], append=True)
    return gt, left
