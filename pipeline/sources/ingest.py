"""Ingest: a Replica scene folder, or a folder of object meshes → one raw mesh per object.

Output (``WORKDIR/ingest/``): ``<id>.npz`` per object (``vertices`` (V, 3) float32 for Replica,
whose PLY stores float32, float64 for mesh files — UTM-like coordinates keep their centimetres —, ``faces``
(F, 3) int64, ``colors`` (V, 3) uint8) and ``manifest.json`` listing every instance found, with
its class, whether it goes on to the clean stage (background and class-less instances do not,
with the reason) and the SHA-256 ``digest`` of its arrays — the clean stage's content key is built
from that digest, so editing one object's faces redoes only that object.

Replica (``habitat/mesh_semantic.ply`` + ``habitat/info_semantic.json``): faces are split per
face ``object_id``; quad q becomes triangles (q0, q1, q2) and (q2, q3, q0), ordered as trimesh
and vMAP order them (all first halves, then all second halves). Object id: ``obj_<instance:04d>``.

Mesh folder (OBJ+MTL, PLY, GLB/GLTF, OFF, STL): one object per file, id = file stem (two files
with one stem, or stems differing only in case, are refused: see :func:`folder_ids`). Colours:
vertex colours when the file has them; a texture is **sampled to the vertices** at their UV
coordinates (trimesh ``to_color``); a mesh with neither gets a neutral grey (0.7). Class names come
from an optional ``classes.json`` (``{"stem": "class name"}``) in the folder, else ``"unknown"``.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from online.atomic import TMP_PREFIX, atomic_path, read_cached_json, read_json, write_text
from online.configs import config_hash, to_dict
from online.errors import InputError
from online.gltf import GLTF_TO_SCENE
from online.ids import id_length_problem
from online.sequences import VMAP_BACKGROUND_CLASS_IDS
from pipeline.engine.filestamp import content_stamp, contents
from pipeline.engine.manifest import IngestedObject, manifest_entry, manifest_object
from pipeline.engine.stage import ObjectInfo
from pipeline.engine.workdir import WorkDir
from pipeline.sources.base import array_digest
from pipeline.sources.map_source import is_map_output, read_map
from pipeline.sources.plyio import read_ply, split_quads
from pipeline.sources.sequence_source import (
    SEQUENCE_ARRAYS,
    SequenceIngestConfig,
    is_sequence,
    read_sequence,
    source_files,
)

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".off", ".stl")


@dataclass
class IngestConfig:
    """How sources are read."""

    background_class_ids: list[int] = field(default_factory=lambda: list(VMAP_BACKGROUND_CLASS_IDS))
    """Replica class ids that are background, not library objects (vMAP's list)."""
    background_class_names: list[str] = field(default_factory=lambda: ["floor", "wall", "ceiling"])
    """Class names that are background too (matched case-insensitively)."""
    default_gray: float = 0.7
    """Colour given to meshes of a folder source that have neither vertex colours nor texture."""
    sequence: SequenceIngestConfig = field(default_factory=SequenceIngestConfig)
    """How a recorded RGB-D sequence source is read (:mod:`pipeline.sources.sequence_source`)."""


def _check_arrays(path: Path, v: np.ndarray, f: np.ndarray, what: str) -> None:
    if len(v) == 0 or len(f) == 0:
        raise InputError(path, f"{what} has no {'faces' if len(f) == 0 else 'vertices'}")
    if not np.isfinite(v).all():
        bad = int((~np.isfinite(v)).any(axis=1).sum())
        raise InputError(path, f"{what} has {bad} vertices with NaN/inf coordinates")
    if f.min() < 0 or f.max() >= len(v):
        raise InputError(path, f"{what} has face indices outside [0, {len(v)})")


# ---------------------------------------------------------------- Replica


def is_replica(src: Path) -> bool:
    """A Replica scene folder has ``habitat/mesh_semantic.ply``."""
    return (src / "habitat" / "mesh_semantic.ply").is_file()


def _load_info(path: Path) -> dict:
    if not path.is_file():
        raise InputError(path, "missing: a Replica scene needs habitat/info_semantic.json")
    try:
        info = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(path, f"not valid JSON ({exc})") from exc
    if not isinstance(info, dict) or not isinstance(info.get("objects"), list):
        raise InputError(path, "has no 'objects' list")
    for i, o in enumerate(info["objects"]):
        try:
            if not isinstance(o, dict):
                raise TypeError("not an object")
            int(o["id"]), int(o.get("class_id", -1))
            if not isinstance(o.get("class_name", ""), str):
                raise TypeError("class_name is not a string")
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(
                path,
                f"objects[{i}] is not {{'id': int, 'class_id': int, "
                f"'class_name': str}} ({type(exc).__name__}: {exc})",
            ) from exc
    labels = info.get("id_to_label", [])
    if not isinstance(labels, list) or not all(isinstance(v, int) for v in labels):
        raise InputError(path, "'id_to_label' is not a list of integers")
    return info


def load_replica_mesh(src: Path) -> dict:
    """A Replica scene's mesh as triangles: vertices (V, 3) float32, colors (V, 3) uint8,
    triangles (T, 3), their object ids (T,) (quad i → triangles i and i + F, as vMAP), the
    parsed ``info_semantic.json`` and the PLY's path. Bad files raise InputError naming them."""
    ply_path = src / "habitat" / "mesh_semantic.ply"
    info = _load_info(src / "habitat" / "info_semantic.json")
    ply = read_ply(ply_path)
    if "object_id" not in ply.face_props:
        raise InputError(
            ply_path, "faces have no 'object_id' property (not a semantic Replica mesh)"
        )
    for k in ("x", "y", "z"):
        if k not in ply.vertex:
            raise InputError(ply_path, f"vertices have no '{k}' property")
    if ply.face_array is None or ply.face_array.shape[1] not in (3, 4):
        raise InputError(ply_path, "faces must all be quads (or all triangles)")
    V = np.stack([ply.vertex[k] for k in ("x", "y", "z")], 1).astype(np.float32)
    rgb = [ply.vertex.get(k) for k in ("red", "green", "blue")]
    C = (np.stack(rgb, 1) if all(c is not None for c in rgb) else np.full((len(V), 3), 178)).astype(
        np.uint8
    )
    F = ply.face_array
    _check_arrays(ply_path, V, F, "scene mesh")
    raw_oid = ply.face_props["object_id"]
    if raw_oid.dtype.kind == "f" and not (
        np.isfinite(raw_oid).all() and (raw_oid == np.round(raw_oid)).all()
    ):
        raise InputError(ply_path, "face property 'object_id' holds non-integer values")
    oid = raw_oid.astype(np.int64)
    tris = split_quads(F) if F.shape[1] == 4 else F
    tri_oid = np.concatenate([oid, oid]) if F.shape[1] == 4 else oid
    return {
        "vertices": V,
        "colors": C,
        "triangles": tris,
        "object_id": tri_oid,
        "info": info,
        "path": ply_path,
    }


def read_replica(src: Path, cfg: IngestConfig):
    """Split a Replica scene. Yields (IngestedObject, arrays or None)."""
    m = load_replica_mesh(src)
    V, C, tris, tri_oid, info, ply_path = (
        m[k] for k in ("vertices", "colors", "triangles", "object_id", "info", "path")
    )
    classes = {int(o["id"]): o for o in info["objects"]}
    id_to_label = info.get("id_to_label", [])
    bg_ids = set(cfg.background_class_ids)
    bg_names = {n.lower() for n in cfg.background_class_names}
    order = np.argsort(tri_oid, kind="stable")
    uniq, starts = np.unique(tri_oid[order], return_index=True)
    bounds = list(starts[1:]) + [len(order)]
    for iid, s, e in zip(uniq.tolist(), starts, bounds):
        obj = classes.get(iid)
        label = id_to_label[iid] if 0 <= iid < len(id_to_label) else (obj or {}).get("class_id", -1)
        name = (obj or {}).get("class_name", "unknown")
        oinfo = ObjectInfo(
            id=f"obj_{iid:04d}",
            class_name=name,
            source=f"{ply_path}#{iid}",
            instance_id=iid,
            extra={"class_id": int(label if label is not None else -1)},
        )
        if obj is None or label is None or label < 0:
            yield IngestedObject(oinfo, False, "no class: instance has no class label"), None
            continue
        if int(obj.get("class_id", label)) in bg_ids or name.lower() in bg_names:
            yield IngestedObject(oinfo, False, f"background: class '{name}'"), None
            continue
        tri = tris[np.sort(order[s:e])]
        used, inv = np.unique(tri.reshape(-1), return_inverse=True)
        arrays = {
            "vertices": V[used],
            "faces": inv.reshape(-1, 3).astype(np.int64),
            "colors": C[used],
        }
        yield IngestedObject(oinfo, True), arrays


# ---------------------------------------------------------------- mesh folders


def load_mesh_file(path: Path, cfg: IngestConfig) -> dict:
    """One mesh file → arrays (vertices, faces, colors uint8)."""
    import trimesh

    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types on corrupt files
        raise InputError(path, f"cannot load mesh ({type(exc).__name__}: {exc})") from exc
    if not isinstance(mesh, trimesh.Trimesh):
        raise InputError(path, "file holds no triangle mesh")
    v = np.asarray(mesh.vertices, np.float64)
    if path.suffix.lower() in (".glb", ".gltf"):  # glTF is Y-up: into the Z-up scene frame
        v = v @ GLTF_TO_SCENE[:3, :3].T
    f = np.asarray(mesh.faces, np.int64)
    _check_arrays(path, v, f, "mesh")
    colors = _vertex_colors(mesh, cfg, path)
    return {"vertices": v, "faces": f, "colors": colors}  # float64: geo-referenced files


def _vertex_colors(mesh, cfg: IngestConfig, path: Path | None = None) -> np.ndarray:
    visual = mesh.visual
    n = len(mesh.vertices)
    try:
        if visual.kind == "texture":
            visual = visual.to_color()
        if visual.kind in ("vertex", "face"):
            vc = np.asarray(visual.vertex_colors)[:, :3]
            if len(vc) == n:
                return vc.astype(np.uint8)
    except Exception as exc:  # a texture that cannot be sampled: fall back to grey, say so
        import warnings

        warnings.warn(
            f"{path or 'mesh'}: its colours cannot be read ({type(exc).__name__}: "
            f"{exc}); using grey",
            stacklevel=2,
        )
    return np.full((n, 3), round(cfg.default_gray * 255), np.uint8)


def read_folder(src: Path, cfg: IngestConfig):
    """Yield (IngestedObject, arrays) for each mesh file of a folder."""
    files = sorted(p for p in src.iterdir() if p.suffix.lower() in MESH_SUFFIXES and p.is_file())
    if not files:
        raise InputError(
            src, f"no mesh files ({', '.join(MESH_SUFFIXES)}) and no habitat/mesh_semantic.ply"
        )
    names_path = src / "classes.json"
    names = read_json(names_path, what="class names") if names_path.is_file() else {}
    for p, oid in folder_ids(src, files).items():
        info = ObjectInfo(id=oid, class_name=names.get(oid, "unknown"), source=str(p))
        yield IngestedObject(info, True), load_mesh_file(p, cfg)


def folder_ids(src: Path, files: list[Path]) -> dict[Path, str]:
    """Each mesh file's object id: its stem, so an id never changes when files are added.

    Refused (InputError naming the files): two files with one stem (``a.ply``, ``a.obj``) or
    stems differing only in case (one folder on a case-insensitive file system), and stems that
    cannot name a folder of the work directory: ``.``, ``..``, the temporary names the runner
    sweeps (``.tmp-*``) and names over :data:`online.ids.MAX_ID_BYTES` (a file name too long
    for the work directory's files otherwise).
    """
    ids: dict[Path, str] = {}
    seen: dict[str, Path] = {}
    for p in files:
        stem = p.stem
        if stem in (".", ".."):
            raise InputError(
                p,
                f"its name gives the object id {stem!r}, which cannot name a "
                "folder: rename the file",
            )
        too_long = id_length_problem(stem)
        if too_long:
            raise InputError(p, f"its name {too_long}")
        if stem.startswith(TMP_PREFIX):
            raise InputError(
                p,
                f"names starting with {TMP_PREFIX!r} are reserved for "
                "temporary files of the work directory: rename the file",
            )
        other = seen.get(stem.casefold())
        if other is not None:
            if other.stem == stem:
                raise InputError(
                    src,
                    f"{other.name} and {p.name} give the same object id "
                    f"{stem!r}: rename one of them",
                )
            raise InputError(
                src,
                f"{other.name} and {p.name} give object ids that differ only "
                "in case: rename one of them",
            )
        seen[stem.casefold()] = p
        ids[p] = stem
    return ids


# ---------------------------------------------------------------- the ingest step


def _source_files(src: Path, cfg: IngestConfig | None = None) -> list[Path]:
    """The files whose content decides whether an ingest can be reused."""
    if is_map_output(src):
        return source_files(src)
    if cfg is not None and is_sequence(src, cfg.sequence):
        return source_files(src, cfg.sequence.recording)
    files = [src / "habitat" / "mesh_semantic.ply", src / "habitat" / "info_semantic.json"]
    if not is_replica(src):
        files = sorted(p for p in src.iterdir() if p.is_file())
    return [p for p in files if p.exists()]


def ingest(src: str | Path, workdir: str | Path, cfg: IngestConfig) -> list[IngestedObject]:
    """Read the source and write raw per-object meshes; reuse them when the source is unchanged.

    "Unchanged" is by content: the SHA-256 of every source file, a file's stat standing in for
    it only under :mod:`pipeline.engine.filestamp`'s racy-timestamp rule (a file edited in place
    with its size and mtime kept is seen). Everything is read and checked before anything is
    written, so bad input leaves no file.
    """
    src, workdir = Path(src).resolve(), Path(workdir)
    if not src.exists():
        raise InputError(src, "source does not exist")
    wd = WorkDir(workdir)
    manifest_path = wd.manifest
    old = read_cached_json(manifest_path)  # a corrupt manifest: ingest again
    seq_file = src.is_file() and is_sequence(src, cfg.sequence)  # a .bag, a .mcap
    files = _source_files(src, cfg) if src.is_dir() or seq_file else []
    stats = content_stamp(files, (old or {}).get("file_stats"))
    hashed = stats.pop("hashed")
    stamp = {"source": str(src), "files": contents(stats), "config": config_hash(cfg)}
    if old is not None:
        if old.get("stamp") == stamp and all(
            Path(o["path"]).is_file() for o in old["objects"] if o["keep"]
        ):
            if hashed:  # touched, copied or just written: remember the stats now hashed
                write_text(manifest_path, json.dumps({**old, "file_stats": stats}, indent=1))
            return [manifest_object(o) for o in old["objects"]]
    if not (src.is_dir() or seq_file):
        raise InputError(
            src,
            "source must be a Replica scene folder, a folder of meshes, a sequence folder or "
            "a ROS bag",
        )

    saved_map = is_map_output(src)
    sequence = not saved_map and is_sequence(src, cfg.sequence)
    reader = (
        read_map
        if saved_map
        else read_sequence
        if sequence
        else read_replica
        if is_replica(src)
        else read_folder
    )
    found = list(reader(src, cfg))
    if not any(o.keep for o, _ in found):
        raise InputError(src, "scene holds no objects (only background / class-less instances)")
    for obj, arrays in found:
        if arrays is None:
            continue
        names = (
            ("model",)
            if saved_map
            else SEQUENCE_ARRAYS
            if sequence
            else ("vertices", "faces", "colors")
        )
        obj.digest = array_digest(*(arrays[k] for k in names))
        obj.path = str(wd.raw(obj.info.id))
        if not _same_digest(obj.path, obj.digest):
            with atomic_path(obj.path) as tmp:
                (np.savez_compressed if sequence else np.savez)(tmp, digest=obj.digest, **arrays)
    kind = (
        "map"
        if saved_map
        else "sequence"
        if sequence
        else "replica"
        if reader is read_replica
        else "folder"
    )
    doc = {
        "stamp": stamp,
        "file_stats": stats,
        "kind": kind,
        "config": to_dict(cfg),
        "objects": [manifest_entry(o) for o, _ in found],
    }
    write_text(manifest_path, json.dumps(doc, indent=1))
    return [o for o, _ in found]


def _same_digest(path: str, digest: str) -> bool:
    if not os.path.isfile(path):
        return False
    try:
        with np.load(path) as z:
            return str(z["digest"]) == digest
    except Exception:
        return False


def load_raw(path: str | Path) -> dict:
    """Arrays of one ingested object."""
    with np.load(path) as z:
        return {k: z[k] for k in ("vertices", "faces", "colors")}
