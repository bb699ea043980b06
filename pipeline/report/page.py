"""``priorlib report PATH [PATH ...] -o report.html``: one self-contained page to look at.

Each PATH is a library file (``LIB.h5``, with its build's work directory ``LIB.h5.work`` when it
is there), a ``priorlib-map`` output folder (with its ``eval/`` when scored) or a ``priorlib
evaluate`` output folder. The page has one section per PATH and, for two or more scored runs,
the ``priorlib compare`` table with a bar chart, first. Everything is inside the one HTML file: images
are PNG data URIs, plots inline SVG, the style sheet inlined from the package's template, the
3D views ``<model-viewer>`` elements with their GLB as a data URI and the model-viewer script
inlined (:mod:`pipeline.report.viewer`); it loads nothing from the network and runs no other
script.

* library: per object its thumbnail, the learned prior's mesh rendered beside the source mesh
  (same cameras) and both in 3D (:mod:`pipeline.report.priors`), the render stage's contact
  sheet with its columns labelled, the fit loss curve, the held-out view error, the fit's
  preview mesh against the cleaned source mesh (accuracy, completion, CR@1 cm;
  :func:`pipeline.evaluation.metrics.mesh_metrics`) beside a reference figure, its source and
  embeddings (or why none); the instances that were dropped, with their reasons.
* map: per object four turntable views of its mesh (the project's ray caster,
  :func:`online.raycast.render_mesh`), frames, keyframes, restarts, priors tried and
  accepted, faces, and in 3D the accepted prior, the mapped mesh and the ground truth; the
  time per frame (a plot, from ``report.json``'s ``timing.frame_seconds``).
* evaluation: every protocol's table (better direction marked, ``make demo``'s figures
  beside it: :mod:`pipeline.report.legends`), what the ground truth left out, and the heat-map
  sheet with its colour bar.
"""

from __future__ import annotations

import argparse
import html
import sys
from importlib import resources
from pathlib import Path
from string import Template

from online.atomic import read_json, write_text
from online.cliformat import add_out, plain
from online.errors import InputError
from online.library import Library, priorlib_version
from online.outfile import check_out_file
from pipeline.clipnotes import NO_EMBEDDINGS_FIX, short_reason
from pipeline.engine.dag import read_done
from pipeline.engine.workdir import WorkDir
from pipeline.evaluation.compare import (
    METRIC_COLUMNS,
    _cells,
    _check_doc,
    _count,
    compare,
    left_out_line,
    load_run,
    protocol_keys,
)
from pipeline.evaluation.metrics import mesh_metrics
from pipeline.report.cells import e as _e
from pipeline.report.cells import isnum as _isnum
from pipeline.report.cells import num
from pipeline.report.cells import table as _table
from pipeline.report.legends import FIT_REFERENCE, header, heat_bar, labelled_sheet, reference_rows
from pipeline.report.mapview import map_section
from pipeline.report.plots import bar_chart, file_data_uri, img, line_plot, png_data_uri
from pipeline.report.priors import prior_figures
from pipeline.report.viewer import DEFAULT_FACES, MAX_FACES, load_script, script_tag


def register(subparsers) -> None:
    """Add the ``report`` subcommand."""
    p = subparsers.add_parser(
        "report",
        help="one self-contained HTML page of libraries, maps, evaluations",
        description=plain(__doc__.split("\n\n")[0]),
    )
    p.add_argument(
        "paths",
        type=Path,
        nargs="+",
        metavar="PATH",
        help="library .h5, priorlib-map folder or priorlib evaluate folder",
    )
    add_out(p, "the HTML file to write")
    p.add_argument(
        "--workdir",
        type=Path,
        default=None,
        help="a library's work directory (default: LIB.h5.work when it exists)",
    )
    p.add_argument(
        "--size", type=int, default=160, metavar="PX", help="turntable image size in pixels"
    )
    p.add_argument(
        "--viewer-faces",
        type=int,
        default=DEFAULT_FACES,
        metavar="N",
        help=f"faces per mesh in the 3D views, at most {MAX_FACES}; 0: no 3D views "
        f"(default: {DEFAULT_FACES})",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace OUT even when it is not a report priorlib wrote (never an input)",
    )
    p.set_defaults(func=run)


def kind_of(path: Path) -> str:
    """``library``, ``map`` or ``eval`` (InputError naming ``path`` for anything else)."""
    if path.is_file():
        with open(path, "rb") as f:
            if f.read(8) == b"\x89HDF\r\n\x1a\n":
                return "library"
        raise InputError(path, "not a library file (no HDF5 signature)")
    if (path / "report.json").is_file():
        return "map"
    if (path / "metrics.json").is_file():
        return "eval"
    if not path.exists():
        raise InputError(path, "no such file or folder")
    raise InputError(
        path,
        "neither a library .h5, a priorlib-map folder (report.json) nor a "
        "priorlib evaluate folder (metrics.json)",
    )


