"""The one shape check of priorlib (kornia's ``KORNIA_CHECK_SHAPE`` idea): an array's shape
against a spec, one line naming the argument when it does not fit.

A spec is a tuple of dimensions: an ``int`` must match exactly; a ``str`` (a name such as
``"N"``) matches any size, and the same name twice must be the same size; a leading ``"..."``
matches any number of leading dimensions::

    check_shape(points, ("N", 3), "points")         # (N, 3)
    check_shape(K, (3, 3), "K")
    check_shape(poses, ("N", 4, 4), "poses")
    check_shape(x, ("...", 3), "x")                 # (..., 3)

Works on anything with a ``.shape`` (NumPy arrays, torch tensors).
"""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["check_shape", "shape_matches"]


def shape_matches(shape: Sequence[int], spec: Sequence[int | str]) -> bool:
    """Whether ``shape`` fits ``spec`` (module docstring)."""
    shape, spec = tuple(int(s) for s in shape), tuple(spec)
    if spec[:1] == ("...",):
        spec = spec[1:]
        if len(shape) < len(spec):
            return False
        shape = shape[len(shape) - len(spec) :]
    if len(shape) != len(spec):
        return False
    named: dict[str, int] = {}
    for n, s in zip(shape, spec):
        if isinstance(s, str):
            if named.setdefault(s, n) != n:
                return False
        elif n != int(s):
            return False
    return True


def check_shape(x, spec: Sequence[int | str], name: str = "array"):
    """``x`` when its shape fits ``spec``; else ValueError ``"{name} must be (N, 3), got (5, 4)"``
    (dimensions written as Python writes a tuple: ``(N,)``, ``(3,)``, ``()``)."""
    shape = tuple(getattr(x, "shape", ()))
    if not shape_matches(shape, spec):
        want = _tuple_text([str(s) for s in spec])
        got = _tuple_text([str(int(s)) for s in shape])
        raise ValueError(f"{name} must be {want}, got {got}")
    return x


def _tuple_text(dims: list[str]) -> str:
    return f"({dims[0]},)" if len(dims) == 1 else f"({', '.join(dims)})"
