"""Audit (issue 27, part B): non-finite / out-of-range settings and hostile dataset shapes on
every command that takes them — ``priorlib build``, ``status``, ``inspect``, ``report``,
``mesh`` and ``priorlib-map`` (``--config``, ``--library``): exit 2, one line on stderr naming
the file, nothing written. (A fit that diverges despite in-range settings fails its object
with exit 1: ``tests/pipeline/test_reuse_verified.py``.) Real files throughout: workflows,
libraries written by the index stage and edited with h5py, a vMAP-layout sequence."""

from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import ROOT
from tests.reliability.builds import ENV, FAST, mesh_folder, workflow

h5py = pytest.importorskip("h5py")

BAD_SETTINGS = [  # (workflow text, words of the message)
    (FAST.replace("rays: 128", "rays: 128, lr_grid: .nan"), "lr_grid"),
    (FAST.replace("rays: 128", "rays: 128, lr_mlp: .inf"), "lr_mlp"),
    (FAST.replace("rays: 128", "rays: 128, lr_grid: 1.0e+4"), "lr_grid must be in"),
    (FAST.replace("rays: 128", "rays: 128, lr_grid: 1.0e4"), "expected a number"),
    (FAST.replace("rays: 128", "rays: 128, w_mask: -.inf"), "w_mask"),
    (FAST.replace("resolution: 40", "resolution: 40, fov_deg: .nan"), "fov_deg"),
]


def _one_line(res, *words):
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    for w in words:
        assert w in lines[0], lines[0]


def _map(*args):
    return subprocess.run(
        [sys.executable, "-m", "online.mapping.cli", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    from pipeline.stages.index import IndexConfig, IndexStage
    from tests.libhelpers import make_objects

    root = tmp_path_factory.mktemp("audit")
    entries = make_objects(root, names={"cow", "bone"}, n_views=4, res=48)
    path = root / "library.h5"
    IndexStage().run(entries, IndexConfig(), path, {})
    return path


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    from online.sequences import write_vmap_replica
    from online.sequences.frame import Frame

    out = tmp_path_factory.mktemp("seq") / "seq"
    K = np.array([[10.0, 0, 7.5], [0, 10.0, 5.5], [0, 0, 1]])
    frame = Frame(np.zeros((12, 16, 3)), np.ones((12, 16)), np.ones((12, 16), int), K, np.eye(4))
    write_vmap_replica(out, [frame])
    return out


@pytest.mark.parametrize("text, words", BAD_SETTINGS)
def test_build_refuses_bad_settings_before_any_work(tmp_path, cli, text, words):
    src, wf = mesh_folder(tmp_path, n=1), workflow(tmp_path, text)
    res = cli("build", src, "-o", tmp_path / "lib.h5", "--workflow", wf, "--quiet", env=ENV)
    assert res.returncode == 2
    _one_line(res, str(wf), words)
    assert not (tmp_path / "lib.h5").exists() and not (tmp_path / "lib.h5.work").exists()


def test_status_and_a_stage_refuse_a_work_directory_with_bad_settings(tmp_path, cli):
    src, wf = mesh_folder(tmp_path, n=1), workflow(tmp_path)
    work = tmp_path / "work"
    cli("clean", src, "-o", work, "--workflow", wf, "--quiet", check=True, env=ENV)
    saved = work / "workflow.yaml"
    saved.write_text(saved.read_text().replace("lr_grid: 0.005", "lr_grid: .nan"))
    before = sorted(p.name for p in work.rglob("*"))
    for args in (("status", work), ("render", work, "--quiet")):
        res = cli(*args, env=ENV)
        assert res.returncode == 2, args
        _one_line(res, str(saved), "lr_grid")
    assert sorted(p.name for p in work.rglob("*")) == before


def test_priorlib_map_refuses_non_finite_mapper_settings(tmp_path, sequence):
    cfg = tmp_path / "mapper.yaml"
    cfg.write_text("box_growth: .nan\n")
    res = _map(sequence, "-o", tmp_path / "map", "--config", cfg, "--quiet")
    assert res.returncode == 2 and not (tmp_path / "map").exists()
    _one_line(res, str(cfg), "box_growth")


HOSTILE = [  # (dataset, claimed shape, dtype, words)
    ("objects/obj_0000/views/K", (2**28, 3, 3), "f8", "views/K claims shape"),
    ("objects/obj_0000/thumbnail", (200000, 200000, 3), "u1", "thumbnail claims shape"),
    ("objects/obj_0000/box", (2**28, 3), "f8", "box has shape"),
    ("index/embeddings", (2, 2**20, 32), "f2", "/index/"),
    ("index/object_ids", (2**30,), None, "/index/object_ids"),
]


def _hostile(library, tmp_path, name, shape, dtype):
    p = tmp_path / "hostile.h5"
    shutil.copy(library, p)
    with h5py.File(p, "r+") as f:
        del f[name]
        f.create_dataset(
            name,
            shape=shape,
            dtype=dtype or h5py.string_dtype(),
            chunks=(1,) * len(shape),
            compression="gzip",
        )
    return p


@pytest.mark.parametrize("name, shape, dtype, words", HOSTILE)
def test_every_library_command_refuses_hostile_shapes(
    library, sequence, tmp_path, cli, name, shape, dtype, words
):
    p = _hostile(library, tmp_path, name, shape, dtype)
    runs = {
        "inspect": lambda: cli("inspect", p, "--json"),
        "report": lambda: cli("report", p, "-o", tmp_path / "r.html"),
        "mesh": lambda: cli(
            "mesh", p, "--object", "obj_0000", "-o", tmp_path / "m.ply", "--grid", "8"
        ),
        "map": lambda: _map(sequence, "-o", tmp_path / "map", "--library", p, "--oracle-priors"),
    }
    for cmd, run in runs.items():
        if cmd == "mesh" and not name.startswith("objects/obj_0000/box"):
            continue  # mesh reads only the model (and its box): other datasets are not its input
        if cmd in ("map", "inspect") and "thumbnail" in name:
            continue  # only the report shows thumbnails
        res = run()
        assert res.returncode == 2, (cmd, res.stderr)
        _one_line(res, str(p), words)
    assert not any((tmp_path / n).exists() for n in ("r.html", "m.ply", "map"))