def run(args: argparse.Namespace) -> int:

    if args.out.suffix.lower() not in (".html", ".htm"):
        raise InputError(args.out, "the report is HTML: -o must end in .html")
    if args.out.is_dir():
        raise InputError(args.out, "is a folder: -o names the HTML file")
    if not 32 <= args.size <= 2048:
        raise InputError(None, f"--size must be in 32..2048, got {args.size}")
    if not 0 <= args.viewer_faces <= MAX_FACES:
        raise InputError(None, f"--viewer-faces must be in 0..{MAX_FACES}, got {args.viewer_faces}")
    # replace only a page priorlib wrote (online.outfile), never an input
    out = check_out_file(args.out, "report", inputs=[*args.paths, args.workdir], force=args.force)
    kinds = [(p, kind_of(p)) for p in args.paths]
    page = build_page(kinds, workdir=args.workdir, size=args.size, faces=args.viewer_faces)
    write_text(out, page)
    print(
        f"{args.out}: {', '.join(f'{k} {p}' for p, k in kinds)} ({len(page.encode()) / 1e6:.1f} MB)"
    )
    return 0


def build_page(
    kinds: list[tuple[Path, str]],
    workdir: Path | None = None,
    size: int = 160,
    faces: int = DEFAULT_FACES,
) -> str:
    """The whole HTML document of :func:`run`; ``faces``: per mesh in the 3D views (0: none).
    Without the model-viewer script the page has no 3D views and says so (and stderr)."""
    body, runs = [], []
    script, why = load_script() if faces > 0 else (None, "")
    if faces > 0 and script is None:
        print(f"priorlib report: {why}", file=sys.stderr)
        body.append(f'<p class="note">{_e(why)}</p>')
        faces = 0
    for path, kind in kinds:
        if kind == "library":
            body.append(library_section(path, workdir, size, faces))
        elif kind == "map":
            body.append(map_section(path, size, faces))
            if (path / "eval" / "metrics.json").is_file():
                body.append(eval_section(path / "eval"))
                runs.append(path)
        else:
            body.append(eval_section(path))
            runs.append(path)
    if len(runs) >= 2:  # the summary first, the runs' own sections below
        body.insert(0, compare_section(runs))
    if script is not None and any("<model-viewer" in b for b in body):
        body.insert(0, script_tag(script))
    names = [p.parent.name if p.name == "eval" else p.name for p, _ in kinds]
    title = "priorlib report: " + ", ".join(names)
    template = Template(
        resources.files("pipeline.report").joinpath("templates/report.html").read_text()
    )
    return template.substitute(
        title=html.escape(title), body="\n".join(body), version=html.escape(_version())
    )


def _version() -> str:

    return priorlib_version()


def _read_json(path: Path) -> dict | None:

    return read_json(path, what=path.name) if path.is_file() else None


# --- library -----------------------------------------------------------------------------------


def library_section(
    path: Path, workdir: Path | None = None, size: int = 160, faces: int = 0
) -> str:
    """The section of a library file: a header, one card per object, the dropped instances."""

    work = workdir or WorkDir.for_library(path).root
    has_work = WorkDir(work).is_built()
    with Library(path) as lib:
        a = lib.attrs
        emb = (
            f"{_e(a.get('clip_model'))} ({_e(a.get('clip_pretrained'))}), dim "
            f"{_e(a.get('embedding_dim'))}"
            if lib.has_embeddings
            else f"none ({_e(short_reason(a.get('no_embeddings_reason')))}): "
            f"{_e(NO_EMBEDDINGS_FIX)}"
        )
        out = [
            f'<section class="library"><h2>Library {_e(path)}</h2>',
            f"<p>{len(lib.ids)} objects, {path.stat().st_size / 1e6:.1f} MB, schema "
            f"{_e(a.get('schema_version'))}, built by priorlib {_e(a.get('priorlib_version'))}."
            f"</p><p>Embeddings: {emb}</p>",
        ]
        if not has_work:
            out.append(
                f'<p class="note">No work directory at {_e(work)}: the contact sheets, '
                "fit loss curves and mesh metrics live there (pass --workdir).</p>"
            )
        for oid in lib.ids:
            out.append(_object_card(lib, oid, work if has_work else None, size, faces))
    if has_work:
        out.append(_dropped(work))
    out.append("</section>")
    return "\n".join(out)


