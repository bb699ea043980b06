"""What a library without CLIP embeddings says, once: the embed stage records why it has none,
and ``build``, ``status``, ``inspect`` and ``report`` each say it in one line with the fix.
Its own module so the engine (``status``), which imports no stage, can say it too."""

from __future__ import annotations

import sys

NO_EMBEDDINGS_FIX = (
    "geometry retrieval still works (priorlib-map --retrieval geometry); CLIP retrieval needs "
    "a rebuild with --clip-weights PATH (an OpenCLIP .safetensors checkpoint)"
)
"""What a library without embeddings can and cannot do, and the fix."""

_warned: list[str] = []


def short_reason(reason: str | None) -> str:
    """A recorded no-embeddings reason in a few words (libraries built before the reason was
    short recorded the whole how-to: its first clause is kept)."""
    return (reason or "").split(": pass a local checkpoint", 1)[0].strip() or "no CLIP weights"


def no_embeddings_line(where, reason: str | None) -> str:
    """One line: ``where`` has no CLIP embeddings (why), what still works, the fix."""
    return f"{where}: no CLIP embeddings ({short_reason(reason)}): {NO_EMBEDDINGS_FIX}"


def warn_no_embeddings(where, reason: str | None, prog: str = "priorlib") -> None:
    """:func:`no_embeddings_line` as a warning on stderr, once per process."""
    if _warned:
        return
    _warned.append(str(where))
    print(f"{prog}: warning: {no_embeddings_line(where, reason)}", file=sys.stderr)
