"""The atomic folder swap under kill -9, leftovers swept by the next run, outputs that are
symbolic links written through to their targets."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from online.atomic import atomic_dir, check_out_dir, write_bytes
from online.errors import InputError
from tests.conftest import ROOT

# Runs atomic_dir (or a command) in a child that SIGKILLs itself when it renames something
# onto the output (the second rename of a two-rename swap) or first calls shutil.rmtree (after
# an exchange): in the middle of the swap, whichever way it is done.
_KILLER = """
import os, shutil, signal, sys
real = os.replace
def replace(a, b):
    if os.path.abspath(b) == os.path.abspath(sys.argv[1]):
        os.kill(os.getpid(), signal.SIGKILL)
    real(a, b)
def rmtree(*a, **k):
    os.kill(os.getpid(), signal.SIGKILL)
from online import atomic
atomic.USE_EXCHANGE = sys.argv[2] == "exchange"
os.replace, shutil.rmtree = replace, rmtree
if sys.argv[3] == "dir":
    with atomic.atomic_dir(sys.argv[1], "report.json") as tmp:
        (tmp / "report.json").write_text("new")
else:
    from pipeline.cli import main
    main(["make-scene", "-o", sys.argv[1], "--num-objects", "1", "--quads", "4", "--seed", "7"])
"""


def _killed(*args):
    p = subprocess.run(
        [sys.executable, "-c", _KILLER, *map(str, args)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == -signal.SIGKILL, p.stderr


def _tmp_beside(path: Path) -> list[str]:
    return sorted(p.name for p in path.parent.iterdir() if p.name.startswith(".tmp-"))


@pytest.mark.parametrize("mode", ["exchange", "fallback"])
def test_kill_9_in_the_swap_leaves_a_whole_output(tmp_path, mode):
    """Today the output went missing (the old one only in a hidden temp folder) and the
    temp folders were never swept."""
    out = tmp_path / "map"
    out.mkdir()
    (out / "report.json").write_text("old")
    _killed(out, mode, "dir")
    if mode == "exchange":  # one renameat2: the new output is in place at once
        assert (out / "report.json").read_text() == "new"
    assert _tmp_beside(out), "the killed swap left its temp folder"
    check_out_dir(out, "report.json")  # what the next run of the command does first
    assert _tmp_beside(out) == []
    want = "new" if mode == "exchange" else "old"  # fallback: the previous output put back
    assert (out / "report.json").read_text() == want


def test_next_run_of_the_command_sweeps_what_a_killed_run_left(tmp_path, cli):
    scene = tmp_path / "scene"
    assert cli("make-scene", "-o", scene, "--num-objects", "1", "--quads", "4").returncode == 0
    _killed(scene, "fallback", "cmd")
    assert not scene.exists() and len(_tmp_beside(scene)) == 2  # new + old set aside
    r = cli("make-scene", "-o", scene, "--num-objects", "1", "--quads", "4")
    assert r.returncode == 0, r.stderr
    assert (scene / "habitat" / "mesh_semantic.ply").is_file()
    assert _tmp_beside(scene) == []


def test_leftovers_of_a_live_process_are_left_alone(tmp_path):
    from online.atomic import recover_leftovers

    out = tmp_path / "map"
    live = tmp_path / f".tmp-map.{os.getppid()}.0123abcd"  # the pytest runner's parent: alive
    live.mkdir()
    dead_pid = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    ).stdout.strip()
    dead = tmp_path / f".tmp-map.{dead_pid}.89abcdef"
    dead.mkdir()
    other = tmp_path / f".tmp-mapping.{dead_pid}.89abcdef"  # another output's: not ours to sweep
    other.mkdir()
    assert recover_leftovers(out) == [f"removed {dead}"]
    assert live.is_dir() and other.is_dir() and not dead.exists()


def test_symlinked_output_folder_is_written_through(tmp_path):
    """Today the link was replaced by a real folder and the target left stale."""
    target = tmp_path / "real_map"
    target.mkdir()
    (target / "report.json").write_text("v1")
    link = tmp_path / "map"
    link.symlink_to(target)
    with atomic_dir(link, "report.json") as tmp:
        (tmp / "report.json").write_text("v2")
    assert link.is_symlink() and link.resolve() == target
    assert (target / "report.json").read_text() == "v2"
    assert _tmp_beside(link) == [] and _tmp_beside(target) == []


def test_symlinked_library_file_is_written_through(tmp_path):
    (tmp_path / "store").mkdir()
    target = tmp_path / "store" / "lib-v1.h5"
    target.write_bytes(b"old")
    link = tmp_path / "lib.h5"
    link.symlink_to(target)
    write_bytes(link, b"new")
    assert link.is_symlink() and target.read_bytes() == b"new"
    assert _tmp_beside(link) == [] and _tmp_beside(target) == []
    dangling = tmp_path / "next.h5"
    dangling.symlink_to(tmp_path / "store" / "lib-v2.h5")
    write_bytes(dangling, b"v2")
    assert dangling.is_symlink() and (tmp_path / "store" / "lib-v2.h5").read_bytes() == b"v2"


def test_symlink_loop_is_refused(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.symlink_to(b)
    b.symlink_to(a)
    with pytest.raises(InputError, match="symbolic link"):
        write_bytes(a, b"x")
    with pytest.raises(InputError, match="symbolic link"):
        check_out_dir(a, "report.json")


def test_make_scene_into_a_symlink_keeps_the_link(tmp_path, cli):
    target = tmp_path / "scenes" / "v1"
    assert cli("make-scene", "-o", target, "--num-objects", "1", "--quads", "4").returncode == 0
    link = tmp_path / "scene"
    link.symlink_to(target)
    r = cli("make-scene", "-o", link, "--num-objects", "2", "--quads", "4")
    assert r.returncode == 0, r.stderr
    assert link.is_symlink()
    assert '"objects": {' in r.stdout
    info = (target / "habitat" / "info_semantic.json").read_text()
    assert info == (link / "habitat" / "info_semantic.json").read_text()
    assert _tmp_beside(link) == [] and _tmp_beside(target) == []


def test_priorlib_map_into_a_symlink_updates_the_target(tmp_path):
    """``priorlib-map -o LINK`` twice (the TSDF baseline, a few frames): the link stays a link
    and its target holds the second run's map."""
    import json

    from online.mapping.cli import main
    from online.sequences import write_vmap_replica
    from tests.online.mapping.scenes import _meshes, _sequence

    frames = _sequence(_meshes(), 4)
    write_vmap_replica(tmp_path / "seq", frames)
    K = frames[0].K
    intr = ["--intrinsics", *map(str, (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))]
    target = tmp_path / "maps" / "run1"
    link = tmp_path / "map"
    base = [str(tmp_path / "seq"), "--method", "tsdf", "--quiet", *intr]
    assert main([*base, "-o", str(target), "--voxel", "0.01"]) == 0
    link.symlink_to(target)
    assert main([*base, "-o", str(link), "--voxel", "0.008"]) == 0
    assert link.is_symlink() and link.resolve() == target
    assert "voxel: 0.008" in (target / "config.yaml").read_text()
    assert json.loads((target / "report.json").read_text())["method"] == "tsdf"
    assert _tmp_beside(link) == [] and _tmp_beside(target) == []
