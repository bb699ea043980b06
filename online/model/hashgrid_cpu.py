"""Fast CPU hash encoding: a fused C++/OpenMP kernel (``csrc/hashgrid_cpu.cpp``) via ctypes.

Why this path (measured, see ``docs/model.md`` and ``benchmarks/fit.py``): the torch reference
materialises (N, 8) corner indices and weights per level and its backward is a scatter-add
``index_put``; the fused kernel recomputes corners on the fly, keeps each level's 16 KB table in
cache and scatters gradients into per-thread buffers (no atomics), summed at the end.

Build: on first use the source is compiled with the system C++ compiler (``$CXX`` or ``g++``;
only gcc and libgomp are needed, no torch headers, no ninja) into a cache folder keyed by the
source's hash: ``$PRIORLIB_CACHE`` or ``$XDG_CACHE_HOME/priorlib`` or ``~/.cache/priorlib``. The
shared object is written under a temporary name and renamed, so concurrent first uses are safe.
If the build fails, :func:`available` is False and callers fall back to the torch reference with
a warning (see :func:`online.model.hashgrid.resolve_backend`).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import threading
from pathlib import Path

import numpy as np
import torch

from online.model.hashgrid import GridLayout

__all__ = ["available", "build_error", "encode", "library_path"]

_SRC = Path(__file__).with_name("csrc") / "hashgrid_cpu.cpp"
_FLAGS = ["-O3", "-std=c++17", "-fopenmp", "-ffp-contract=off", "-fPIC", "-shared"]
_lock = threading.Lock()
_lib: ctypes.CDLL | None = None
_error: str | None = None


def _cache_dir() -> Path:
    env = os.environ.get("PRIORLIB_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "priorlib"


def library_path() -> Path:
    """Where the compiled kernel lives (named by the hash of source + flags + compiler)."""
    cxx = os.environ.get("CXX", "g++")
    key = hashlib.sha256(_SRC.read_bytes() + " ".join([cxx, *_FLAGS]).encode()).hexdigest()[:16]
    return _cache_dir() / f"hashgrid_cpu-{key}.so"


def _build(out: Path) -> None:
    cxx = os.environ.get("CXX", "g++")
    if shutil.which(cxx) is None:
        raise RuntimeError(f"no C++ compiler ({cxx!r} not found)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".tmp-{out.name}.{os.getpid()}.so")
    cmd = [cxx, *_FLAGS, str(_SRC), "-o", str(tmp)]
    try:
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
            if not path.exists():
                _build(path)
            lib = ctypes.CDLL(str(path))
            ptr, i64, i32 = ctypes.c_void_p, ctypes.c_int64, ctypes.c_int
            args = [ptr, ptr, ptr, i64, i64, i32, i32, ptr, ptr, ptr, ptr, ptr, i32]
            for name in ("priorlib_hg_forward", "priorlib_hg_backward"):
                fn = getattr(lib, name)
                fn.argtypes = args
                fn.restype = i32
            if lib.priorlib_hg_version() != 1:
                raise RuntimeError("kernel version mismatch")
            _lib = lib
        except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
            _error = str(exc)
    return _lib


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


class _Encode(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor, params: torch.Tensor, layout: GridLayout):
        lib = _load()
        K, N, _ = x.shape
        x = x.detach().contiguous()
        p = params.detach().contiguous()
        out = torch.empty((K, N, layout.n_output), dtype=torch.float32)
        rc = lib.priorlib_hg_forward(
            x.data_ptr(), p.data_ptr(), out.data_ptr(), K, N, layout.n_levels,
            layout.n_features, *_layout_args(layout), _threads(),
        )  # fmt: skip
        if rc != 0:
            raise ValueError(
                f"fast CPU kernel supports 1, 2, 4 or 8 features, got {layout.n_features}"
            )
        ctx.save_for_backward(x)
        ctx.layout = layout
        ctx.pshape = params.shape
        return out

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        (x,) = ctx.saved_tensors
        layout = ctx.layout
        K, N, _ = x.shape
        g = grad_out.contiguous()
        grad = torch.empty(ctx.pshape, dtype=torch.float32)
        _load().priorlib_hg_backward(
            x.data_ptr(), g.data_ptr(), grad.data_ptr(), K, N, layout.n_levels,
            layout.n_features, *_layout_args(layout), _threads(),
        )  # fmt: skip
        return None, grad, None


def encode(x: torch.Tensor, params: torch.Tensor, layout: GridLayout) -> torch.Tensor:
    """Fused CPU hash encoding; same contract as :func:`online.model.hashgrid.encode_reference`.

    Args: x (K, N, 3) float32 CPU in [0, 1] (clamped); params (K, n_params) float32 CPU.
    Returns: (K, N, L·F) float32. Gradients flow to ``params`` only.
    """
    if x.device.type != "cpu" or params.device.type != "cpu":
        raise ValueError(f"fast CPU kernel needs CPU tensors, got {x.device} / {params.device}")
    if x.dtype != torch.float32 or params.dtype != torch.float32:
        raise ValueError(f"fast CPU kernel needs float32, got {x.dtype} / {params.dtype}")
    if _load() is None:
        raise RuntimeError(f"fast CPU hash-grid kernel unavailable: {_error}")
    return _Encode.apply(x, params, layout)
