"""Fast CPU hash encoding: a fused C++/OpenMP kernel (``csrc/hashgrid_cpu.cpp``) via ctypes.

(The same library also holds the fused volume rendering + losses of the fit,
:mod:`online.model.render_cpu`.)

Why this path (measured, see ``docs/model.md`` and ``benchmarks/fit.py``): the torch reference
materialises (N, 8) corner indices and weights per level and its backward is a scatter-add
``index_put``; the fused kernel recomputes corners on the fly, keeps each level's 16 KB table in
cache and scatters gradients into per-thread buffers (no atomics), summed at the end.
:func:`encode_pair` encodes two grids (the model's shape grid on all points, its appearance
grid on the first ``nb`` of them) in one pass: corners, weights and entries are computed once.

Build: on first use the source is compiled with the system C++ compiler (``$CXX`` or ``g++``;
only gcc and libgomp are needed, no torch headers, no ninja) into a cache folder keyed by the
source's hash: ``$PRIORLIB_CACHE`` or ``$XDG_CACHE_HOME/priorlib`` or ``~/.cache/priorlib``. The
shared object is written under a temporary name and renamed, so concurrent first uses are safe.

Loading a shared object runs its code with the caller's rights, and its file name can be computed
by anyone, so the cache must be the caller's own: a folder (or library file) owned by another
user or writable by group or others is refused (:func:`check_private`) — never build into or
load from a shared writable folder such as ``/tmp``. If the folder is refused, the build fails or
the file is not the kernel, :func:`available` is False and callers fall back to the torch
reference with a one-line warning (see :func:`online.model.hashgrid.resolve_backend`).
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

import numpy as np
import torch

from online.model.hashgrid import GridLayout

__all__ = ["available", "build_error", "encode", "encode_pair", "library_path"]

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


def _load() -> ctypes.CDLL | None:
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
        for name in ("priorlib_hg_forward2", "priorlib_hg_backward2", "priorlib_hg_version",
                     "priorlib_render_loss_forward", "priorlib_render_loss_backward"):  # fmt: skip
            getattr(lib, name)
    except (OSError, AttributeError) as exc:
        raise RuntimeError(
            f"{path}: not the priorlib kernel ({str(exc).split(': ')[-1]}): delete it to rebuild"
        ) from exc
    return lib


def available() -> bool:
    """True when the kernel is built (building it now if needed) and loadable."""
    return _load() is not None


def build_error() -> str | None:
    """Why the kernel is unavailable (None when it is available or not tried yet)."""
    return _error


class _LayoutArrays:
    """Level tables as C arrays, kept alive alongside the layout."""

    def __init__(self, layout: GridLayout):
        self.scales = np.ascontiguousarray(layout.scales, dtype=np.float32)
        self.res = np.ascontiguousarray(layout.resolutions, dtype=np.int64)
        self.sizes = np.ascontiguousarray(layout.sizes, dtype=np.int64)
        self.offsets = np.ascontiguousarray(layout.offsets, dtype=np.int64)
        self.hashed = np.ascontiguousarray(layout.hashed, dtype=np.uint8)

    def args(self):
        return [
            a.ctypes.data for a in (self.scales, self.res, self.sizes, self.offsets, self.hashed)
        ]


_arrays: dict[GridLayout, _LayoutArrays] = {}


def _layout_args(layout: GridLayout):
    arr = _arrays.get(layout)
    if arr is None:
        arr = _arrays[layout] = _LayoutArrays(layout)
    return arr.args()


def _threads() -> int:
    return max(1, torch.get_num_threads())


def _ptr(t: torch.Tensor | None) -> int | None:
    return None if t is None else t.data_ptr()


def _call(name: str, x, a_in, b_in, a_out, b_out, nb: int, layout: GridLayout) -> None:
    K, N, _ = x.shape
    rc = getattr(_load(), name)(
        _ptr(x), _ptr(a_in), _ptr(b_in), _ptr(a_out), _ptr(b_out), K, N, nb, layout.n_levels,
        layout.n_features, *_layout_args(layout), _threads(),
    )  # fmt: skip
    if rc == -1:
        raise ValueError(f"fast CPU kernel supports 1, 2, 4 or 8 features, got {layout.n_features}")
    if rc != 0:
        raise ValueError(f"nb must be in [0, N={N}], got {nb}")


def forward_raw(
    x: torch.Tensor, pa: torch.Tensor, pb: torch.Tensor | None, nb: int, layout: GridLayout
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """No-autograd kernel call: x (K, N, 3), pa, pb (K, n_params) contiguous float32 CPU →
    (K, N, L·F) features of grid a, (K, nb, L·F) of grid b on the first nb points (or None)."""
    K, N, _ = x.shape
    oa = torch.empty((K, N, layout.n_output), dtype=torch.float32)
    ob = None if pb is None else torch.empty((K, nb, layout.n_output), dtype=torch.float32)
    _call("priorlib_hg_forward2", x, pa, pb, oa, ob, nb, layout)
    return oa, ob


def backward_raw(
    x: torch.Tensor,
    ga: torch.Tensor,
    gb: torch.Tensor | None,
    nb: int,
    layout: GridLayout,
    pshape: torch.Size,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Table gradients of :func:`forward_raw` from the feature gradients ga (K, N, L·F) and
    gb (K, nb, L·F) (contiguous): (K, n_params) each (the second None when gb is None)."""
    da = torch.empty(pshape, dtype=torch.float32)
    db = None if gb is None else torch.empty(pshape, dtype=torch.float32)
    _call("priorlib_hg_backward2", x, ga, gb, da, db, nb, layout)
    return da, db


