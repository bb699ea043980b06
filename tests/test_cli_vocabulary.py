"""One CLI vocabulary (docs/cli.md): every parser of every [project.scripts] entry point walked,
each option with help, no reStructuredText in --help, defaults shown, one spelling per concept,
metavars from one list; old spellings still work, hidden, with one deprecation line."""

from __future__ import annotations

import argparse
import importlib
import re

import pytest

from tests.conftest import ROOT, run_cli

METAVARS = {
    # paths, one name per kind
    "OUT",  # what the command writes
    "SRC",  # what the pipeline ingests
    "WORKDIR",
    "SOURCE",  # a work directory or a library file
    "LIB",  # a library file (.h5)
    "SCENE",
    "SEQUENCE",
    "MAP",  # a priorlib-map output folder
    "RUN",
    "PATH",
    "DIR",
    "FILE",
    "YAML",
    "ONNX",
    "WORKFLOW",
    # values
    "N",  # a count
    "K",  # every k-th
    "PX",  # pixels
    "M",  # metres
    "S",  # seconds
    "DEG",
    "ID",
    "NAME",
    "TAG",
    "TOPIC",
    "UNITS",
    "ADDRESS",
    "DEVICE",
    "KEY=VALUE",
    "COMMAND",
    *("FX", "FY", "CX", "CY", "START", "SPAN"),
    *("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
}

# concept -> (the dests that carry it, its one visible spelling)
CONCEPTS = {
    "output path": ({"out", "out_opt", "library", "workdir"}, ["-o", "--out"]),
    "these objects": ({"objects", "object_id"}, ["--object"]),
    "hash-grid implementation": ({"fit_backend"}, ["--fit-backend"]),
    "renderer": ({"render_backend"}, ["--render-backend"]),
    "the first N frames": ({"max_frames"}, ["--max-frames"]),
    "torch device": ({"device"}, ["--device"]),
}
INPUT_FLAGS = {"--workdir", "--library"}  # inputs named by a flag (not -o): their own spelling
RETIRED = {"--backend", "--only", "--output", "--objects"}
"""Spellings no visible option may have (old aliases stay, hidden)."""


def _entry_points() -> dict[str, argparse.ArgumentParser]:
    """Every [project.scripts] command's parser (``module:main`` → ``module.build_parser``)."""
    text = (ROOT / "pyproject.toml").read_text()  # no tomllib on Python 3.10
    section = text.split("[project.scripts]", 1)[1].split("\n[", 1)[0]
    scripts = dict(re.findall(r'^([\w-]+) = "([\w.:]+)"', section, re.M))
    assert {"priorlib", "priorlib-map"} <= set(scripts), section
    out = {}
    for name, target in scripts.items():
        mod = importlib.import_module(target.split(":")[0])
        out[name] = mod.build_parser()
    return out


def _walk(p: argparse.ArgumentParser, name: str):
    yield name, p
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sub, sp in a.choices.items():
                if sub == "map" and name == "priorlib":
                    continue  # priorlib map is priorlib-map (walked as its own entry point)
                yield from _walk(sp, f"{name} {sub}")


PARSERS = [pair for n, p in _entry_points().items() for pair in _walk(p, n)]


def _options(p):
    """Visible actions of ``p`` but --help/--version and subcommand lists."""
    skip = (argparse._HelpAction, argparse._VersionAction, argparse._SubParsersAction)
    return [a for a in p._actions if not isinstance(a, skip) and a.help != argparse.SUPPRESS]


def test_the_walk_sees_every_command():
    names = {n for n, _ in PARSERS}
    assert {"priorlib-map", "priorlib build", "priorlib mesh", "priorlib evaluate"} <= names
    assert {"priorlib make-scene", "priorlib import-niceslam", "priorlib status"} <= names
    assert len(names) >= 20


@pytest.mark.parametrize("name,p", PARSERS, ids=[n for n, _ in PARSERS])
def test_every_option_has_help_and_no_rst(name, p):
    bare = [a.option_strings or a.dest for a in _options(p) if not (a.help or "").strip()]
    assert not bare, f"{name}: options without help: {bare}"
    text = p.format_help()
    assert "``" not in text and ":mod:" not in text and ":func:" not in text, text


@pytest.mark.parametrize("name,p", PARSERS, ids=[n for n, _ in PARSERS])
def test_defaults_are_shown(name, p):
    """An option with a default value (not None / False) says it in its help line."""
    fmt = p._get_formatter()
    for a in _options(p):
        if not a.option_strings or a.default in (None, False, [], ""):
            continue
        line = fmt._get_help_string(a)
        assert "default" in line, f"{name} {a.option_strings[-1]}: {line!r}"
    for a in _options(p):  # a None default that stands for something says what
        if a.dest == "device":
            assert "default:" in a.help, f"{name} --device: {a.help!r}"


def _metavars(p, a) -> list[str]:
    if a.nargs == 0:
        return []
    fmt = p._get_formatter()
    default = a.dest.upper() if a.option_strings else a.dest
    shown = fmt._metavar_formatter(a, default)(a.nargs if isinstance(a.nargs, int) else 1)
    return [m for m in shown if not m.startswith("{")]  # {a,b,c}: the choices themselves


@pytest.mark.parametrize("name,p", PARSERS, ids=[n for n, _ in PARSERS])
def test_metavars_come_from_one_vocabulary(name, p):
    odd = {
        f"{(a.option_strings or [a.dest])[-1]} {m}"
        for a in _options(p)
        for m in _metavars(p, a)
        if m not in METAVARS
    }
    assert not odd, f"{name}: metavars outside the vocabulary (docs/cli.md): {sorted(odd)}"


@pytest.mark.parametrize("name,p", PARSERS, ids=[n for n, _ in PARSERS])
def test_one_spelling_per_concept(name, p):
    for a in _options(p):
        assert not set(a.option_strings) & RETIRED, f"{name}: {a.option_strings} is retired"
        if not a.option_strings or set(a.option_strings) & INPUT_FLAGS:
            continue
        for concept, (dests, flags) in CONCEPTS.items():
            if a.dest in dests:
                assert a.option_strings == flags, f"{name} {a.option_strings}: {concept} is {flags}"
        if "-o" in a.option_strings or a.metavar == "OUT":
            assert a.option_strings == ["-o", "--out"] and a.metavar == "OUT", (name, a)
    frames = [a for a in _options(p) if "--frames" in a.option_strings]
    # --frames is the number of frames make-sequence writes; reading fewer is --max-frames
    assert not frames or name == "priorlib make-sequence", name


def test_every_output_is_dash_o_out():
    """Each command that writes a file or folder names it -o OUT (metavar OUT)."""
    writers = {n for n, p in PARSERS if any("-o" in a.option_strings for a in _options(p))}
    want = {"priorlib build", "priorlib clean", "priorlib index", "priorlib make-scene"}
    want |= {"priorlib make-sequence", "priorlib mesh", "priorlib export-clip", "priorlib merge"}
    want |= {"priorlib evaluate", "priorlib compare", "priorlib report", "priorlib-map"}
    want |= {"priorlib import-niceslam"}
    assert want <= writers, want - writers


def _usage_and_help(name):
    p = dict(PARSERS)[name]
    return p.format_usage() + p.format_help()


def test_old_spellings_are_hidden():
    for name, old in [
        ("priorlib mesh", "--backend"),
        ("priorlib mesh", "--output"),
        ("priorlib build", "--backend"),
        ("priorlib evaluate", "--only"),
        ("priorlib-map", "--frames"),
        ("priorlib make-scene", "--objects"),
    ]:
        assert not re.search(re.escape(old) + r"(?![\w-])", _usage_and_help(name)), (name, old)


def test_an_old_spelling_still_works_and_warns_once(tmp_path):
    """make-scene --objects / --resolution (now --num-objects / --quads) write the same scene,
    with one deprecation line each naming the new flag."""
    old = run_cli("make-scene", "-o", tmp_path / "a", "--objects", 1, "--resolution", 4)
    new = run_cli("make-scene", "-o", tmp_path / "b", "--num-objects", 1, "--quads", 4)
    assert old.returncode == 0 and new.returncode == 0, old.stderr + new.stderr
    assert old.stdout == new.stdout  # the same scene's truth
    lines = [ln for ln in old.stderr.splitlines() if "deprecated" in ln]
    assert lines == [
        "priorlib make-scene: warning: --objects is deprecated, use --num-objects",
        "priorlib make-scene: warning: --resolution is deprecated, use --quads",
    ], old.stderr
    assert "deprecated" not in new.stderr
    a = (tmp_path / "a" / "habitat" / "mesh_semantic.ply").read_bytes()
    assert a == (tmp_path / "b" / "habitat" / "mesh_semantic.ply").read_bytes()


def test_old_aliases_parse_to_the_new_dest(capsys):
    from online.mapping.cli import build_parser as map_parser
    from pipeline.cli import build_parser

    p = build_parser()
    a = p.parse_args(["evaluate", "m", "--scene", "s", "--only", "3", "obj_0004"])
    assert a.objects == [3, 4]
    a = p.parse_args(["mesh", "lib.h5", "--object", "7", "--output", "m.glb", "--backend", "cpu"])
    assert (a.object_id, a.out.name, a.fit_backend) == ("obj_0007", "m.glb", "cpu")
    a = p.parse_args(["render", "w", "--backend", "raycast"])
    assert a.render_backend == "raycast"
    assert map_parser().parse_args(["seq", "-o", "o", "--frames", "5"]).max_frames == 5
    err = capsys.readouterr().err.splitlines()
    assert err == [
        "priorlib evaluate: warning: --only is deprecated, use --object",
        "priorlib mesh: warning: --output is deprecated, use --out",
        "priorlib mesh: warning: --backend is deprecated, use --fit-backend",
        "priorlib render: warning: --backend is deprecated, use --render-backend",
        "priorlib-map: warning: --frames is deprecated, use --max-frames",
    ]


def test_status_on_a_library_file_names_its_work_directory(tmp_path):
    lib = tmp_path / "lib.h5"
    lib.write_bytes(b"not read")
    r = run_cli("status", lib)
    assert r.returncode == 2
    assert f"{lib}.work" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    (tmp_path / "lib.h5.work" / "ingest").mkdir(parents=True)  # a work directory beside it
    (tmp_path / "lib.h5.work" / "ingest" / "manifest.json").write_text("{}")
    r = run_cli("status", lib)
    assert r.returncode == 2 and f"use {lib}.work" in r.stderr, r.stderr


def test_priorlib_map_takes_the_fit_stage_s_spellings():
    """--fit-backend and --device mean in priorlib-map what they mean in priorlib fit."""
    from online.mapping.cli import build_parser as map_parser
    from online.mapping.cli import run_config

    args = ["seq", "-o", "o", "--fit-backend", "torch", "--device", "cpu", "--max-frames", "3"]
    cfg = run_config(map_parser().parse_args(args))
    assert (cfg.mapper.fit.backend, cfg.mapper.fit.device, cfg.frames) == ("torch", "cpu", 3)
    with pytest.raises(ValueError, match="--fit-backend is for --method neural"):
        run_config(map_parser().parse_args([*args[:3], "--method", "tsdf", "--fit-backend", "cpu"]))


def test_mesh_takes_the_old_positional_object_with_a_warning(tmp_path, capsys):
    from pipeline.cli import main

    out = str(tmp_path / "m.ply")
    assert main(["mesh", str(tmp_path / "none.h5"), "4", "-o", out]) == 2
    err = capsys.readouterr().err.splitlines()
    assert (
        err[0] == "priorlib mesh: warning: SOURCE OBJECT is deprecated, use SOURCE --object OBJECT"
    )
    assert len(err) == 2 and "none.h5" in err[1], err
    assert main(["mesh", str(tmp_path / "none.h5"), "-o", out]) == 2
    assert "--object ID" in capsys.readouterr().err
    assert main(["mesh", str(tmp_path / "none.h5"), "4", "--object", "4", "-o", out]) == 2
    assert "once" in capsys.readouterr().err and not (tmp_path / "m.ply").exists()
