"""kill -9 during a ``--workers 2`` build: of the driver alone, and of one worker (the
out-of-memory killer's way). Nothing of the build may outlive its driver, nothing is lost, and
the rerun resumes to the same library a fresh build makes.

Small on purpose: a 2-object scene and a workflow of few views, pixels and steps.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from pipeline.scenes.synthetic import SceneSpec, write_scene
from tests.conftest import ROOT, run_cli

pytestmark = pytest.mark.slow

WORKFLOW = """name: tiny
render: {backend: raycast, views: 6, resolution: 64}
embed: {clip_model: ViT-B-32, download: false, optional: true}
fit: {steps: 20, rays: 512}
"""


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """(scene, workflow, the library of a fresh uninterrupted --workers 2 build)."""
    root = tmp_path_factory.mktemp("kill")
    scene = root / "scene"
    write_scene(scene, SceneSpec(n_objects=2, resolution=8, seed=3, traps=False))
    wf = root / "tiny.yaml"
    wf.write_text(WORKFLOW)
    fresh = root / "fresh" / "lib.h5"
    r = run_cli("build", scene, "-o", fresh, "--workflow", wf, "--workers", "2", "--quiet")
    assert r.returncode == 0, r.stderr
    return scene, wf, fresh


def _tagged(tag: str) -> dict[int, str]:
    """Live processes (not zombies) whose environment carries ``tag``: pid -> command line."""
    found = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            if tag.encode() not in (d / "environ").read_bytes():
                continue
            if (d / "stat").read_text().rsplit(")", 1)[1].split()[0] == "Z":
                continue
            found[int(d.name)] = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
    return found


def _start_build(scene, wf, lib, tag):
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "PRIORLIB_TEST_TAG": tag}
    cmd = [
        sys.executable,
        "-m",
        "pipeline",
        "build",
        str(scene),
        "-o",
        str(lib),
        "--workflow",
        str(wf),
        "--workers",
        "2",
        "--quiet",
    ]
    return subprocess.Popen(
        cmd,
        cwd=ROOT,
        env=env,
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_stage_in_flight(workdir: Path, p, stages=("render", "fit")) -> dict[int, str]:
    """Block until a worker has a stage in flight; returns {worker pid: object id}."""
    t0 = time.time()
    while time.time() - t0 < 400:
        assert p.poll() is None, p.communicate()
        busy = {}
        for d in (workdir / "objects").glob("*/.tmp-*"):
            stage, pid = d.name[len(".tmp-") :].split(".")[:2]
            if stage in stages and pid.isdigit():
                busy[int(pid)] = d.parent.name
        if busy:
            return busy
        time.sleep(0.2)
    raise AssertionError("no stage started in time")


def _library(path: Path) -> dict:
    """Every dataset's values and every attribute of a library, by HDF5 path."""
    import h5py

    out = {}
    with h5py.File(path, "r") as f:
        out["/"] = {k: str(v) for k, v in f.attrs.items()}

        def visit(name, obj):
            out[name + "@attrs"] = {k: str(v) for k, v in obj.attrs.items()}
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()]

        f.visititems(visit)
    return out


def _assert_same_library(a: Path, b: Path) -> None:
    la, lb = _library(a), _library(b)
    assert sorted(la) == sorted(lb)
    for k in la:
        if isinstance(la[k], np.ndarray):
            np.testing.assert_array_equal(la[k], lb[k], err_msg=k)
        else:
            assert la[k] == lb[k], k


def _kill_session(p) -> None:
    try:
        os.killpg(p.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def test_kill_9_of_the_driver_alone_takes_its_workers_and_the_rerun_resumes(tmp_path, setup):
    """Today the workers went on unlocked after the driver died, then hung forever."""
    scene, wf, fresh = setup
    lib = tmp_path / "lib.h5"
    wd = tmp_path / "lib.h5.work"
    tag = uuid.uuid4().hex
    p = _start_build(scene, wf, lib, tag)
    try:
        _wait_for_stage_in_flight(wd, p)
        workers = {pid for pid, cmd in _tagged(tag).items() if pid != p.pid}
        assert workers, "the build runs on worker processes"
        os.kill(p.pid, signal.SIGKILL)  # the driver alone
        p.wait(30)
        deadline = time.time() + 10
        while _tagged(tag) and time.time() < deadline:
            time.sleep(0.2)
        assert _tagged(tag) == {}, "processes of the build outlived its driver by 10 s"
    finally:
        _kill_session(p)
    assert not lib.exists()
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    ).stdout.strip()
    leftover = tmp_path / f".tmp-lib.h5.{dead}.0123abcd.h5"  # a killed index's temp file
    leftover.write_bytes(b"partial")
    r = run_cli("build", scene, "-o", lib, "--workflow", wf, "--workers", "2", "--quiet")
    assert r.returncode == 0, r.stderr
    assert not leftover.exists()
    actions = {e["action"] for e in json.loads((wd / "last_run.json").read_text())["events"]}
    assert "ran" in actions
    _assert_same_library(lib, fresh)


def test_a_worker_killed_by_sigkill_fails_its_object_in_one_line_and_the_rerun_resumes(
    tmp_path, setup
):
    """Today: a BrokenProcessPool traceback, no last_run.json."""
    scene, wf, fresh = setup
    lib = tmp_path / "lib.h5"
    wd = tmp_path / "lib.h5.work"
    tag = uuid.uuid4().hex
    p = _start_build(scene, wf, lib, tag)
    try:
        busy = _wait_for_stage_in_flight(wd, p)
        victim, obj = sorted(busy.items())[0]
        os.kill(victim, signal.SIGKILL)  # as the OOM killer does
        out, err = p.communicate(timeout=600)
    finally:
        _kill_session(p)
    assert p.returncode == 1, err
    assert "Traceback" not in err and "BrokenProcessPool" not in err, err
    lines = [ln for ln in err.splitlines() if ln.startswith("priorlib: error:")]
    assert len(lines) == 1 and len(err.strip().splitlines()) == 1, err
    assert obj in lines[0] and f"pid {victim}" in lines[0] and "SIGKILL" in lines[0], err
    doc = json.loads((wd / "last_run.json").read_text())
    failed = [e for e in doc["events"] if e["action"] == "failed"]
    assert [e["object"] for e in failed] == [obj]
    others = {e["object"] for e in doc["events"]} - {obj}
    assert others, "the other object was built on a fresh pool"
    assert not lib.exists(), "no library from a build with a failed object"
    r = run_cli("build", scene, "-o", lib, "--workflow", wf, "--workers", "2", "--quiet")
    assert r.returncode == 0, r.stderr
    events = json.loads((wd / "last_run.json").read_text())["events"]
    assert {e["object"] for e in events if e["action"] == "ran"} == {obj}, "resumed, not redone"
    _assert_same_library(lib, fresh)
