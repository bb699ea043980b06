"""``priorlib compare RUN [RUN ...] [-o OUT.md]``: evaluations of several maps side by side.

Each RUN is a ``priorlib evaluate`` output folder (with ``metrics.json``) or a ``priorlib-map``
folder holding one in ``eval/``. For every protocol that all runs were scored under, one row per
run: the mean accuracy, completion and completion ratios **over the objects every run
reconstructed** (means over different object sets are not comparable: a method that leaves out
its hardest object looks better), then how many objects it scored and missed. The object-level
rows stay in each run's own ``summary.md``. The method of a map (``report.json``) names its row
beside its folder. Writes the tables as Markdown to ``-o`` (atomically) and prints them.
Exit 2 when a run has no metrics, the runs were scored against different scenes or share no
protocol.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from online.atomic import read_json
from online.errors import InputError
from pipeline.evalcmd import METRIC_COLUMNS as _COLS


def register(subparsers) -> None:
    """Add the ``compare`` subcommand."""
    p = subparsers.add_parser("compare", help="put several evaluations side by side",
                              description=__doc__.split("\n\n")[0])  # fmt: skip
    p.add_argument("runs", type=Path, nargs="+", help="evaluate outputs or priorlib-map folders")
    p.add_argument("--protocol", nargs="+", default=None, help="only these protocols")
    p.add_argument("-o", "--out", type=Path, default=None, help="write the tables (Markdown)")
    p.set_defaults(func=run)


def load_run(path: Path) -> tuple[str, dict]:
    """(row label, metrics.json document) of one run folder."""
    for metrics in (path / "metrics.json", path / "eval" / "metrics.json"):
        if metrics.is_file():
            break
    else:
        raise InputError(path, "no metrics.json (here or in eval/): run priorlib evaluate first")
    doc = read_json(metrics, what="metrics.json")
    _check_doc(metrics, doc)
    folder = metrics.parent
    label = folder.parent.name if folder.name == "eval" else folder.name
    report = Path(doc.get("map_path", folder.parent)) / "report.json"
    if report.is_file():
        method = read_json(report, what="report.json").get("method", "neural")
        label = f"{label} ({method})"
    return label, doc


def _check_doc(path: Path, doc: dict) -> None:
    """metrics.json as ``priorlib evaluate`` writes it, else InputError naming it."""
    if not isinstance(doc.get("scene_path"), str):
        raise InputError(path, "metrics.json names no 'scene_path' (not written by this "
                         "priorlib evaluate)")  # fmt: skip
    for proto, res in doc.items():
        if proto.endswith("_path"):
            continue
        if not (isinstance(res, dict) and "objects" in res):
            raise InputError(path, f"protocol {proto!r} is malformed: not a result with "
                             "'objects'")  # fmt: skip
        objs, missing = res["objects"], res.get("missing", [])
        ok = isinstance(objs, dict) and isinstance(missing, list) and all(
            isinstance(m, dict) and all(isinstance(m.get(k), (int, float)) for _, k in _COLS)
            for m in objs.values()
        )  # fmt: skip
        if not ok:
            raise InputError(path, f"protocol {proto!r} is malformed: 'objects' must map ids "
                             "to their metrics, 'missing' be a list")  # fmt: skip


def compare(docs: list[tuple[str, dict]], protocols=None) -> dict:
    """Per protocol shared by all runs: the common objects and each run's means over them.

    Returns ``{protocol: {"common": [ids], "rows": [{"run", "n_objects", "missing",
    <metric>: mean over common}]}}``.
    """
    shared = [p for p in docs[0][1] if not p.endswith("_path")
              and all(isinstance(d.get(p), dict) for _, d in docs)]  # fmt: skip
    if protocols is not None:
        shared = [p for p in shared if p in protocols]
    out = {}
    for proto in shared:
        common = set.intersection(*(set(d[proto]["objects"]) for _, d in docs))
        common = sorted(common, key=lambda k: (not k.lstrip("-").isdigit(), k.zfill(8)))
        rows = []
        for label, d in docs:
            objs = d[proto]["objects"]
            row = {"run": label, "n_objects": len(objs), "missing": len(d[proto]["missing"])}
            for _, key in _COLS:
                vals = [objs[k][key] for k in common]
                row[key] = float(np.mean(vals)) if vals else float("nan")
            rows.append(row)
        out[proto] = {"common": common, "rows": rows}
    return out


def to_markdown(table: dict) -> str:
    """The :func:`compare` result as Markdown tables, one per protocol."""
    lines = []
    for proto, t in table.items():
        lines += [f"## {proto}: means over {len(t['common'])} common objects", "",
                  "| run | " + " | ".join(c for c, _ in _COLS) + " | objects | missing |",
                  "|---" * (len(_COLS) + 3) + "|"]  # fmt: skip
        for r in t["rows"]:
            vals = " | ".join(f"{r[k]:.2f}" for _, k in _COLS)
            lines.append(f"| {r['run']} | {vals} | {r['n_objects']} | {r['missing']} |")
        lines.append("")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from online.atomic import write_text

    docs = [load_run(p) for p in args.runs]
    scenes = {str(Path(d["scene_path"]).resolve()) for _, d in docs}
    if len(scenes) > 1:
        raise InputError(args.runs[0], f"the runs were scored against different scenes: "
                         f"{sorted(scenes)}")  # fmt: skip
    table = compare(docs, args.protocol)
    if not table:
        raise InputError(args.runs[0], "the runs share no evaluated protocol")
    md = to_markdown(table)
    if args.out is not None:
        write_text(args.out, md)
    _print(table)
    return 0


def _print(table: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    for proto, t in table.items():
        tab = Table(title=f"{proto}: means over {len(t['common'])} common objects")
        tab.add_column("run", no_wrap=True)
        for col in (*(c for c, _ in _COLS), "objects", "missing"):
            tab.add_column(col, justify="right")
        for r in t["rows"]:
            tab.add_row(r["run"], *(f"{r[k]:.2f}" for _, k in _COLS), str(r["n_objects"]),
                        str(r["missing"]))  # fmt: skip
        Console().print(tab)
