"""Binary/ASCII PLY reading with per-face properties (what Replica's ``mesh_semantic.ply`` needs).

trimesh triangulates quads and keeps no per-face ``object_id``; Open3D drops it too. This reader
parses the header, then the vertex and face elements with numpy, keeping every property.
Quads are split the way vMAP does: quad q → triangles (q0, q1, q2) and (q2, q3, q0).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from online.atomic import atomic_path
from online.errors import InputError
from online.shapes import check_shape

_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


@dataclass
class PlyData:
    """Vertex and face properties of a PLY file."""

    vertex: dict[str, np.ndarray]
    """Vertex property name → (V,) array."""
    faces: list[np.ndarray]
    """Per face, its vertex indices (only filled when faces have mixed sizes)."""
    face_array: np.ndarray | None
    """(F, k) int64 vertex indices when every face has the same size k, else None."""
    face_props: dict[str, np.ndarray]
    """Face scalar property name → (F,) array (e.g. ``object_id``)."""


def _parse_header(path: Path, raw: bytes):
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise InputError(path, "not a PLY file (no 'ply' magic or no 'end_header')")
    nl = raw.find(b"\n", end)
    if nl < 0:
        raise InputError(path, "PLY header is not terminated")
    header = raw[:nl].decode("ascii", errors="replace").splitlines()
    fmt, elements = None, []
    for line in header:
        tok = line.split()
        if not tok:
            continue
        try:
            if tok[0] == "format":
                fmt = tok[1]
            elif tok[0] == "element":
                elements.append({"name": tok[1], "count": int(tok[2]), "props": []})
            elif tok[0] == "property":
                if not elements:
                    raise InputError(path, f"PLY property before any element: {line!r}")
                if tok[1] == "list":
                    elements[-1]["props"].append(("list", tok[4], _TYPES[tok[2]], _TYPES[tok[3]]))
                else:
                    if tok[1] not in _TYPES:
                        raise InputError(path, f"unknown PLY property type {tok[1]!r}")
                    elements[-1]["props"].append(("scalar", tok[2], _TYPES[tok[1]]))
        except InputError:
            raise
        except (ValueError, IndexError, KeyError) as exc:
            raise InputError(path, f"bad PLY header line {line!r}") from exc
        if elements and elements[-1]["count"] < 0:
            raise InputError(path, f"bad PLY header line {line!r}: negative count")
    if fmt not in ("binary_little_endian", "binary_big_endian", "ascii"):
        raise InputError(path, f"unsupported PLY format {fmt!r}")
    return fmt, elements, nl + 1


def read_ply(path: str | Path) -> PlyData:
    """Read a PLY file's ``vertex`` and ``face`` elements with all their properties."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise InputError(path, f"cannot read file ({exc.strerror})") from exc
    if not raw:
        raise InputError(path, "file is empty")
    fmt, elements, offset = _parse_header(path, raw)
    if fmt == "ascii":
        return _read_ascii(path, raw[offset:], elements)
    endian = "<" if fmt == "binary_little_endian" else ">"
    out = {}
    for el in elements:
        out[el["name"]], offset = _read_binary_element(path, raw, offset, el, endian)
    if "vertex" not in out:
        raise InputError(path, "PLY has no 'vertex' element")
    vertex = out["vertex"]
    faces, face_array, face_props = out.get("face", ([], None, {}))
    return PlyData(vertex=vertex[2], faces=faces, face_array=face_array, face_props=face_props)


def _read_binary_element(path, raw, offset, el, endian):
    n = el["count"]
    props = el["props"]
    lists = [p for p in props if p[0] == "list"]
    if not lists:
        dt = np.dtype([(p[1], endian + p[2]) for p in props])
        need = dt.itemsize * n
        if len(raw) - offset < need:
            raise InputError(
                path,
                f"file ends early: element '{el['name']}' needs {need} bytes, "
                f"{len(raw) - offset} left (truncated?)",
            )
        arr = np.frombuffer(raw, dtype=dt, count=n, offset=offset)
        return ([], None, {k: arr[k].copy() for k in dt.names}), offset + need
    # fixed-size lists (all quads, or all triangles): read the first count and try a structured dtype
    if n == 0:
        empty = {p[1]: np.zeros(0, p[2]) for p in props if p[0] == "scalar"}
        return ([], np.zeros((0, 3), np.int64), empty), offset
    first = [p for p in props]
    cnt_t = np.dtype(endian + lists[0][2])
    # find offset of the list count within a record
    pre = np.dtype([(p[1], endian + p[2]) for p in first[: first.index(lists[0])]])
    if len(raw) - offset < pre.itemsize + cnt_t.itemsize:
        raise InputError(path, f"file ends early in element '{el['name']}' (truncated?)")
    k = int(np.frombuffer(raw, dtype=cnt_t, count=1, offset=offset + pre.itemsize)[0])
    fields = []
    for p in props:
        if p[0] == "list":
            fields += [(p[1] + "__n", endian + p[2]), (p[1], endian + p[3], (k,))]
        else:
            fields.append((p[1], endian + p[2]))
    dt = np.dtype(fields)
    need = dt.itemsize * n
    if len(raw) - offset >= need:
        arr = np.frombuffer(raw, dtype=dt, count=n, offset=offset)
        if all(np.all(arr[p[1] + "__n"] == k) for p in lists):
            name = lists[0][1]
            scalars = {p[1]: arr[p[1]].copy() for p in props if p[0] == "scalar"}
            return ([], arr[name].astype(np.int64), scalars), offset + need
    return _read_binary_varlist(path, raw, offset, el, endian)


