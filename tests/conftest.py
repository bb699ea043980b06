"""Shared fixtures: generated Replica-format scenes, the CLI in a subprocess, real sample meshes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def replica_scene(tmp_path):
    """A small Replica-format scene with traps; returns (path, truth)."""
    from pipeline.scenes.synthetic import SceneSpec, write_scene

    path = tmp_path / "scene"
    truth = write_scene(path, SceneSpec(n_objects=4, resolution=10, seed=1))
    return path, truth


@pytest.fixture
def sample_meshes() -> Path:
    """pymeshlab's bundled real meshes (bunny, airplane, cow ...)."""
    import pymeshlab

    return Path(pymeshlab.__file__).parent / "tests" / "sample_meshes"


def run_cli(*args, check: bool | None = None, timeout: float = 600, env: dict | None = None):
    """Run ``priorlib ARGS`` in a fresh interpreter; returns CompletedProcess (text)."""
    e = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
    proc = subprocess.run(
        [sys.executable, "-m", "pipeline", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=e,
        cwd=ROOT,
    )
    if check is True and proc.returncode != 0:
        raise AssertionError(f"priorlib {args} failed ({proc.returncode}):\n{proc.stderr}")
    return proc


@pytest.fixture
def cli():
    return run_cli
