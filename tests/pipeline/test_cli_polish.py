"""What a new user meets first: --version, defaults in every --help, -o for outputs,
``priorlib map`` as ``priorlib-map``, one progress-bar style on stderr."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys

from tests.conftest import ROOT, run_cli


def _all_parsers():
    from online.mapping.cli import build_parser as map_parser
    from pipeline.cli import build_parser

    todo, out = [build_parser(), map_parser()], []
    while todo:
        p = todo.pop()
        out.append(p)
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                todo.extend(a.choices.values())
    return out


def test_version_on_both_commands():
    from online.cliformat import version

    r = run_cli("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"priorlib {version()}"
    m = subprocess.run(
        [sys.executable, "-m", "online.mapping.cli", "--version"],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert m.returncode == 0 and m.stdout.strip() == f"priorlib-map {version()}"


def test_every_option_with_a_default_shows_it():
    """Every option whose default is a value (not None / False) names it in its help."""
    missing = []
    for p in _all_parsers():
        text = p.format_help()
        for a in p._actions:
            if not a.option_strings or a.default in (None, False, argparse.SUPPRESS, [], ""):
                continue
            if isinstance(a, (argparse._HelpAction, argparse._VersionAction)):
                continue
            flag = a.option_strings[-1]
            # the help line(s) of this option under options:, up to the next option
            opts = text[text.index("options:") :]
            first = re.escape(a.option_strings[0])  # an option's help starts with its first form
            m = re.search(r"\n  " + first + r"(?![\w-])[^\n]*(?:\n {6,}[^\n]*)*", opts)
            if m is None or "default" not in m.group(0):
                missing.append(f"{p.prog} {flag}")
    assert not missing, missing


def test_priorlib_map_is_priorlib_map():
    r = run_cli("map", "--help")
    assert r.returncode == 0 and r.stdout.startswith("usage: priorlib map ")
    m = subprocess.run(
        [sys.executable, "-m", "online.mapping.cli", "--help"],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    # the same options, word for word, after the program name
    assert r.stdout.replace("priorlib map", "priorlib-map").split() == m.stdout.split()
    r = run_cli("map", "/nonexistent-seq", "-o", "/tmp/never-written-map")
    assert r.returncode == 2 and r.stderr.startswith("priorlib map: ")


def test_make_scene_takes_o_and_the_old_positional_with_a_warning(tmp_path):
    r = run_cli("make-scene", "-o", tmp_path / "a", "--num-objects", 2, "--quads", 6)
    assert r.returncode == 0 and (tmp_path / "a" / "habitat" / "mesh_semantic.ply").is_file()
    assert "deprecated" not in r.stderr
    r = run_cli("make-scene", tmp_path / "b", "--num-objects", 2, "--quads", 6)
    assert r.returncode == 0 and (tmp_path / "b" / "habitat" / "mesh_semantic.ply").is_file()
    assert "deprecated, use make-scene -o OUT" in r.stderr
    r = run_cli("make-scene", tmp_path / "c", "-o", tmp_path / "d")
    assert r.returncode == 2 and not (tmp_path / "c").exists() and not (tmp_path / "d").exists()
    r = run_cli("make-scene")
    assert r.returncode == 2 and "-o OUT" in r.stderr


def test_one_progress_style_on_stderr(capsys):
    from online.progress import progress

    for _ in progress(range(4), desc="mapping", unit="frame"):
        pass
    cap = capsys.readouterr()
    assert cap.out == ""  # stdout stays for results
    last = cap.err.strip().split("\r")[-1]
    # the count, then the time elapsed < the time left
    assert re.match(r"mapping: 100%\|.*\| 4/4 frame \[\d\d:\d\d<\d\d:\d\d, ", last), last
