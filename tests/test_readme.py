"""README.md as a newcomer uses it: every command in its code blocks is run here (the cheap
ones, on tiny data) or is a line of the Makefile's demo / test recipes (a `make TARGET` is a
target of the Makefile); its demo figures are docs/benchmarks.md's; it stays short; every
relative link in it and in docs/*.md reaches a file (and a heading, when it names one)."""

from __future__ import annotations

import importlib
import json
import re
import shlex
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MAX_LINES = 150
SHELL_BLOCKS = ("bash", "sh", "shell", "console")

TUM = "rgbd_dataset_freiburg3_long_office_household"
FR3 = (535.4, 539.2, 320.1, 247.6)  # TUM's fr3 colour camera, which the folder's name selects

# -- parsing ---------------------------------------------------------------------------------


def _joined(lines) -> list[str]:
    """Lines with backslash continuations joined."""
    out, cur = [], ""
    for line in lines:
        if line.rstrip().endswith("\\"):
            cur += line.rstrip()[:-1] + " "
            continue
        out.append(cur + line)
        cur = ""
    if cur:
        out.append(cur)
    return out


def _norm(cmd: str) -> str:
    return " ".join(shlex.split(cmd, comments=True))


def code_commands(markdown: str) -> list[str]:
    """The shell commands in a Markdown text's bash / sh / shell / console code blocks:
    continuations joined, comments and `$ ` prompts dropped, whitespace normalised."""
    out = []
    for lang, body in re.findall(r"^```(\w*)[^\n]*\n(.*?)^```", markdown, re.S | re.M):
        if lang not in SHELL_BLOCKS:
            continue
        for line in _joined(body.splitlines()):
            line = re.sub(r"^\s*\$ ", "", line)
            if _norm(line):
                out.append(_norm(line))
    return out


def makefile_recipes(makefile: str) -> dict[str, list[str]]:
    """Each rule's target → its recipe lines (continuations joined, `$(BIN)/` dropped,
    whitespace normalised)."""
    rules: dict[str, list[str]] = {}
    target = None
    for line in _joined(makefile.splitlines()):
        m = re.match(r"^([A-Za-z0-9_.$()/-]+)\s*:(?!=)", line)
        if m and not line.startswith("\t"):
            target = m.group(1)
            rules.setdefault(target, [])
        elif line.startswith("\t") and target is not None:
            rules[target].append(_norm(line.replace("$(BIN)/", "")))
        elif line.strip() and not line.startswith("#"):
            target = None
    return rules


def uncovered(commands, rules: dict[str, list[str]], ran) -> list[str]:
    """The commands neither run by this test (`ran`), nor a line of the demo / test recipes,
    nor `make` of the Makefile's targets."""
    recipes = {line for t in ("demo", "test") for line in rules.get(t, [])}
    out = []
    for cmd in commands:
        words = cmd.split()
        if words[0] == "make" and len(words) > 1 and all(w in rules for w in words[1:]):
            continue
        if cmd in recipes or cmd in ran:
            continue
        out.append(cmd)
    return out


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower().replace("`", ""))
    return text.replace(" ", "-")


def broken_links(path: Path) -> list[str]:
    """The relative links of a Markdown file (outside code) that reach no file, or no heading
    of the Markdown file they name."""
    text = re.sub(r"^```.*?^```", "", path.read_text(), flags=re.S | re.M)
    text = re.sub(r"`[^`\n]*`", "", text)
    bad = []
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):
            continue
        file, _, anchor = target.partition("#")
        dest = (path.parent / file) if file else path
        if not dest.is_file():
            bad.append(f"{path.name}: {target} (no such file)")
        elif anchor and dest.suffix == ".md":
            heads = re.findall(
                r"^#+\s+(.*)$",
                re.sub(r"^```.*?^```", "", dest.read_text(), flags=re.S | re.M),
                re.M,
            )
            if anchor not in {_slug(h) for h in heads}:
                bad.append(f"{path.name}: {target} (no such heading)")
    return bad


def demo_rows(markdown: str) -> dict[str, tuple[str, ...]]:
    """The demo table's rows: the `demo_out/` folder → (accuracy, completion, CR@1cm)."""
    rows = {}
    for line in markdown.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        names = [c for c in cells if re.fullmatch(r"`map\w*`", c)]
        if len(cells) == 5 and names:
            rows[names[0]] = tuple(cells[2:])
    return rows


# -- running README's commands ---------------------------------------------------------------


def _entry_point(program: str):
    """pyproject.toml's [project.scripts] entry for ``program`` (read by hand: no tomllib on
    Python 3.10)."""
    text = (ROOT / "pyproject.toml").read_text()
    section = re.search(r"^\[project\.scripts\]\n(.*?)(?=^\[)", text, re.S | re.M).group(1)
    scripts = dict(re.findall(r'^([\w-]+)\s*=\s*"([^"]+)"', section, re.M))
    module, func = scripts[program].split(":")
    return getattr(importlib.import_module(module), func)


