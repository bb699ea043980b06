"""The compiled CPU kernel is loaded only from a cache folder of the caller's own.

Loading a shared object runs its code with the caller's rights, and the kernel's file name can
be computed by anyone: a folder that another user owns or may write into is refused (one-line
warning, torch reference), and so is a library file that others may write. A file at the
kernel's name that is not the kernel falls back to torch with a warning too.
"""

from __future__ import annotations

import os
import shutil
import subprocess

import pytest

from online.model import _backend, field
from online.model.field import resolve_backend


@pytest.fixture
def fresh(monkeypatch):
    """No kernel loaded yet in this process, the warning not yet given."""
    monkeypatch.setattr(_backend, "_lib", None)
    monkeypatch.setattr(_backend, "_error", None)
    field._warn_once.cache_clear()
    yield
    field._warn_once.cache_clear()


def _falls_back(match: str) -> None:
    with pytest.warns(RuntimeWarning, match="torch reference") as rec:
        assert resolve_backend("auto", "cpu") == "torch"
    msg = str(rec[0].message)
    assert match in msg and "\n" not in msg, msg


def test_world_writable_cache_folder_is_refused(tmp_path, monkeypatch, fresh):
    cache = tmp_path / "shared"
    cache.mkdir()
    cache.chmod(0o777)
    monkeypatch.setenv("PRIORLIB_CACHE", str(cache))
    assert not _backend.available()
    assert "writable by others" in _backend.build_error()
    assert not list(cache.iterdir()), "nothing is built into (or loaded from) a shared folder"
    _falls_back("writable by others")


@pytest.mark.skipif(os.geteuid() != 0, reason="giving a folder to another user needs root")
def test_cache_folder_of_another_user_is_refused(tmp_path, monkeypatch, fresh):
    cache = tmp_path / "theirs"
    cache.mkdir(mode=0o755)
    os.chown(cache, 65534, 65534)  # nobody
    monkeypatch.setenv("PRIORLIB_CACHE", str(cache))
    assert not _backend.available()
    assert "owned by uid 65534" in _backend.build_error()
    _falls_back("owned by uid 65534")


def test_planted_library_writable_by_others_is_not_loaded(tmp_path, monkeypatch, fresh):
    cache = tmp_path / "mine"
    cache.mkdir(mode=0o755)
    monkeypatch.setenv("PRIORLIB_CACHE", str(cache))
    lib = _backend.library_path()
    marker = tmp_path / "ran"
    src = tmp_path / "evil.c"
    src.write_text(
        "#include <stdio.h>\n__attribute__((constructor)) static void f(void) {"
        f' FILE *o = fopen("{marker}", "w"); if (o) fclose(o); }}\n'
    )
    subprocess.run(["gcc", "-shared", "-fPIC", str(src), "-o", str(lib)], check=True)
    lib.chmod(0o666)
    assert not _backend.available()
    assert "writable by others" in _backend.build_error()
    assert not marker.exists(), "the planted library's code ran"


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_a_library_that_is_not_the_kernel_falls_back_with_a_warning(tmp_path, monkeypatch, fresh):
    """A shared object at the kernel's name without its functions: a warning, not an
    AttributeError."""
    cache = tmp_path / "mine"
    cache.mkdir(mode=0o755)
    monkeypatch.setenv("PRIORLIB_CACHE", str(cache))
    lib = _backend.library_path()
    src = tmp_path / "other.c"
    src.write_text("int something_else(void) { return 1; }\n")
    subprocess.run(["gcc", "-shared", "-fPIC", str(src), "-o", str(lib)], check=True)
    assert not _backend.available()
    assert "not the priorlib kernel" in _backend.build_error()
    _falls_back(str(lib))


def test_garbage_at_the_kernel_name_falls_back_with_a_warning(tmp_path, monkeypatch, fresh):
    cache = tmp_path / "mine"
    cache.mkdir(mode=0o755)
    monkeypatch.setenv("PRIORLIB_CACHE", str(cache))
    _backend.library_path().write_bytes(b"\x7fELF truncated")
    assert not _backend.available()
    _falls_back(str(_backend.library_path()))
