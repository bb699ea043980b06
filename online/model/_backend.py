"""The native library of the fast CPU paths (``csrc/hashgrid_cpu.cpp``): built, cached and
loaded here, once per process, and nowhere else.

It holds the fused hash encoding (:mod:`online.model.hashgrid_cpu`) and the fused volume
rendering + losses of the fit (:mod:`online.model.render_cpu`). The CUDA path
(:mod:`online.model.hashgrid_cuda`) uses tiny-cuda-nn's own build, not this module.

Build: on first use the source is compiled with the system C++ compiler (``$CXX`` or ``g++``;
only gcc and libgomp are needed, no torch headers, no ninja) into a cache folder keyed by the
source's hash: ``$PRIORLIB_CACHE`` or ``$XDG_CACHE_HOME/priorlib`` or ``~/.cache/priorlib``. The
shared object is written under a temporary name and renamed, so concurrent first uses are safe.

Loading a shared object runs its code with the caller's rights, and its file name can be computed
by anyone, so the cache must be the caller's own: a folder (or library file) owned by another
user or writable by group or others is refused (:func:`check_private`) — never build into or
load from a shared writable folder such as ``/tmp``. If the folder is refused, the build fails or
the file is not the kernel, :func:`available` is False and callers fall back to the torch
reference with a one-line warning (see :func:`online.model.field.resolve_backend`).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import stat
import subprocess
import threading
from pathlib import Path

import torch

_SRC = Path(__file__).with_name("csrc") / "hashgrid_cpu.cpp"


_FLAGS = ["-O3", "-std=c++17", "-fopenmp", "-ffp-contract=off", "-fPIC", "-shared"]


_NATIVE = "-march=native"
"""Tried first: vector code for this CPU (measured 1.2–1.5× faster on AVX-512; same results, FMA
contraction stays off). The cached library's name includes the CPU, so a home folder mounted on
several machines never loads code built for another CPU; without it the build is retried
portably."""


_lock = threading.Lock()


_lib: ctypes.CDLL | None = None


_error: str | None = None


def _cache_dir() -> Path:
    env = os.environ.get("PRIORLIB_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "priorlib"


def _cpu_id() -> str:
    """This CPU's model and feature flags (what ``-march=native`` compiles for)."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        lines = []
    keep = [ln for ln in lines if ln.startswith(("model name", "flags", "Features", "CPU part"))]
    return "\n".join(sorted(set(keep))) or f"{platform.machine()} {platform.processor()}"


def library_path() -> Path:
    """Where the compiled kernel lives (named by the hash of source + flags + compiler + CPU)."""
    cxx = os.environ.get("CXX", "g++")
    ident = " ".join([cxx, *_FLAGS, _NATIVE]) + "\n" + _cpu_id()
    key = hashlib.sha256(_SRC.read_bytes() + ident.encode()).hexdigest()[:16]
    return _cache_dir() / f"hashgrid_cpu-{key}.so"


def check_private(path: Path) -> None:
    """RuntimeError (one line naming ``path``) unless ``path`` — the cache folder or the
    library in it — is owned by this process's user and not writable by group or others.

    ``os.stat`` follows links, so a link to someone else's file or folder is refused too.
    """
    st = os.stat(path)
    what = "kernel cache folder" if stat.S_ISDIR(st.st_mode) else "compiled kernel"
    if st.st_uid != os.geteuid():
        raise RuntimeError(
            f"{path}: {what} is owned by uid {st.st_uid}, not by this user "
            f"(uid {os.geteuid()}); refusing to load code from it: set PRIORLIB_CACHE to a "
            "folder of your own"
        )
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise RuntimeError(
            f"{path}: {what} is writable by others (mode {stat.S_IMODE(st.st_mode):04o}); "
            "refusing to load code from it: set PRIORLIB_CACHE to a folder of your own "
            "(or chmod go-w it)"
        )


def _build(out: Path) -> None:
    cxx = os.environ.get("CXX", "g++")
    if shutil.which(cxx) is None:
        raise RuntimeError(f"no C++ compiler ({cxx!r} not found)")
    tmp = out.with_name(f".tmp-{out.name}.{os.getpid()}.so")
    cmd = [cxx, *_FLAGS, str(_SRC), "-o", str(tmp)]
    try:
        res = subprocess.run([*cmd, _NATIVE], capture_output=True, text=True, timeout=300)
        if res.returncode != 0:  # a compiler without -march=native: portable code
            res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        if res.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed: {res.stderr.strip()[-2000:]}")
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()


def load() -> ctypes.CDLL | None:
    global _lib, _error
    if _lib is not None or _error is not None:
        return _lib
    with _lock:
        if _lib is not None or _error is not None:
            return _lib
        try:
            path = library_path()
            path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
            check_private(path.parent)
            if not path.exists():
                _build(path)
            check_private(path)
            lib = _open(path)
            ptr, i64, i32 = ctypes.c_void_p, ctypes.c_int64, ctypes.c_int
            args = [ptr] * 5 + [i64, i64, i64, i32, i32] + [ptr] * 5 + [i32]
            for name in ("priorlib_hg_forward2", "priorlib_hg_backward2"):
                fn = getattr(lib, name)
                fn.argtypes = args
                fn.restype = i32
            f32 = ctypes.c_float  # volume rendering + losses (online/model/render_cpu.py)
            lib.priorlib_render_loss_forward.argtypes = (
                [ptr] * 6 + [i64, i32, f32] + [ptr] * 3 + [i32]
            )
            lib.priorlib_render_loss_backward.argtypes = (
                [ptr] * 6 + [i64, i32, f32] + [ptr] * 5 + [i32]
            )
            lib.priorlib_render_loss_forward.restype = i32
            lib.priorlib_render_loss_backward.restype = i32
            if lib.priorlib_hg_version() != 2:
                raise RuntimeError("kernel version mismatch")
            _lib = lib
        except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
            _error = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return _lib


def _open(path: Path) -> ctypes.CDLL:
    """The library at ``path``, checked to be this kernel (RuntimeError naming it otherwise)."""
    try:
        lib = ctypes.CDLL(str(path))
        for name in (
            "priorlib_hg_forward2",
            "priorlib_hg_backward2",
            "priorlib_hg_version",
            "priorlib_render_loss_forward",
            "priorlib_render_loss_backward",
        ):
            getattr(lib, name)
    except (OSError, AttributeError) as exc:
        raise RuntimeError(
            f"{path}: not the priorlib kernel ({str(exc).split(': ')[-1]}): delete it to rebuild"
        ) from exc
    return lib


def available() -> bool:
    """True when the kernel is built (building it now if needed) and loadable."""
    return load() is not None


def build_error() -> str | None:
    """Why the kernel is unavailable (None when it is available or not tried yet)."""
    return _error


def threads() -> int:
    return max(1, torch.get_num_threads())


def ptr(t: torch.Tensor | None) -> int | None:
    return None if t is None else t.data_ptr()


def check_cpu(x: torch.Tensor, *params: torch.Tensor) -> None:
    if x.device.type != "cpu" or any(p.device.type != "cpu" for p in params):
        raise ValueError(
            f"fast CPU kernel needs CPU tensors, got {x.device} / {[str(p.device) for p in params]}"
        )
    if x.dtype != torch.float32 or any(p.dtype != torch.float32 for p in params):
        raise ValueError(
            f"fast CPU kernel needs float32, got {x.dtype} / {[str(p.dtype) for p in params]}"
        )
    if load() is None:
        raise RuntimeError(f"fast CPU hash-grid kernel unavailable: {_error}")
