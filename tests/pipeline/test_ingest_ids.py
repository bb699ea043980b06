"""Mesh-folder object ids: unique, stable, never a name the work directory reserves."""

from __future__ import annotations

import trimesh

from pipeline.sources.ingest import IngestConfig, ingest


def _mesh(path, r=0.1):
    trimesh.creation.icosphere(2, radius=r).export(path)


def test_files_whose_ids_collide_are_refused_naming_both(tmp_path, cli):
    """a.ply, a.obj and a_ply.stl gave two objects 'a_ply' (one mesh overwritten, then a
    traceback in the index): refused with exit 2, both files named, nothing written."""
    src = tmp_path / "meshes"
    src.mkdir()
    for name in ("a.ply", "a.obj", "a_ply.stl"):
        _mesh(src / name)
    wd = tmp_path / "wd"
    r = cli("clean", src, "-o", wd, "--quiet")
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr
    assert "a.obj" in lines[0] and "a.ply" in lines[0] and "same object id 'a'" in lines[0]
    assert not wd.exists()


def test_ids_differing_only_in_case_are_refused(tmp_path):
    """Bunny.ply and bunny.ply would be one folder on a case-insensitive file system."""
    import pytest

    from online.errors import InputError

    src = tmp_path / "meshes"
    src.mkdir()
    _mesh(src / "Bunny.ply")
    _mesh(src / "bunny.ply")
    with pytest.raises(InputError, match="differ only in case"):
        ingest(src, tmp_path / "wd", IngestConfig())


def test_ids_are_the_stems_and_do_not_change_when_a_file_is_added(tmp_path):
    src = tmp_path / "meshes"
    src.mkdir()
    _mesh(src / "a.ply")
    _mesh(src / "b.obj")
    first = [o.info.id for o in ingest(src, tmp_path / "wd", IngestConfig())]
    assert first == ["a", "b"]
    _mesh(src / "c.stl")
    second = [o.info.id for o in ingest(src, tmp_path / "wd", IngestConfig())]
    assert second == ["a", "b", "c"]


def test_dot_stems_and_reserved_names_are_refused(tmp_path, cli):
    for name, why in (("..ply", "'.'"), ("...ply", "'..'"), (".tmp-x.ply", "reserved")):
        src = tmp_path / f"meshes{len(name)}"
        src.mkdir()
        _mesh(src / "ok.ply")
        _mesh(src / name)
        r = cli("clean", src, "-o", tmp_path / f"wd{len(name)}", "--quiet")
        assert r.returncode == 2, (name, r.stderr)
        assert name in r.stderr and why in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
