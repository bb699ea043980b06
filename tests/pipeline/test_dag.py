"""The DAG runner: content-addressed reruns, crash safety, the lock, the Dask executor."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pipeline.engine.dag import read_done
from pipeline.scenes.synthetic import SceneSpec, write_scene
from tests.conftest import ROOT


def _last_run(wd):
    return json.loads((Path(wd) / "last_run.json").read_text())


def _ran(wd):
    return sorted(
        (e["object"], e["stage"]) for e in _last_run(wd)["events"] if e["action"] == "ran"
    )


def _folder_source(tmp_path, n=3):
    import trimesh

    src = tmp_path / "meshes"
    src.mkdir()
    for i in range(n):
        m = trimesh.creation.icosphere(2, radius=0.1 + 0.05 * i)
        m.export(src / f"thing{i}.ply")
    return src


def test_rerun_does_nothing_then_touching_one_mesh_redoes_only_it(tmp_path, cli):
    src = _folder_source(tmp_path)
    wd = tmp_path / "wd"
    assert cli("clean", src, "-o", wd, "--quiet").returncode == 0
    assert _ran(wd) == [("thing0", "clean"), ("thing1", "clean"), ("thing2", "clean")]
    before = {
        i: (wd / "objects" / f"thing{i}" / "clean" / "done.json").read_text() for i in range(3)
    }
    assert cli("clean", src, "-o", wd, "--quiet").returncode == 0
    assert _ran(wd) == []
    os.utime(src / "thing0.ply")  # a touch alone changes no content: still nothing to do
    assert cli("clean", src, "-o", wd, "--quiet").returncode == 0
    assert _ran(wd) == []
    import trimesh

    m = trimesh.load(src / "thing1.ply", process=False)
    m.vertices = m.vertices * 1.1
    m.export(src / "thing1.ply")
    assert cli("clean", src, "-o", wd, "--quiet").returncode == 0
    assert _ran(wd) == [("thing1", "clean")]
    for i in (0, 2):
        assert (wd / "objects" / f"thing{i}" / "clean" / "done.json").read_text() == before[i]


def test_config_change_redoes_the_stage_for_every_object(tmp_path, cli):
    src = _folder_source(tmp_path)
    wd = tmp_path / "wd"
    assert cli("clean", src, "-o", wd, "--quiet").returncode == 0
    wf = tmp_path / "wf.yaml"
    wf.write_text("clean:\n  outlier_distance: 0.07\n")
    assert cli("clean", src, "-o", wd, "--quiet", "--workflow", wf).returncode == 0
    assert len(_ran(wd)) == 3
    doc = json.loads(cli("status", wd, "--json").stdout)
    assert all(o["stages"]["clean"]["state"] == "done" for o in doc["objects"])


def test_changed_scene_object_redoes_only_that_object(tmp_path, cli):
    scene = tmp_path / "scene"
    truth = write_scene(scene, SceneSpec(n_objects=3, resolution=8, seed=2))
    wd = tmp_path / "wd"
    assert cli("clean", scene, "-o", wd, "--quiet").returncode == 0
    from pipeline.sources.plyio import read_ply, write_replica_ply

    d = read_ply(scene / "habitat" / "mesh_semantic.ply")
    v = np.stack([d.vertex[k] for k in "xyz"], 1)
    c = np.stack([d.vertex[k] for k in ("red", "green", "blue")], 1)
    target = list(truth["objects"])[1]
    idx = np.unique(d.face_array[d.face_props["object_id"] == target])
    v[idx] += [0.0, 0.0, 0.01]  # move one object up by 1 cm
    write_replica_ply(
        scene / "habitat" / "mesh_semantic.ply", v, c, d.face_array, d.face_props["object_id"]
    )
    assert cli("clean", scene, "-o", wd, "--quiet").returncode == 0
    assert _ran(wd) == [(f"obj_{target:04d}", "clean")]


def _slow_scene(tmp_path, n=24):
    scene = tmp_path / "big"
    write_scene(scene, SceneSpec(n_objects=n, resolution=60, seed=3, traps=False))
    return scene


def _start(args):
    return subprocess.Popen(
        [sys.executable, "-m", "pipeline", *map(str, args)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def _done_count(wd):
    return len(list((Path(wd) / "objects").glob("*/clean/done.json")))


@pytest.mark.slow
def test_kill_9_mid_build_then_rerun_loses_nothing(tmp_path, cli):
    scene = _slow_scene(tmp_path)
    wd = tmp_path / "wd"
    p = _start(["clean", scene, "-o", wd, "--workers", "1", "--quiet"])
    t0 = time.time()
    while _done_count(wd) < 3 and time.time() - t0 < 120:
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    done_before = {
        d.parent.parent.name: d.read_text() for d in (wd / "objects").glob("*/clean/done.json")
    }
    assert 3 <= len(done_before) < 24, "the build must be killed mid-way"
    r = cli("clean", scene, "-o", wd, "--quiet", "--workers", "1")
    assert r.returncode == 0, r.stderr
    ev = _last_run(wd)["events"]
    cached = {e["object"] for e in ev if e["action"] == "cached"}
    assert set(done_before) <= cached  # finished objects were not redone
    assert _done_count(wd) == 24
    for oid, txt in done_before.items():
        assert (wd / "objects" / oid / "clean" / "done.json").read_text() == txt
    assert not list(wd.rglob(".tmp-*"))


@pytest.mark.slow
def test_second_concurrent_build_is_refused(tmp_path, cli):
    scene = _slow_scene(tmp_path)
    wd = tmp_path / "wd"
    p = _start(["clean", scene, "-o", wd, "--workers", "1", "--quiet"])
    try:
        t0 = time.time()
        while _done_count(wd) < 1 and time.time() - t0 < 120:
            time.sleep(0.05)
        r = cli("clean", scene, "-o", wd, "--quiet")
        assert p.poll() is None, "first build ended too early for the test"
        assert r.returncode == 3
        assert "another priorlib build is running" in r.stderr and str(p.pid) in r.stderr
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()


@pytest.mark.slow
def test_dask_local_cluster_gives_identical_outputs(tmp_path, cli):
    scene = tmp_path / "scene"
    write_scene(scene, SceneSpec(n_objects=3, resolution=8, seed=4))
    a, b = tmp_path / "local", tmp_path / "dask"
    assert cli("clean", scene, "-o", a, "--quiet").returncode == 0
    r = cli("clean", scene, "-o", b, "--quiet", "--executor", "dask", "--workers", "2")
    assert r.returncode == 0, r.stderr
    assert _last_run(b)["executor"] == "dask" and len(_ran(b)) == 3
    for d in sorted((a / "objects").glob("*/clean")):
        ra, rb = read_done(d), read_done(b / "objects" / d.parent.name / "clean")
        assert ra["digest"] == rb["digest"] and ra["key"] == rb["key"]