def run_command(cmd: str) -> int:
    """Run a `priorlib` / `priorlib-map` command line in this process, as its entry point."""
    program, *args = shlex.split(cmd, comments=True)
    try:
        rc = _entry_point(program)(args)
    except SystemExit as e:
        rc = e.code
    return int(rc or 0)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A TUM RGB-D folder under README's name (pymeshlab's bunny and cow ray cast at 640×480
    by TUM's fr3 camera, 8 frames, ground-truth poses) and `masks/` beside it."""
    from online.camera import K_from_intrinsics, look_at
    from online.raycast.meshes import scene_frames
    from tests.online.mapping.scenes import _meshes
    from tests.online.sequences.writers import write_tum

    where = tmp_path_factory.mktemp("own")
    K = K_from_intrinsics(*FR3)
    poses = []
    for i in range(8):
        a = np.pi * i / 8
        eye = 0.55 * np.array([np.cos(a) * 0.87, np.sin(a) * 0.87, 0.5])
        poses.append(look_at(eye, np.zeros(3)))
    frames = scene_frames(_meshes(), K, np.stack(poses), 640, 480)
    root = write_tum(where / TUM, frames)
    (root / "masks").rename(where / "masks")
    return where


def _help(cmd, capsys, _where):
    assert run_command(cmd) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage:") and "--help" in out


def _map(cmd, capsys, where):
    """The run maps both objects where they stand (the bunny at x = +12 cm, the cow at −12 cm)
    from the TUM folder's own poses."""
    import trimesh

    assert run_command(cmd) == 0
    words = shlex.split(cmd)
    out = where / words[words.index("-o") + 1]
    report = json.loads((out / "report.json").read_text())
    assert report["poses"]["layout"] == "tum" and report["poses"]["source"] == "recording"
    meshes = {p.stem: trimesh.load(p, force="mesh") for p in sorted((out / "meshes").iterdir())}
    assert sorted(meshes) == ["obj_0001", "obj_0002"]
    for name, x in (("obj_0001", 0.12), ("obj_0002", -0.12)):
        assert len(meshes[name].vertices) > 200, name
        assert abs(meshes[name].bounds.mean(0)[0] - x) < 0.03, (name, meshes[name].bounds)


RUN = {
    "priorlib --help": _help,
    "priorlib-map --help": _help,
    f"priorlib-map {TUM} -o tsdf/ --masks masks/ --method tsdf": _map,
    f"priorlib-map {TUM} -o map/ --masks masks/": _map,
}
"""The README commands this test runs, each with its check."""

# -- tests ------------------------------------------------------------------------------------


def test_every_readme_command_is_run_here_or_by_the_makefile():
    commands = code_commands(README.read_text())
    assert commands, "README.md has no shell code blocks"
    rules = makefile_recipes((ROOT / "Makefile").read_text())
    assert rules.get("demo") and rules.get("test"), "the Makefile has no demo / test recipe"
    missing = uncovered(commands, rules, set(RUN))
    assert not missing, (
        "README commands neither run by tests/test_readme.py nor in the Makefile's demo / test recipes: "
        + "; ".join(missing)
    )
    stale = set(RUN) - set(commands)
    assert not stale, f"tests/test_readme.py runs commands README.md no longer has: {stale}"


def test_the_checks_catch_an_uncovered_command_and_a_broken_link(tmp_path):
    text = "```bash\nmake demo\npriorlib frobnicate x  # new\npriorlib-map a \\\n  -o b\n```\n"
    assert code_commands(text) == ["make demo", "priorlib frobnicate x", "priorlib-map a -o b"]
    rules = makefile_recipes("demo: setup\n\t$(BIN)/priorlib-map a \\\n\t\t-o b\nsetup:\n")
    assert rules == {"demo": ["priorlib-map a -o b"], "setup": []}
    assert uncovered(code_commands(text), rules, set()) == ["priorlib frobnicate x"]
    assert uncovered(["make demo lint"], rules, set()) == ["make demo lint"]
    (tmp_path / "a.md").write_text(
        "# A (`x.py`)\n[ok](b.md#b-title) [gone](c.md) [no](b.md#nope)\n"
    )
    (tmp_path / "b.md").write_text("## B: title\n[top](a.md#a-xpy) `[code](d.md)`\n")
    assert broken_links(tmp_path / "a.md") == [
        "a.md: c.md (no such file)",
        "a.md: b.md#nope (no such heading)",
    ]
    assert broken_links(tmp_path / "b.md") == []


def test_readme_is_short():
    n = len(README.read_text().splitlines())
    assert n <= MAX_LINES, f"README.md has {n} lines, more than {MAX_LINES}: move detail to docs/"


def test_every_relative_link_resolves():
    bad = [b for p in [README, *sorted((ROOT / "docs").glob("*.md"))] for b in broken_links(p)]
    assert not bad, "\n".join(bad)


def test_readme_demo_figures_are_the_benchmarks_page():
    ours = demo_rows(README.read_text())
    theirs = demo_rows((ROOT / "docs" / "benchmarks.md").read_text())
    make = (ROOT / "Makefile").read_text().replace("\\\n", " ")
    maps = {f"`{m}`" for m in re.findall(r"priorlib evaluate demo_out/(map\w*)", make)}
    assert set(ours) == maps and ours == theirs


@pytest.mark.parametrize("cmd", [c for c in RUN if "--help" in c])
def test_readme_help_commands(cmd, capsys, tmp_path):
    RUN[cmd](cmd, capsys, tmp_path)


@pytest.mark.parametrize(
    "cmd",
    [
        pytest.param(c, marks=[pytest.mark.slow] if "tsdf" not in c else [])
        for c in RUN
        if "--help" not in c
    ],
)
def test_readme_own_recording_commands(cmd, capsys, recording, monkeypatch):
    """README's "Map your own recording", on a tiny TUM folder of its name (the neural map
    takes ~30 s on 2 shared cores: slow)."""
    monkeypatch.chdir(recording)
    RUN[cmd](cmd, capsys, recording)