def _object_card(lib, oid: str, work: Path | None, size: int = 160, faces: int = 0) -> str:
    r = lib.info(oid)
    dims = " × ".join(num(v) for v in r.size)
    rows = [
        ["class", _e(r.class_name)],
        ["instance", _e(r.instance_id)],
        ["size (m)", dims],
        ["views", str(int(r.n_views))],
        [
            "model",
            f"{num(r.model_params / 1e3, '.0f')}k parameters, "
            f"{num(r.model_bytes / 1024, '.0f')} KiB",
        ],
        ["source", f"{_e(r.source)} <small>sha256 {_e(r.source_mesh_sha256[:12])}</small>"],
    ]
    figs = [
        f"<figure>{img(png_data_uri(lib.thumbnail(oid)), f'{oid} thumbnail', 'thumb')}"
        "<figcaption>thumbnail</figcaption></figure>"
    ]
    prior_row, prior_summary = prior_figures(lib, oid, work, size, faces)
    rows.append(["prior mesh", prior_summary])
    if work is not None:
        wd = WorkDir(work)
        fit = _read_json(WorkDir(work).stage(oid, "fit") / "fit_report.json")
        if fit is not None:
            figs.append(_loss_plot(fit))
            h = fit.get("heldout") or {}
            if h:
                rows.append(
                    [
                        "held-out views",
                        f"depth MAE {num(h.get('depth_mae_cm'))} cm (median "
                        f"{num(h.get('depth_median_cm'))}), colour MAE "
                        f"{num(h.get('color_mae'), '.3f')}, mask accuracy "
                        f"{_pct(h.get('mask_acc'))} % over views "
                        f"{_e(h.get('views'))}",
                    ]
                )
        else:
            rows.append(["fit", "no fit_report.json"])
        rows.append(["mesh vs source", _mesh_vs_source(wd, oid)])
        embed = _read_json(wd.stage(oid, "embed") / "embed.json")
        if embed is not None and not embed.get("embeddings"):
            why = embed.get("reason") or "no reason recorded"
            same = why == lib.attrs.get("no_embeddings_reason")
            rows.append(
                [
                    "embeddings",
                    "none (the library's reason above)"
                    if same
                    else "none: " + _e(short_reason(why)),
                ]
            )
        elif embed is not None:
            rows.append(["embeddings", f"{_e(embed.get('clip_model'))}"])
        sheet = wd.stage(oid, "render") / "contact_sheet.png"
        if sheet.is_file():
            lab = labelled_sheet(sheet, int(r.n_views))
            uri = file_data_uri(sheet) if lab is None else png_data_uri(lab)
            what = "colour | depth | mask per view" + ("" if lab is None else ", labelled")
            figs.append(
                f"<figure>{img(uri, f'{oid} contact sheet', 'sheet')}"
                f"<figcaption>render contact sheet ({what})</figcaption></figure>"
            )
    return (
        f'<div class="card" id="{_e(oid)}"><h3>{_e(oid)}</h3>'
        f'{_table(["", ""], rows, "kv")}{prior_row}<div class="figs">{"".join(figs)}</div></div>'
    )


def _pct(v) -> str:
    """A fraction as a percentage with one decimal; anything else escaped."""
    return num(100 * v, ".1f") if _isnum(v) else _e(v)


def _loss_plot(fit: dict) -> str:
    curve = fit.get("loss_curve") or []
    curve = [c for c in curve if isinstance(c, dict) and _isnum(c.get("step"))]
    if not curve:
        return '<p class="note">no loss curve recorded</p>'
    series = {}
    for k in ("total", "color", "depth", "mask"):
        pts = [(c["step"], c[k]) for c in curve if _isnum(c.get(k))]
        if pts:
            series[k] = ([x for x, _ in pts], [y for _, y in pts])
    svg = line_plot(series, "step", "loss", log_y=True)
    return f"<figure>{svg}<figcaption>fit loss ({_e(fit.get('steps'))} steps)</figcaption></figure>"


def _mesh_vs_source(wd: WorkDir, oid: str, n_points: int = 5000) -> str:
    """The fit's preview mesh against the cleaned mesh, as one table cell."""
    import trimesh

    pred, src = wd.stage(oid, "fit") / "mesh.ply", wd.stage(oid, "clean") / "mesh.ply"
    if not src.is_file():
        return '<span class="bad">no cleaned source mesh in the work directory</span>'
    if not pred.is_file():
        done = read_done(wd.stage(oid, "fit")) or {}
        if done.get("summary", {}).get("preview_faces") == 0:  # the fit found no surface
            return (
                '<span class="bad">the fit\'s preview mesh is empty: no surface at the '
                "preview grid</span>"
            )
        return "no preview mesh (fit.preview_mesh is off)"
    p = trimesh.load(pred, force="mesh", process=False)
    g = trimesh.load(src, force="mesh", process=False)
    if len(p.faces) == 0:
        return '<span class="bad">the preview mesh is empty</span>'
    m = mesh_metrics(p, g, n_points=n_points)
    return (
        f"accuracy {m['accuracy_cm']:.2f} cm, completion {m['completion_cm']:.2f} cm, "
        f"CR@1cm {m['cr_1cm']:.1f} % (preview mesh vs cleaned source, {n_points} points)"
        f'<br><small class="ref">{_e(FIT_REFERENCE)}</small>'
    )


