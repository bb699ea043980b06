"""The adversarial audit, round two (issue 27, part A), as a test: foreign files in output
places, hostile names, YAML alias bombs, HTML injection, over-large sizes and a damaged
report.json, on every command that takes the input (``priorlib build``, ``index``, ``merge``,
``mesh``, ``report``, ``evaluate``, ``compare``, ``inspect``, ``status``, ``priorlib-map``).

Every case runs the real command line (``pipeline.cli.main`` / ``online.mapping.cli.main``, in
this process, on real files: an h5py library built by the index stage, trimesh meshes, a
vMAP-layout sequence) and asserts exit 2, one line on stderr naming the file, and that nothing
was written or replaced (every file under the test's folder byte-identical, no new path).
"""

from __future__ import annotations

import hashlib
import json
import re
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import trimesh

from online.gltf import export_mesh
from online.mapping.cli import main as map_main
from pipeline.cli import main as cli_main

LONG = "x" * 250
BOMB = "execution:\n  cluster_options:\n    a0: &a0 [x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"    a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]\n" for i in range(1, 9)
)
"""About 440 bytes, 9^9 values once expanded (the audit's bomb)."""


def snapshot(root: Path) -> dict:
    """Every path under ``root`` → the sha256 of its bytes (None for a folder)."""
    return {
        str(p.relative_to(root)): None if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
    }


