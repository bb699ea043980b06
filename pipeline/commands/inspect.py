"""``priorlib inspect LIBRARY [--json]``: what a library holds, one row per object."""

from __future__ import annotations

import json
from pathlib import Path

from online.library import ROOT_ATTRS, Library


def describe(path: str | Path) -> dict:
    """A library as a JSON-able dict: file attributes and one record per object."""

    with Library(path) as lib:
        a = lib.attrs
        objects = []
        for oid in lib.ids:
            r = lib.info(oid)
            objects.append(
                {
                    "id": oid,
                    "class_name": r.class_name,
                    "size_m": [round(float(v), 4) for v in r.size],
                    "views": r.n_views,
                    "model_params": r.model_params,
                    "model_bytes": r.model_bytes,
                    "source_mesh_sha256": r.source_mesh_sha256,
                    "instance_id": r.instance_id,
                    "source": r.source_kind,
                    "provenance": r.provenance,
                }
            )
    keys = [k for k in ROOT_ATTRS if k not in ("preprocess", "crop", "build_config")]  # JSON blobs
    doc = {"path": str(path), "bytes": Path(path).stat().st_size}
    doc.update({k: a.get(k) for k in keys})
    doc["objects"] = objects
    return doc


def print_table(doc: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    emb = (
        f"{doc['clip_model']} ({doc['clip_pretrained']}), dim {doc['embedding_dim']}"
        if doc["has_embeddings"]
        else "none"
    )
    title = (
        f"{doc['path']}: {doc['n_objects']} objects, {doc['bytes'] / 1e6:.1f} MB, "
        f"schema {doc['schema_version']}, embeddings {emb}"
    )
    t = Table()
    for col, just in (
        ("id", "left"),
        ("class", "left"),
        ("source", "left"),
        ("size (m)", "right"),
        ("views", "right"),
        ("model", "right"),
    ):
        t.add_column(col, justify=just)
    for o in doc["objects"]:
        size = " × ".join(f"{v:.2f}" for v in o["size_m"])
        model = f"{o['model_params'] / 1e3:.0f}k params, {o['model_bytes'] / 1024:.0f} KiB"
        src = o.get("source", "mesh")
        if src == "sequence":
            fr = o["provenance"].get("frames") or []
            src += f" #{o['instance_id']}, {len(fr)} frames"
        t.add_row(o["id"], o["class_name"], src, size, str(o["views"]), model)
    console = Console()
    console.print(title, highlight=False, soft_wrap=True)
    console.print(t)
    if not doc["has_embeddings"]:
        from pipeline.clipnotes import warn_no_embeddings

        warn_no_embeddings(doc["path"], doc.get("no_embeddings_reason"))


def register(subparsers) -> None:
    """Add ``priorlib inspect``."""
    p = subparsers.add_parser("inspect", help="list the objects of a library file")
    p.add_argument("library", type=Path, metavar="LIB", help="library file (.h5)")
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=main)


def main(args) -> int:
    doc = describe(args.library)
    if args.json:
        print(json.dumps(doc, indent=1))
    else:
        print_table(doc)
    return 0
