"""Human- and machine-readable reports: the clean report and ``priorlib status``."""

from __future__ import annotations

import json
from pathlib import Path

from online.atomic import read_cached_json, write_text
from online.configs import from_dict
from pipeline.engine import registry
from pipeline.engine.dag import expected_inputs, outputs_intact, read_done, stage_key
from pipeline.engine.manifest import read_manifest
from pipeline.engine.tasks import run_config
from pipeline.engine.workdir import WorkDir
from pipeline.engine.workflow import load_workflow


def write_clean_report(workdir: Path, objects, print_table: bool = True) -> dict:
    """``WORKDIR/reports/clean_report.json``: every instance, kept or dropped, and why — by
    ingest, or by the first stage of its source's chain (``clean`` for meshes, ``frames`` for a
    sequence, ``synth`` for a map's models: :func:`pipeline.engine.registry.chain_of`)."""
    rows = []
    for o in objects:
        row = {"id": o.info.id, "class_name": o.info.class_name, "instance_id": o.info.instance_id}
        first = registry.chain_of(o.info)[0]
        if not o.keep:
            row.update(kept=False, reason=o.reason, stage="ingest")
        else:
            rec = read_done(WorkDir(workdir).stage(o.info.id, first))
            if rec is None:
                row.update(kept=None, reason=f"{first} not run yet", stage=first)
            else:
                row.update(kept=rec["status"] == "ok", reason=rec.get("reason", ""), stage=first)
                if first == "clean":
                    s = rec.get("summary", {})
                    row.update(
                        n_vertices=s.get("n_vertices"),
                        outlier_faces_removed=s.get("outlier_faces_removed", 0),
                        bad_faces_removed=s.get("bad_faces_removed", 0),
                    )
        rows.append(row)
    doc = {
        "workdir": str(workdir),
        "n_instances": len(rows),
        "n_kept": sum(r["kept"] is True for r in rows),
        "instances": rows,
    }
    write_text(WorkDir(workdir).clean_report, json.dumps(doc, indent=1))
    if print_table:
        _print_clean(doc)
    return doc


def _print_clean(doc: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"instances: {doc['n_kept']} of {doc['n_instances']} kept")
    for c in ("id", "class", "kept", "by", "reason / removed"):
        t.add_column(c)
    for r in doc["instances"]:
        note = r["reason"]
        if r["kept"] and r["stage"] == "clean":
            note = f"{r.get('outlier_faces_removed', 0)} outlier + {r.get('bad_faces_removed', 0)} bad faces removed"
        kept = {True: "[green]kept", False: "[red]dropped", None: "[yellow]?"}[r["kept"]]
        t.add_row(r["id"], r["class_name"], kept, r["stage"], note)
    Console(stderr=True).print(t)


def object_status(workdir: Path, o, wf) -> dict:
    """One instance's state per stage: done / stale (why) / missing / dropped / blocked."""
    row = {
        "id": o.info.id,
        "class_name": o.info.class_name,
        "kept": o.keep,
        "reason": o.reason,
        "stages": {},
    }
    if not o.keep:
        return row
    for name in registry.chain_of(o.info):
        if row["kept"] is False:  # dropped by an earlier stage: later stages do not apply
            break
        stage = registry.stage(name)
        d = WorkDir(workdir).stage(o.info.id, name)
        rec = read_done(d)
        inputs = expected_inputs(workdir, o.info.id, stage, o.digest, registry.aliases_of(o.info))
        st = {"path": None}
        if rec is None:
            st["state"] = "missing" if inputs is not None else "blocked"
        else:
            cfg = run_config(name, wf) if name in wf.stages else from_dict(stage.config_cls, {})
            key = stage_key(stage, cfg, inputs) if inputs is not None else None
            if rec["status"] == "dropped":
                st["state"] = "dropped"
                row["kept"], row["reason"] = False, rec["reason"]
            elif key == rec["key"] and outputs_intact(d, rec):
                st["state"] = "done"
            elif key == rec["key"]:
                st["state"], st["why"] = "stale", "output files changed since the stage ran"
            else:
                st["state"] = "stale"
                st["why"] = _why_stale(rec, stage, cfg, inputs)
            if rec.get("main_output"):
                st["path"] = str(d / rec["main_output"])
            skipped = _skipped(rec, d)
            if skipped and st["state"] == "done":
                st["state"], st["why"], st["path"] = "skipped", skipped, None
        row["stages"][name] = st
    return row


def _skipped(rec: dict, d: Path) -> str:
    """Why a stage output that is "ok" holds no main output (the embed stage without CLIP
    weights and ``embed.optional``), or "" when it has one."""
    summary = rec.get("summary") or {}
    if rec.get("status") != "ok" or summary.get("embeddings", True) is not False:
        return ""

    from pipeline.clipnotes import short_reason

    meta = read_cached_json(d / "embed.json") or {}
    return short_reason(meta.get("reason") or summary.get("reason"))


def _why_stale(rec: dict, stage, cfg, inputs) -> str:

    if inputs is None:
        return "upstream output missing"
    if rec.get("version") != stage.version:
        return f"stage code changed (v{rec.get('version')} → v{stage.version})"
    changed = [k for k, v in inputs.items() if rec.get("inputs", {}).get(k) != v]
    if changed:
        return f"input changed ({', '.join(changed)})"
    return "config changed" if stage_key(stage, cfg, inputs) != rec["key"] else ""


def status(workdir: Path) -> dict:
    """The status document of a work directory (``priorlib status --json``)."""

    objects = read_manifest(workdir) or []
    wf_path = WorkDir(workdir).workflow
    wf = load_workflow(wf_path if wf_path.is_file() else None)
    rows = [object_status(workdir, o, wf) for o in objects]
    doc = {"workdir": str(workdir), "workflow": wf.name, "objects": rows}
    for name in registry.GLOBAL_STAGES:
        doc[name] = read_done(WorkDir(workdir).global_stage(name))
    return doc


def print_status(doc: dict) -> None:
    """``priorlib status`` as a table, one line per object when piped (a terminal wraps it to
    its width); a library built without CLIP weights is said once, below it."""
    import sys

    from rich.console import Console
    from rich.table import Table

    from pipeline.clipnotes import warn_no_embeddings

    used = {n for r in doc["objects"] for n in r["stages"]}  # a source kind's stages only
    names = [n for n in registry.PER_OBJECT_STAGES if n in used] or list(
        registry.SOURCE_CHAINS["mesh"]
    )
    t = Table(title=f"{doc['workdir']} ({doc['workflow']})")
    for c in ["id", "class", *names, "note"]:
        t.add_column(c)
    colors = {
        "done": "green",
        "stale": "yellow",
        "missing": "dim",
        "dropped": "red",
        "blocked": "dim",
        "skipped": "yellow",
    }
    skipped = ""
    for r in doc["objects"]:
        cells = []
        notes = [r["reason"]] if r["reason"] else []
        for n in names:
            st = r["stages"].get(n)
            if st is None:
                cells.append("-")
                continue
            label = "skipped (no weights)" if st["state"] == "skipped" else st["state"]
            cells.append(f"[{colors[st['state']]}]{label}")
            if st["state"] == "skipped":
                skipped = skipped or st.get("why") or "no CLIP weights"
            elif st.get("why"):
                notes.append(f"{n}: {st['why']}")
        t.add_row(r["id"], r["class_name"], *cells, "; ".join(notes))
    Console(width=None if sys.stdout.isatty() else 100_000).print(t)
    if skipped:
        warn_no_embeddings(doc["workdir"], skipped)