def _occupied_model(entry) -> None:
    """Replace the entry's unfitted model by one whose box is occupied (a surface to mesh:
    its box), with the same views; its stage record follows."""
    from online.model.config import ModelConfig
    from online.model.field import ObjectModel
    from online.model.store import load_state, save_model
    from tests.libhelpers import stage_record

    path = entry.dirs["fit"] / "model.safetensors"
    _, meta = load_state(path)
    model = ObjectModel(ModelConfig(occ_bias_init=3.0), np.zeros(3) - 0.2, np.zeros(3) + 0.2)
    save_model(path, model, {"views": meta["views"]})
    entry.records["fit"] = stage_record(entry.dirs["fit"])


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A library (the index stage on one real mesh's renders), a mesh folder source, a map
    folder with its evaluation, a ground-truth folder, a tiny sequence, users' files."""
    from online.sequences import write_vmap_replica
    from online.sequences.frame import Frame
    from pipeline.stages.index import IndexConfig, IndexStage
    from tests.libhelpers import load_mesh, make_objects

    root = tmp_path_factory.mktemp("audit")
    work = root / "work"
    entries = make_objects(work, names={"cow"}, n_views=3, res=48)
    _occupied_model(entries[0])
    IndexStage().run(
        entries,
        IndexConfig(thumbnail_size=32),
        root / "lib.h5",
        {"workflow": {}},
    )
    cow = load_mesh("cow.obj", centre=(0.0, 0.0, 0.2))
    src = root / "src"
    src.mkdir()
    cow.export(src / "cow.ply")  # a user's source mesh (trimesh's, no priorlib mark)
    (work / "source.json").write_text(json.dumps({"source": str(src)}))
    gt = root / "gt"
    gt.mkdir()
    export_mesh(cow, gt / "obj_0000.ply")
    m = root / "map"
    (m / "meshes").mkdir(parents=True)
    export_mesh(cow, m / "meshes" / "obj_0000.ply")
    (m / "report.json").write_text(json.dumps({"method": "tsdf", "frames_used": 1}))
    metrics = {"accuracy_cm": 1.0, "completion_cm": 1.0, "cr_1cm": 90.0, "cr_5cm": 99.0}
    (m / "eval").mkdir()
    (m / "eval" / "metrics.json").write_text(
        json.dumps(
            {
                "map_path": str(m),
                "scene_path": str(gt),
                "whole": {"objects": {"obj_0000": metrics}, "missing": [], "mean": metrics},
            }
        )
    )
    K = np.array([[50.0, 0, 15.5], [0, 50.0, 11.5], [0, 0, 1]])
    z = np.ones((24, 32))
    write_vmap_replica(root / "seq", [Frame(np.zeros((24, 32, 3)), z, z.astype(int), K, np.eye(4))])
    users = root / "users"
    users.mkdir()
    with h5py.File(users / "mydata.h5", "w") as f:
        f["measurements"] = np.arange(10.0)
    (users / "notes.h5").write_text("my notes, not HDF5")
    (users / "page.html").write_text("<html><head><title>mine</title></head><body>hi</body></html>")
    (users / "README.md").write_text("# my readme\n")
    (users / "bomb.yaml").write_text(BOMB)
    (users / "huge.yaml").write_text("render:\n  resolution: 200000\n")
    (users / "mapbomb.yaml").write_text(BOMB.replace("execution:\n  cluster_options:", "x:"))
    (users / "rays.yaml").write_text("fit:\n  rays: 1000000000\n")
    mine = users / "results"
    mine.mkdir()
    (mine / "thesis.tex").write_text("x")
    return root


def refused(capsys, root: Path, argv, names, entry=cli_main, seconds: float = 20.0) -> str:
    """Run ``argv``; assert exit 2, one stderr line naming ``names``, within ``seconds``, and
    every file under ``root`` as it was. Returns the line."""
    before = snapshot(root)
    capsys.readouterr()
    t0 = time.perf_counter()
    rc = entry([str(a) for a in argv])
    took = time.perf_counter() - t0
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert rc == 2, (rc, err)
    assert len(err) == 1, err
    for n in [names] if isinstance(names, str) else names:
        assert str(n) in err[0], err
    assert took < seconds, f"{argv}: {took:.1f} s"
    assert snapshot(root) == before, f"{argv} wrote or replaced files"
    return err[0]


# ------------------------------------------------------------ foreign files in output places


def test_foreign_output_files_are_never_replaced(world, capsys):
    u = world / "users"
    for target in ("mydata.h5", "notes.h5"):
        line = refused(capsys, world, ["build", world / "src", "-o", u / target], target)
        assert "not a priorlib library" in line and "--force" in line
        refused(capsys, world, ["index", world / "work", "-o", u / target], target)
        refused(capsys, world, ["merge", world / "lib.h5", "-o", u / target], target)
    line = refused(
        capsys,
        world,
        ["mesh", world / "lib.h5", "--object", "0", "-o", world / "src" / "cow.ply"],
        "cow.ply",
    )
    assert "not a mesh written by priorlib" in line
    refused(capsys, world, ["report", world / "lib.h5", "-o", u / "page.html"], "page.html")
    refused(capsys, world, ["compare", world / "map", "-o", u / "README.md"], "README.md")
    refused(
        capsys,
        world,
        ["evaluate", world / "map", "--scene", world / "gt", "-o", u / "results"],
        "results",
    )
    refused(capsys, world, [world / "seq", "-o", u / "results", "--quiet"], "results", map_main)


def test_own_outputs_are_replaced_and_force_overrules_but_never_for_an_input(
    world, tmp_path, capsys
):
    lib, own = world / "lib.h5", tmp_path / "cow.glb"
    for out in (own, tmp_path / "cow.ply"):
        assert cli_main(["mesh", str(lib), "--object", "0", "-o", str(out), "--grid", "16"]) == 0
        assert (
            cli_main(["mesh", str(lib), "--object", "0", "-o", str(out), "--grid", "16"]) == 0
        )  # its own
    user = tmp_path / "user.ply"
    trimesh.creation.box().export(user)
    assert (
        cli_main(["mesh", str(lib), "--object", "0", "-o", str(user), "--grid", "16", "--force"])
        == 0
    )
    assert (
        cli_main(["mesh", str(lib), "--object", "0", "-o", str(user), "--grid", "16"]) == 0
    )  # now ours
    page = tmp_path / "r.html"
    assert cli_main(["report", str(world / "map"), "-o", str(page)]) == 0
    assert cli_main(["report", str(world / "map"), "-o", str(page)]) == 0
    # the input itself, even with --force (a library named .glb / .html)
    odd = tmp_path / "lib.glb"
    odd.write_bytes(lib.read_bytes())
    line = refused(
        capsys, tmp_path, ["mesh", odd, "--object", "0", "-o", odd, "--force"], "lib.glb"
    )
    assert "is an input" in line
    odd = tmp_path / "lib.html"
    odd.write_bytes(lib.read_bytes())
    refused(capsys, tmp_path, ["report", odd, "-o", odd, "--force"], "lib.html")
    refused(capsys, tmp_path, ["merge", lib, odd, "-o", odd, "--force"], "lib.html")


# ------------------------------------------------------------ hostile names


def test_hostile_names(world, tmp_path, capsys):
    src = tmp_path / "src"
    src.mkdir()
    trimesh.creation.box().export(src / f"{LONG}.ply")
    line = refused(capsys, tmp_path, ["build", src, "-o", tmp_path / "lib.h5"], LONG)
    assert "at most 128" in line
    assert not (tmp_path / "lib.h5.work").exists()
    lib = world / "lib.h5"
    refused(capsys, world, ["mesh", lib, "--object", "0", "-o", world / f"{LONG}.ply"], "too long")
    refused(capsys, world, ["report", lib, "-o", world / f"{LONG}.html"], "too long")
    refused(capsys, world, ["compare", world / "map", "-o", world / f"{LONG}.md"], "too long")
    refused(capsys, world, ["build", world / "src", "-o", world / f"{LONG}.h5"], "too long")
    refused(
        capsys,
        world,
        ["evaluate", world / "map", "--scene", world / "gt", "-o", world / LONG],
        "too long",
    )
    refused(capsys, world, [world / "seq", "-o", world / LONG, "--quiet"], "too long", map_main)


# ------------------------------------------------------------ YAML bombs


def test_yaml_alias_bombs_exit_2_at_once(world, tmp_path, capsys):
    u = world / "users"
    assert len(BOMB) < 600
    line = refused(
        capsys,
        world,
        ["build", world / "src", "-o", world / "b.h5", "--workflow", u / "bomb.yaml"],
        "bomb.yaml",
        seconds=5,
    )
    assert "expands to more than" in line and not (world / "b.h5.work").exists()
    # a work directory's saved workflow (status, and a stage command) is read the same way
    wd = tmp_path / "wd"
    (wd / "ingest").mkdir(parents=True)
    (wd / "ingest" / "manifest.json").write_text(json.dumps({"objects": []}))
    (wd / "source.json").write_text(json.dumps({"source": str(world / "src")}))
    (wd / "workflow.yaml").write_text(BOMB)
    refused(capsys, tmp_path, ["status", wd], "workflow.yaml", seconds=5)
    refused(capsys, tmp_path, ["fit", wd], "workflow.yaml", seconds=5)
    refused(
        capsys,
        world,
        [world / "seq", "-o", world / "m", "--config", u / "mapbomb.yaml", "--quiet"],
        "mapbomb.yaml",
        map_main,
        seconds=5,
    )


# ------------------------------------------------------------ over-large sizes


def test_over_large_sizes_exit_2_before_any_work(world, capsys):
    u = world / "users"
    line = refused(
        capsys,
        world,
        ["build", world / "src", "-o", world / "b.h5", "--workflow", u / "huge.yaml"],
        "huge.yaml",
    )
    assert "render.resolution must be in 2..8192, got 200000" in line
    assert not (world / "b.h5.work").exists()
    refused(
        capsys,
        world,
        ["build", world / "src", "-o", world / "b.h5", "--workers", "1000000"],
        "workers",
    )
    refused(
        capsys,
        world,
        ["report", world / "map", "-o", world / "r.html", "--size", "100000"],
        "--size",
    )
    refused(
        capsys,
        world,
        ["mesh", world / "lib.h5", "--object", "0", "-o", world / "m.ply", "--grid", "100000"],
        "--grid",
    )
    refused(
        capsys,
        world,
        [world / "seq", "-o", world / "m", "--config", u / "rays.yaml", "--quiet"],
        ["rays.yaml", "fit.rays"],
        map_main,
    )


# ------------------------------------------------------------ damaged inputs, injection


@pytest.mark.parametrize(
    "damage, field",
    [
        ({"timing": {"map_seconds": "fast"}}, "timing.map_seconds"),
        ({"objects": [1, 2]}, "'objects'"),
        ({"objects": {"obj_0000": {"frames": 3}}}, "objects.obj_0000.frames"),
        ({"camera": {"K": "eye", "width": 3, "height": 2}}, "camera.K"),
        ({"sequence": 5}, "'sequence'"),
    ],
)
def test_a_damaged_report_json_is_exit_2_in_every_reader(world, tmp_path, capsys, damage, field):
    import shutil

    m = tmp_path / "map"
    shutil.copytree(world / "map", m)
    (m / "report.json").write_text(json.dumps({"method": "tsdf", **damage}))
    shutil.copytree(m / "eval", tmp_path / "ev")
    (tmp_path / "ev" / "metrics.json").write_text(
        (m / "eval" / "metrics.json").read_text().replace(str(world / "map"), str(m))
    )
    for argv in (
        ["report", m, "-o", tmp_path / "r.html"],
        ["evaluate", m, "--scene", world / "gt", "-o", tmp_path / "e"],
        ["compare", tmp_path / "ev", "-o", tmp_path / "c.md"],
    ):
        line = refused(capsys, tmp_path, argv, "report.json")
        assert field in line, line


def test_inputs_that_are_not_libraries(world, capsys):
    u = world / "users"
    for target in ("mydata.h5", "notes.h5"):
        refused(capsys, world, ["inspect", u / target], target)
        refused(capsys, world, ["report", u / target, "-o", world / "r.html"], target)
        refused(capsys, world, ["mesh", u / target, "--object", "0", "-o", world / "m.ply"], target)
    refused(capsys, world, ["status", u / "results"], "results")


X = "<script>alert(1)</script>"


def hostile(v):
    """``v`` with every string (mapping keys too) replaced by a script."""
    if isinstance(v, dict):
        return {f"{X}{i}": hostile(w) for i, w in enumerate(v.values())}
    if isinstance(v, list):
        return [hostile(w) for w in v]
    return X if isinstance(v, str) else v


def test_injection_every_string_of_every_input_the_report_reads(world, tmp_path):
    """The page of a library (root and object attributes, its work directory's fit, embed
    and clean reports), a map (report.json) and its evaluation (metrics.json), all their
    strings and keys scripts, in folders named with a script: no ``<script`` on the page."""
    import shutil

    m = tmp_path / "<script>alert(1)<"
    shutil.copytree(world / "map", m)
    rep = {
        "sequence": "s",
        "method": "neural",
        "timing": {"frame_seconds": [0.1, 0.2], "map_seconds": 1.0},
        "no_surface": {"obj_0001": "why"},
        "objects": {
            "obj_0000": {
                "frames": [1],
                "prior": [{"accepted": True, "match": "obj_0000"}],
                "mesh_error": "e",
            },
        },
        "background": {"frames": [], "mesh_error": "e"},
    }
    (m / "report.json").write_text(json.dumps(hostile(rep)))
    doc = json.loads((m / "eval" / "metrics.json").read_text())
    res = doc.pop("whole")
    res["left_out"] = {"obj_0009": "tiny"}
    res["missing"] = ["obj_0008"]
    res = {**hostile({k: v for k, v in res.items() if k not in ("objects", "mean")}), **res}
    res["objects"] = {X: res["objects"]["obj_0000"]}
    res["missing"], res["left_out"] = [X], {X: X}
    doc = {"map_path": X, "scene_path": X, X: res}
    (m / "eval" / "metrics.json").write_text(json.dumps(doc))
    ev = tmp_path / "ev<script>"
    shutil.copytree(m / "eval", ev)
    lib = tmp_path / "<script>lib.h5"
    shutil.copy(world / "lib.h5", lib)
    with h5py.File(lib, "a") as f:
        for k in ("clip_model", "clip_pretrained", "no_embeddings_reason", "priorlib_version"):
            f.attrs[k] = X
        for g in f["objects"].values():
            for k in ("class_name", "source", "source_mesh_sha256"):
                g.attrs[k] = X
    work = tmp_path / "work"
    shutil.copytree(world / "work", work)
    obj = work / "objects" / "obj_0000"
    fit = {"steps": X, "loss_curve": [{"step": 0, "total": 1.0}], "heldout": {"views": X}}
    (obj / "fit" / "fit_report.json").write_text(json.dumps(fit))
    (obj / "embed" / "embed.json").write_text(json.dumps({"embeddings": False, "reason": X}))
    (work / "reports").mkdir()
    inst = {"id": X, "class_name": X, "stage": X, "reason": X, "kept": False}
    (work / "reports" / "clean_report.json").write_text(
        json.dumps({"instances": [inst], "n_instances": X})
    )
    (work / "ingest").mkdir()
    (work / "ingest" / "manifest.json").write_text(json.dumps({"objects": []}))
    page = tmp_path / "r.html"
    argv = ["report", m, ev, lib, "--workdir", work, "-o", page]
    assert cli_main([str(a) for a in argv]) == 0
    text = page.read_text()
    # the one script the page may hold: the vendored model-viewer, by its id, once
    ours = re.findall(r'<script type="module" id="model-viewer-js">.*?</script>', text, re.S)
    assert len(ours) <= 1
    text = text.replace(ours[0], "") if ours else text
    assert "&lt;script&gt;" in text and "<script" not in text.lower()
    assert text.count("&lt;script&gt;alert(1)&lt;/script&gt;") > 20
