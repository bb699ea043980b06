"""What every source reader yields: one :class:`IngestedObject` per instance, keyed by the
digest of its raw arrays (:func:`array_digest`)."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from pipeline.engine.stage import ObjectInfo


@dataclass
class IngestedObject:
    """One instance found in the source."""

    info: ObjectInfo
    """Its id, class and source."""
    keep: bool
    """Whether it goes on to the clean stage."""
    reason: str = ""
    """Why not, when ``keep`` is False."""
    digest: str = ""
    """SHA-256 of its raw arrays (empty when not kept)."""
    path: str = ""
    """Its raw ``.npz`` under ``WORKDIR/ingest`` (empty when not kept)."""


def array_digest(*arrays: np.ndarray) -> str:
    """SHA-256 over dtype, shape and bytes of each array."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()