def _dropped(work: Path) -> str:
    doc = _read_json(WorkDir(work).clean_report)
    if doc is None:
        return '<p class="note">no clean report in the work directory</p>'
    rows = [
        [_e(r["id"]), _e(r["class_name"]), _e(r["stage"]), _e(r["reason"])]
        for r in doc["instances"]
        if r["kept"] is False
    ]
    if not rows:
        return "<h3>Dropped instances</h3><p>none</p>"
    return f"<h3>Dropped instances ({len(rows)} of {_e(doc.get('n_instances'))})</h3>" + _table(
        ["id", "class", "stage", "reason"], rows
    )


# --- evaluation and comparison -----------------------------------------------------------------


def eval_section(path: Path) -> str:
    """The section of a ``priorlib evaluate`` output: every protocol's table, the heat maps."""

    doc = _read_json(path / "metrics.json")
    _check_doc(path / "metrics.json", doc)
    protos = protocol_keys(doc)
    out = [
        f'<section class="eval"><h2>Evaluation {_e(path)}</h2>',
        f"<p>{_e(doc.get('map_path'))} against {_e(doc['scene_path'])}: "
        f"{_e(', '.join(protos))}.</p>",
    ]
    for proto in protos:
        res = doc[proto]
        rows = [
            [_e(k)] + [f"{m[key]:.2f}" for _, key in METRIC_COLUMNS]
            for k, m in res["objects"].items()
        ]
        if res.get("mean"):
            rows.append(
                ["<b>mean</b>"]
                + [f"<b>{num(res['mean'].get(key))}</b>" for _, key in METRIC_COLUMNS]
            )
        out.append(f"<h3>{_e(proto)}: {len(res['objects'])} objects</h3>")
        out.append(
            _table(
                ["object"] + header(METRIC_COLUMNS), rows + reference_rows(proto, METRIC_COLUMNS)
            )
            if rows
            else '<p class="bad">no object scored</p>'
        )
        if res.get("missing"):
            out.append(
                f'<p class="bad">not reconstructed: {_e(", ".join(map(str, res["missing"])))}</p>'
            )
        left = res.get("left_out") or {}
        if isinstance(left, dict) and left:
            out.append(
                "<p>left out of the ground truth: "
                + "; ".join(f"{_e(k)} ({_e(v)})" for k, v in left.items())
                + "</p>"
            )
    if any(reference_rows(p, METRIC_COLUMNS) for p in protos):
        out.append(
            '<p class="note">↓ lower is better, ↑ higher; the "make demo" rows are the means of '
            "the demo's maps on this release (the README's figures): a reference, not a target "
            "for other scenes.</p>"
        )
    sheet = path / "sheet.png"
    if sheet.is_file():
        out.append(
            f"<figure>{img(file_data_uri(sheet), 'heat-map sheet', 'wide')}<figcaption>"
            f"{_e(protos[0])}: ground truth | reconstruction | accuracy | completion "
            f"heat maps</figcaption>{heat_bar(path)}</figure>"
        )
    out.append("</section>")
    return "\n".join(out)


def compare_section(runs: list[Path]) -> str:
    """``priorlib compare`` of the runs: per shared protocol the table and a bar chart."""

    docs = [load_run(p) for p in runs]
    table = compare(docs)
    out = ['<section class="compare"><h2>Comparison</h2>']
    if not table:
        out.append('<p class="bad">the runs share no evaluated protocol</p>')
    for proto, t in table.items():
        rows = [  # counts as integers (a mean over seeds with one decimal)
            [_e(r["run"])] + _cells(r) + [_count(r["n_objects"]), _count(r["missing"])]
            for r in t["rows"]
        ]
        out.append(f"<h3>{_e(proto)}: means over {len(t['common'])} common objects</h3>")
        out.append(_table(["run"] + header(METRIC_COLUMNS) + ["objects", "missing"], rows))
        if t.get("left_out"):
            out.append(f"<p>{_e(left_out_line(t['left_out']))}</p>")
        cm = [(c, k) for c, k in METRIC_COLUMNS if k.endswith("_cm")]
        svg = bar_chart(
            [c for c, _ in cm],
            {r["run"]: [r[k] for _, k in cm] for r in t["rows"]},
            "cm (lower is better)",
        )
        out.append(
            f"<figure>{svg}<figcaption>{_e(proto)}: accuracy and completion</figcaption></figure>"
        )
    out.append("</section>")
    return "\n".join(out)
