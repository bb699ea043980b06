"""``priorlib compare RUN [RUN ...] [-o OUT.md]``: evaluations of several maps side by side.

Each RUN is a ``priorlib evaluate`` output folder (with ``metrics.json``) or a ``priorlib-map``
folder holding one in ``eval/``. For every protocol that all runs were scored under, one row per
run: the mean accuracy, completion and completion ratios **over the objects every run
reconstructed** (means over different object sets are not comparable: a method that leaves out
its hardest object looks better), then how many objects it scored and missed. A
``priorlib-map --seeds N`` folder is one row: the mean ± sample standard deviation of its
runs' means (the paper averages its scene-level results over 5 runs). The object-level
rows stay in each run's own ``summary.md``. The method of a map (``report.json``) names its row
beside its folder. Writes the tables as Markdown to ``-o`` (atomically) and prints them.
Exit 2 when a run has no metrics, the runs were scored against different scenes or share no
protocol.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from online.atomic import read_json, write_text
from online.cliformat import add_out, plain
from online.errors import InputError
from online.outfile import MD_MARK, check_out_file
from pipeline.evaluation.mapdoc import read_map_report

METRIC_COLUMNS = (
    ("acc cm", "accuracy_cm"),
    ("comp cm", "completion_cm"),
    ("CR@1cm %", "cr_1cm"),
    ("CR@5cm %", "cr_5cm"),
)
"""(table header, metrics key) of the columns of every score table."""


def register(subparsers) -> None:
    """Add the ``compare`` subcommand."""
    p = subparsers.add_parser(
        "compare",
        help="put several evaluations side by side",
        description=plain(__doc__.split("\n\n")[0]),
    )
    p.add_argument(
        "runs", type=Path, nargs="+", metavar="RUN", help="evaluate outputs or priorlib-map folders"
    )
    p.add_argument(
        "--protocol", nargs="+", default=None, metavar="NAME", help="only these protocols"
    )
    add_out(p, "the Markdown file to write the tables to (default: print only)", required=False)
    p.add_argument(
        "--force",
        action="store_true",
        help="replace OUT even when it is not a table priorlib compare wrote (never an input)",
    )
    p.set_defaults(func=run)


def load_run(path: Path, eval_root: Path | None = None) -> tuple[str, list[dict]]:
    """(row label, its metrics.json documents) of one run folder: one document, or one per
    run of a ``priorlib-map --seeds N`` folder (``seeds.json``; each run's ``eval/``, or
    ``eval_root/<run>`` where ``priorlib evaluate -o`` put them)."""
    if (path / "seeds.json").is_file():
        runs = read_json(path / "seeds.json", what="seeds.json").get("runs")
        if not (isinstance(runs, list) and runs and all(isinstance(r, str) for r in runs)):
            raise InputError(path / "seeds.json", "'runs' must be a non-empty list of folders")
        docs = [_load_one(eval_root / r if eval_root else path / r)[1] for r in runs]
        label = _load_one(eval_root / runs[0] if eval_root else path / runs[0])[0]
        label = label.replace(runs[0], path.name, 1)
        return f"{label} x{len(runs)}", docs
    label, doc = _load_one(path)
    return label, [doc]


def _load_one(path: Path) -> tuple[str, dict]:
    """(row label, metrics.json document) of one evaluated map."""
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
        method = read_map_report(report).get("method", "neural")
        label = f"{label} ({method})"
    return label, doc


def protocol_keys(doc: dict) -> list[str]:
    """The protocols' keys of a metrics.json: all but the paths (``*_path``) and ``aligned``
    (``evaluate --align-to``'s record)."""
    return [k for k in doc if not k.endswith("_path") and k != "aligned"]


def _check_doc(path: Path, doc: dict) -> None:
    """metrics.json as ``priorlib evaluate`` writes it, else InputError naming it."""
    if not isinstance(doc.get("scene_path"), str):
        raise InputError(
            path, "metrics.json names no 'scene_path' (not written by this priorlib evaluate)"
        )
    for proto in protocol_keys(doc):
        res = doc[proto]
        if not (isinstance(res, dict) and "objects" in res):
            raise InputError(path, f"protocol {proto!r} is malformed: not a result with 'objects'")
        objs, missing = res["objects"], res.get("missing", [])
        ok = (
            isinstance(objs, dict)
            and isinstance(missing, list)
            and all(
                isinstance(m, dict)
                and all(isinstance(m.get(k), (int, float)) for _, k in METRIC_COLUMNS)
                for m in objs.values()
            )
        )
        if not ok:
            raise InputError(
                path,
                f"protocol {proto!r} is malformed: 'objects' must map ids "
                "to their metrics, 'missing' be a list",
            )


def compare(groups: list[tuple[str, list[dict]]], protocols=None) -> dict:
    """Per protocol shared by all runs: the common objects and each run's means over them.

    A run is (label, documents): one evaluation, or one per seed. Over the objects every
    document of every run scored (``common``), each document's mean m_s; the run's row holds
    mean_s m_s and, over S > 1 documents, the spread ``<metric>_std`` = sqrt(Σ (m_s − m̄)² /
    (S − 1)) (sample standard deviation; 0 for one document).

    Returns ``{protocol: {"common": [ids], "left_out": {id: [runs without it]}, "rows":
    [{"run", "runs", "n_objects", "missing", <metric>, <metric>_std}]}}`` (``n_objects`` /
    ``missing``: means over the documents; ``left_out``: the objects some run scored that are
    not in every run, so not in the means, and the runs that lack them). When some runs lack
    objects the others have, ``"<protocol>, runs with every object"`` comes first: the same
    table of the runs that have them all, over all of them.
    """
    docs = [d for _, ds in groups for d in ds]
    shared = [p for p in protocol_keys(docs[0]) if all(isinstance(d.get(p), dict) for d in docs)]
    if protocols is not None:
        shared = [p for p in shared if p in protocols]
    out = {}
    for proto in shared:
        t = _table(groups, proto)
        whole = [
            (label, ds)
            for label, ds in groups
            if label not in {r for runs in t["left_out"].values() for r in runs}
        ]
        if t["left_out"] and whole:
            out[f"{proto}, runs with every object"] = _table(whole, proto)
        out[proto] = t
    return out


def _table(groups: list[tuple[str, list[dict]]], proto: str) -> dict:
    """:func:`compare`'s table of one protocol over ``groups``."""
    docs = [d for _, ds in groups for d in ds]
    common = set.intersection(*(set(d[proto]["objects"]) for d in docs))
    common = sorted(common, key=lambda k: (not k.lstrip("-").isdigit(), k.zfill(8)))
    left_out = {}
    for k in sorted({k for d in docs for k in d[proto]["objects"]} - set(common)):
        left_out[k] = [
            label for label, ds in groups if any(k not in d[proto]["objects"] for d in ds)
        ]
    rows = []
    for label, ds in groups:
        row = {
            "run": label,
            "runs": len(ds),
            "n_objects": float(np.mean([len(d[proto]["objects"]) for d in ds])),
            "missing": float(np.mean([len(d[proto]["missing"]) for d in ds])),
        }
        for _, key in METRIC_COLUMNS:
            per = [
                float(np.mean([d[proto]["objects"][k][key] for k in common]))
                if common
                else float("nan")
                for d in ds
            ]
            row[key] = float(np.mean(per))
            row[f"{key}_std"] = float(np.std(per, ddof=1)) if len(per) > 1 else 0.0
        rows.append(row)
    return {"common": common, "left_out": left_out, "rows": rows}


def _cells(r: dict) -> list[str]:
    """The metric cells of a row: ``mean`` or, for several runs, ``mean ± spread``."""
    if r["runs"] == 1:
        return [f"{r[k]:.2f}" for _, k in METRIC_COLUMNS]
    return [f"{r[k]:.2f} ± {r[k + '_std']:.2f}" for _, k in METRIC_COLUMNS]


def _count(v: float) -> str:
    return f"{v:g}" if float(v).is_integer() else f"{v:.1f}"


def to_markdown(table: dict) -> str:
    """The :func:`compare` result as Markdown tables, one per protocol."""
    lines = []
    for proto, t in table.items():
        lines += [
            f"## {proto}: means over {len(t['common'])} common objects",
            "",
            "| run | " + " | ".join(c for c, _ in METRIC_COLUMNS) + " | objects | missing |",
            "|---" * (len(METRIC_COLUMNS) + 3) + "|",
        ]
        for r in t["rows"]:
            lines.append(
                f"| {r['run']} | {' | '.join(_cells(r))} | {_count(r['n_objects'])} | "
                f"{_count(r['missing'])} |"
            )
        if any(r["runs"] > 1 for r in t["rows"]):
            lines += ["", "x N: mean ± sample standard deviation over N runs (seeds)."]
        if t.get("left_out"):
            lines += ["", left_out_line(t["left_out"])]
        lines.append("")
    return "\n".join(lines)


def left_out_line(left_out: dict) -> str:
    """The objects outside the means and the runs without them, in one line."""
    parts = [f"{k} (not in {', '.join(runs)})" for k, runs in left_out.items()]
    return "Not in the means, as not every run has them: " + "; ".join(parts) + "."


def run(args: argparse.Namespace) -> int:

    if args.out is not None:  # a user's file there is not replaced (online.outfile)
        read = [r / f for r in args.runs for f in ("metrics.json", "eval/metrics.json")]
        read += [r / "report.json" for r in args.runs]
        check_out_file(args.out, "markdown", inputs=args.runs + read, force=args.force)
    docs = [load_run(p) for p in args.runs]
    scenes = {str(Path(d["scene_path"]).resolve()) for _, ds in docs for d in ds}
    if len(scenes) > 1:
        raise InputError(
            args.runs[0], f"the runs were scored against different scenes: {sorted(scenes)}"
        )
    table = compare(docs, args.protocol)
    if not table:
        raise InputError(args.runs[0], "the runs share no evaluated protocol")
    md = to_markdown(table)
    if args.out is not None:
        write_text(args.out, f"{MD_MARK}\n{md}")
    print_table(table)
    return 0


def print_table(table: dict) -> None:
    """The :func:`compare` result as rich tables on stdout."""
    from rich.console import Console
    from rich.table import Table

    console = Console()
    if not console.is_terminal:  # a pipe or a file: no wrapping inside "mean ± spread" cells
        console = Console(width=160)
    for proto, t in table.items():
        tab = Table(title=f"{proto}: means over {len(t['common'])} common objects")
        tab.add_column("run", no_wrap=True)
        for col in (*(c for c, _ in METRIC_COLUMNS), "objects", "missing"):
            tab.add_column(col, justify="right")
        for r in t["rows"]:
            tab.add_row(r["run"], *_cells(r), _count(r["n_objects"]), _count(r["missing"]))
        console.print(tab)
        if t.get("left_out"):
            console.print(left_out_line(t["left_out"]))