class _Encode(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor, params: torch.Tensor, layout: GridLayout):
        x = x.detach().contiguous()
        out, _ = forward_raw(x, params.detach().contiguous(), None, 0, layout)
        ctx.save_for_backward(x)
        ctx.layout = layout
        ctx.pshape = params.shape
        return out

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        (x,) = ctx.saved_tensors
        grad, _ = backward_raw(x, grad_out.contiguous(), None, 0, ctx.layout, ctx.pshape)
        return None, grad, None


class _EncodePair(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, pa, pb, nb: int, layout: GridLayout):
        x = x.detach().contiguous()
        oa, ob = forward_raw(x, pa.detach().contiguous(), pb.detach().contiguous(), nb, layout)
        ctx.save_for_backward(x)
        ctx.layout, ctx.nb, ctx.pshape = layout, nb, pa.shape
        return oa, ob

    @staticmethod
    def backward(ctx, ga, gb):
        (x,) = ctx.saved_tensors
        K, N, _ = x.shape
        nf = ctx.layout.n_output
        ga = torch.zeros((K, N, nf)) if ga is None else ga
        gb = torch.zeros((K, ctx.nb, nf)) if gb is None else gb
        da, db = backward_raw(x, ga.contiguous(), gb.contiguous(), ctx.nb, ctx.layout, ctx.pshape)
        return None, da, db, None, None


def _check_cpu(x: torch.Tensor, *params: torch.Tensor) -> None:
    if x.device.type != "cpu" or any(p.device.type != "cpu" for p in params):
        raise ValueError(
            f"fast CPU kernel needs CPU tensors, got {x.device} / {[str(p.device) for p in params]}"
        )
    if x.dtype != torch.float32 or any(p.dtype != torch.float32 for p in params):
        raise ValueError(
            f"fast CPU kernel needs float32, got {x.dtype} / {[str(p.dtype) for p in params]}"
        )
    if _load() is None:
        raise RuntimeError(f"fast CPU hash-grid kernel unavailable: {_error}")


def encode(x: torch.Tensor, params: torch.Tensor, layout: GridLayout) -> torch.Tensor:
    """Fused CPU hash encoding; same contract as :func:`online.model.hashgrid.encode_reference`.

    Args: x (K, N, 3) float32 CPU in [0, 1] (clamped); params (K, n_params) float32 CPU.
    Returns: (K, N, L·F) float32. Gradients flow to ``params`` only.
    """
    _check_cpu(x, params)
    return _Encode.apply(x, params, layout)


def encode_pair(
    x: torch.Tensor, pa: torch.Tensor, pb: torch.Tensor, nb: int, layout: GridLayout
) -> tuple[torch.Tensor, torch.Tensor]:
    """Two grids of the same layout in one pass: ``(encode(x, pa), encode(x[:, :nb], pb))``.

    Args: x (K, N, 3) float32 CPU in [0, 1] (clamped); pa, pb (K, n_params); 0 ≤ nb ≤ N.
    Returns: (K, N, L·F), (K, nb, L·F) float32. Gradients flow to ``pa`` and ``pb``.
    """
    _check_cpu(x, pa, pb)
    if not 0 <= nb <= x.shape[1]:
        raise ValueError(f"nb must be in [0, N={x.shape[1]}], got {nb}")
    return _EncodePair.apply(x, pa, pb, nb, layout)
