"""``priorlib merge LIB.h5 [LIB.h5 ...] -o OUT.h5``: one library from several.

For libraries built from different sources (a mesh folder, a scene, a recorded sequence, a
map's saved models): every object group is copied as it is (parameters, views, thumbnail,
provenance), ``/index`` is rebuilt over all objects (rows padded to the largest view count
with zero, invalid rows) and the root attributes are the first library's, with ``n_objects``,
``n_views`` and ``build_config`` (``{"merged": [each library's path and build_config]}``)
set for the result. Refused (exit 2, naming the file): an object id in two libraries, or
libraries embedded differently (with and without embeddings, another model, dimension,
preprocessing or crop). Written atomically.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from online.atomic import atomic_path
from online.cliformat import add_out, plain
from online.errors import InputError
from online.library import Library
from online.outfile import check_out_file

_SAME = ("has_embeddings", "clip_model", "clip_pretrained", "embedding_dim", "preprocess", "crop")


def merge(paths: list[Path], out: Path, compression: int = 4) -> dict:
    """Merge the libraries ``paths`` into ``out`` (module docstring). Returns a summary."""
    import h5py

    libs = [Library(p) for p in paths]
    try:
        a0 = libs[0].attrs
        owner: dict[str, Path] = {}
        for lib in libs:
            a = lib.attrs
            for k in _SAME:
                if json.dumps(a.get(k), sort_keys=True) != json.dumps(a0.get(k), sort_keys=True):
                    raise InputError(
                        lib.path,
                        f"{k} is {a.get(k)!r}, {libs[0].path} has "
                        f"{a0.get(k)!r}: libraries to merge must be embedded alike",
                    )
            for oid in lib.ids:
                if oid in owner:
                    raise InputError(lib.path, f"object {oid!r} is also in {owner[oid]}")
                owner[oid] = lib.path
        ids = sorted(owner)
        by_id = {oid: lib for lib in libs for oid in lib.ids}
        with atomic_path(out) as tmp:
            with h5py.File(tmp, "w", libver=("v110", "v110")) as f:
                objs = f.create_group("objects")
                for oid in ids:
                    by_id[oid]._f.copy(by_id[oid]._f["objects"][oid], objs, name=oid)
                n_views = _index(f, ids, by_id, a0, compression)
                for k, v in libs[0]._f.attrs.items():
                    f.attrs[k] = v
                f.attrs["n_objects"] = len(ids)
                f.attrs["n_views"] = int(n_views)
                f.attrs["build_config"] = json.dumps(
                    {
                        "merged": [
                            {"path": str(lib.path), "build_config": lib.attrs.get("build_config")}
                            for lib in libs
                        ]
                    },
                    sort_keys=True,
                )
    finally:
        for lib in libs:
            lib.close()
    return {"objects": len(ids), "libraries": len(libs)}


def _index(f, ids, by_id, a0: dict, compression: int) -> int:
    """``/index`` over all objects (when embedded); returns the views per object Vmax."""
    if not a0.get("has_embeddings"):
        return max(int(by_id[o]._f.attrs.get("n_views", 0)) for o in ids) if ids else 0
    rows = {}
    for oid in ids:
        lib = by_id[oid]
        r = lib.index_ids.index(oid)
        rows[oid] = (lib.embeddings[r], lib.valid[r])
    v_max = max(e.shape[0] for e, _ in rows.values())
    d = int(a0["embedding_dim"])
    mat = np.zeros((len(ids), v_max, d), np.float16)
    valid = np.zeros((len(ids), v_max), bool)
    for i, oid in enumerate(ids):
        e, ok = rows[oid]
        mat[i, : len(e)], valid[i, : len(ok)] = e, ok
    import h5py

    g = f.create_group("index")
    kw = dict(compression="gzip", compression_opts=compression) if compression else {}
    g.create_dataset("embeddings", data=mat, chunks=(1, v_max, d), track_times=False, **kw)
    g.create_dataset("valid", data=valid, track_times=False)
    g.create_dataset(
        "object_ids",
        data=np.array(ids, dtype=object),
        dtype=h5py.string_dtype("utf-8"),
        track_times=False,
    )
    return v_max


def register(subparsers) -> None:
    """Add ``priorlib merge``."""
    p = subparsers.add_parser(
        "merge",
        help="one library from several (e.g. meshes + a video)",
        description=plain(__doc__.split("\n\n")[0]),
    )
    p.add_argument("libraries", type=Path, nargs="+", metavar="LIB", help="library files (.h5)")
    add_out(p, "the merged library file to write (.h5)")
    p.add_argument(
        "--force",
        action="store_true",
        help="replace OUT even when it is not a priorlib library (never an input)",
    )
    p.set_defaults(func=main)


def main(args) -> int:
    out = Path(args.out)
    if any(Path(p).resolve() == out.resolve() for p in args.libraries):
        raise InputError(out, "is one of the inputs: write the merged library elsewhere")
    check_out_file(out, "library", inputs=args.libraries, force=args.force)
    s = merge(list(args.libraries), out)
    print(f"{out}: {s['objects']} objects from {s['libraries']} libraries")
    return 0
