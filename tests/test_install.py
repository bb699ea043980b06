"""What docs/install.md promises: a wheel built from this checkout installs into a fresh venv
and its ``priorlib`` / ``priorlib-map`` run from there (the package data too), with no checkout
on the path. Nothing is on PyPI, so this is the install a user has.

The fresh venv gets the wheel only (``--no-deps``); the dependencies it would download (torch
alone is GBs) are taken from the test's own environment through a ``.pth`` line, which adds
that folder to ``sys.path`` without running its ``.pth`` files, so the editable install of
``make setup`` stays out of it."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


def _sources(dest: Path) -> Path:
    """The checkout's files (tracked and untracked but not ignored) copied to ``dest``, links
    kept as links: a build there leaves no build/ or egg-info in the checkout."""
    names = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard", "-z"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split("\0")
    for name in filter(None, names):
        src, dst = ROOT / name, dest / name
        if not src.exists() and not src.is_symlink():
            continue  # deleted, not yet committed
        dst.parent.mkdir(parents=True, exist_ok=True)
        if src.is_symlink():
            dst.symlink_to(os.readlink(src))
        else:
            shutil.copy2(src, dst)
    return dest


def _run(cmd, **kw) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900, **kw)


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(venv bin folder, the wheel) of a wheel built from this checkout, installed fresh."""
    tmp = tmp_path_factory.mktemp("install")
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout: the files to build from are unknown")
    src = _sources(tmp / "src")
    # the build backend of this environment (pyproject's setuptools): no download needed
    build = _run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q"]
        + [str(src), "-w", str(tmp / "dist")],
        cwd=tmp,
    )
    assert build.returncode == 0, build.stdout + build.stderr
    (wheel,) = (tmp / "dist").glob("priorlib-*.whl")
    env_dir = tmp / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    site = _run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"])
    Path(site.stdout.strip(), "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    inst = _run(
        [sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "-q"]
        + [str(wheel)],
        cwd=tmp,
    )
    assert inst.returncode == 0, inst.stdout + inst.stderr
    return env_dir / "bin", wheel


def test_wheel_holds_the_package_data(installed):
    _, wheel = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    for need in (
        "pipeline/cli.py",
        "online/mapping/cli.py",
        "pipeline/workflows/demo.yaml",
        "pipeline/workflows/paper.yaml",
    ):
        assert need in names, f"{need} not in {wheel.name}"
    assert any(n.startswith("pipeline/report/templates/") for n in names)
    assert not any(n.startswith(("tests/", "benchmarks/", "assets/")) for n in names)


def test_installed_commands_run_from_the_wheel(installed, tmp_path):
    bindir, _ = installed
    for cmd, usage in (("priorlib", "usage: priorlib"), ("priorlib-map", "usage: priorlib-map")):
        p = _run([str(bindir / cmd), "--help"], cwd=tmp_path)
        assert p.returncode == 0, p.stderr
        assert usage in p.stdout
    # the code is the wheel's, not the checkout's or the editable install's
    where = _run(
        [str(bindir / "python"), "-c", "import pipeline, online; print(pipeline.__file__)"],
        cwd=tmp_path,
    )
    assert where.returncode == 0, where.stderr
    assert str(bindir.parent) in where.stdout and str(ROOT) not in where.stdout


def test_installed_workflow_by_name(installed, tmp_path):
    """``--workflow demo`` resolves inside the installed package (no repository around)."""
    bindir, _ = installed
    code = (
        "from pipeline.engine.workflow import load_workflow, resolve_workflow; "
        "load_workflow('demo'); print(resolve_workflow('demo'))"
    )
    p = _run([str(bindir / "python"), "-c", code], cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().startswith(str(bindir.parent)), p.stdout