def _read_binary_varlist(path, raw, offset, el, endian):
    """Slow path: faces of mixed sizes."""
    faces, scalars = [], {p[1]: [] for p in el["props"] if p[0] == "scalar"}
    for _ in range(el["count"]):
        for p in el["props"]:
            if p[0] == "list":
                ct, it = np.dtype(endian + p[2]), np.dtype(endian + p[3])
                if offset + ct.itemsize > len(raw):
                    raise InputError(
                        path, f"file ends early in element '{el['name']}' (truncated?)"
                    )
                k = int(np.frombuffer(raw, ct, 1, offset)[0])
                offset += ct.itemsize
                if offset + k * it.itemsize > len(raw):
                    raise InputError(
                        path, f"file ends early in element '{el['name']}' (truncated?)"
                    )
                faces.append(np.frombuffer(raw, it, k, offset).astype(np.int64))
                offset += k * it.itemsize
            else:
                t = np.dtype(endian + p[2])
                if offset + t.itemsize > len(raw):
                    raise InputError(
                        path, f"file ends early in element '{el['name']}' (truncated?)"
                    )
                scalars[p[1]].append(np.frombuffer(raw, t, 1, offset)[0])
                offset += t.itemsize
    return (faces, None, {k: np.asarray(v) for k, v in scalars.items()}), offset


def _read_ascii(path, body: bytes, elements):
    tokens = re.split(rb"\s+", body.strip())
    pos, out = 0, {}
    for el in elements:
        props, faces, cols = el["props"], [], {p[1]: [] for p in el["props"] if p[0] == "scalar"}
        for _ in range(el["count"]):
            for p in props:
                if pos >= len(tokens):
                    raise InputError(
                        path, f"file ends early in element '{el['name']}' (truncated?)"
                    )
                if p[0] == "list":
                    k = int(tokens[pos])
                    faces.append(np.array([int(t) for t in tokens[pos + 1 : pos + 1 + k]]))
                    pos += 1 + k
                else:
                    cols[p[1]].append(float(tokens[pos]))
                    pos += 1
        arrays = {k: np.asarray(v, dtype=_TYPES_NP(el, k)) for k, v in cols.items()}
        same = faces and len({len(f) for f in faces}) == 1
        out[el["name"]] = (faces, np.stack(faces) if same else None, arrays)
    vertex = out.get("vertex")
    if vertex is None:
        raise InputError(path, "PLY has no 'vertex' element")
    faces, face_array, face_props = out.get("face", ([], None, {}))
    return PlyData(vertex=vertex[2], faces=faces, face_array=face_array, face_props=face_props)


def _TYPES_NP(el, name):  # noqa: N802 - tiny helper
    for p in el["props"]:
        if p[0] == "scalar" and p[1] == name:
            return p[2]
    return "f8"


def split_quads(faces: np.ndarray) -> np.ndarray:
    """(F, 4) quads → (2F, 3) triangles; triangle i = (q0, q1, q2), i + F = (q2, q3, q0)."""
    faces = np.asarray(faces)
    check_shape(faces, ("F", 4), "quads")
    return np.concatenate([faces[:, [0, 1, 2]], faces[:, [2, 3, 0]]], axis=0)


def write_replica_ply(path: str | Path, vertices, colors, quads, object_id, id_dtype="i4") -> None:
    """Write a Replica-style ``mesh_semantic.ply`` (binary LE, quads, per-face ``object_id``).

    Args: vertices (V, 3) float; colors (V, 3) uint8; quads (F, 4) int; object_id (F,) int.
    """

    vertices = np.asarray(vertices, np.float32)
    colors = np.asarray(colors, np.uint8)
    quads = np.asarray(quads, np.int32)
    object_id = np.asarray(object_id)
    check_shape(vertices, ("V", 3), "vertices")
    check_shape(colors, vertices.shape, "colors")
    check_shape(quads, ("F", 4), "quads")
    check_shape(object_id, (len(quads),), "object_id")
    tname = {"i4": "int", "u2": "ushort", "i2": "short", "u4": "uint", "f4": "float"}[id_dtype]
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(vertices)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        f"element face {len(quads)}\n"
        "property list uchar int vertex_indices\n"
        f"property {tname} object_id\nend_header\n"
    )
    vdt = np.dtype(
        [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")]
    )
    v = np.empty(len(vertices), vdt)
    v["x"], v["y"], v["z"] = vertices.T
    v["r"], v["g"], v["b"] = colors.T
    fdt = np.dtype([("n", "u1"), ("idx", "<i4", (4,)), ("oid", "<" + id_dtype)])
    f = np.empty(len(quads), fdt)
    f["n"], f["idx"], f["oid"] = 4, quads, object_id
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(header.encode("ascii"))
            fh.write(v.tobytes())
            fh.write(f.tobytes())
