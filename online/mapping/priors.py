"""Finding priors for the objects being mapped: retrieval, registration, and the paper's thread.

:func:`online.register.check_prior` registers a candidate library model to an object's observation and applies
the paper's acceptance tests (§3.2) without touching any mapper; :class:`PriorSearch` runs, for
each new object's first keyframes, CLIP retrieval (:class:`online.retrieval.Retriever`) and
:func:`check_prior` on the best match — inline, or, with ``asynchronous=True`` as the paper
suggests, in a worker thread while mapping goes on: tries queue up and run in order (one after
an accepted try of the same object is skipped), and :meth:`PriorSearch.collect` (called between
frames, on the mapping thread) starts the accepted priors (``ObjectMapper.add_prior``), so the
mapper is only ever changed by the thread that maps. :class:`OraclePriors` is ground-truth
retrieval and registration (the paper's tables).

Every try is logged as a dict: frame, match, score, accepted, fitness, mask_ratio, and
``candidates``: one record per registration (candidate, rank, shortlist_score, fitness,
mask_ratio, accepted, seconds); when asynchronous, ``applied_frame``: the frame before which it
was applied. Retrieval is CLIP (:meth:`PriorSearch.from_library`, the best match registered)
or geometric (:meth:`PriorSearch.from_geometry`, :mod:`online.geometry_retrieval`).
"""

from __future__ import annotations

import copy
import time
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from online.geometry_retrieval import GeometrySearch
from online.model.keyframes import library_prior
from online.register import check_prior
from online.retrieval import Retriever

__all__ = ["PriorSearch", "OraclePriors"]


class PriorSearch:
    """Tries to find priors for new objects (module docstring).

    Args: search: ``search(iid, frame, entry) -> (PriorCandidate, T_scene_lib) or None``, filling the log ``entry`` (:meth:`from_library`: CLIP retrieval + :func:`check_prior`);
    it must not touch the mapper. tries: keyframes tried per object; asynchronous: run the
    tries in one worker thread.
    """

    def __init__(self, search, tries: int = 3, asynchronous: bool = False, kind: str = "custom"):
        self.search = search
        self.kind = kind
        """Retrieval kind, as report.json records it (clip, geometry)."""
        self.tries = tries
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="priors") if asynchronous else None
        self._pending: list[tuple[int, dict, Future]] = []
        self._won: set[int] = set()  # objects with an accepted try (written by the searcher)
        self.moves: dict[int, list[dict]] = {}
        """Per object the refinements of its accepted prior's pose at later keyframes."""

    @classmethod
    def from_library(cls, library, encoder, tries: int = 3, asynchronous: bool = False):
        """CLIP retrieval in ``library`` with ``encoder`` (e.g.
        :class:`online.encoder.OnnxImageEncoder`), the best match checked by :func:`check_prior`."""

        return cls(
            _LibrarySearch(library, Retriever(library, encoder)), tries, asynchronous, kind="clip"
        )

    @classmethod
    def from_geometry(cls, library, tries: int = 3, asynchronous: bool = False, cfg=None, ids=None):
        """Geometric retrieval (:class:`online.geometry_retrieval.GeometrySearch`: shortlist by
        extents and colours, the best few registered); no embeddings needed."""

        return cls(GeometrySearch(library, cfg, ids), tries, asynchronous, kind="geometry")

    def attempt(self, mapper, iid: int, frame, tries: list, frame_index: int) -> None:
        """Try for object ``iid`` at this keyframe (appends its log entry to ``tries``)."""
        if mapper.has_prior(iid):
            follow = getattr(self.search, "follow", None)
            out = None if follow is None or iid in self._pending_ids() else follow(iid, frame)
            if out is not None and "drop" in out:  # later views contradict it: the real ones
                mapper.drop_prior(iid)
                self._won.discard(iid)
                tries.append({"frame": frame_index, "dropped": out["drop"], "accepted": False})
            elif out is not None:  # a refined pose from every view so far
                mapper.move_prior(iid, out["move"])
                self.moves.setdefault(iid, []).append(
                    {
                        "frame": frame_index,
                        "moved_cm": out["moved_cm"],
                        "turned_deg": out["turned_deg"],
                    }
                )
            return
        if len(tries) >= self.tries:
            return
        entry = {"frame": frame_index, "match": None, "accepted": False}
        tries.append(entry)
        if self.pool is None:
            self._apply(mapper, iid, self._run(iid, frame, entry))
            return
        frame = copy.deepcopy(frame)  # the worker's own copy
        self._pending.append((iid, entry, self.pool.submit(self._run, iid, frame, entry)))

    def _pending_ids(self) -> set[int]:
        return {iid for iid, _, _ in self._pending}

    def collect(self, mapper, frame_index: int, wait: bool = False) -> None:
        """Start the priors accepted since the last call (all those in flight, with ``wait``);
        their entries get ``applied_frame``."""
        keep = []
        for iid, entry, fut in self._pending:
            if wait or fut.done():
                self._apply(mapper, iid, fut.result())
                entry["applied_frame"] = frame_index
            else:
                keep.append((iid, entry, fut))
        self._pending = keep

    def close(self, mapper, frame_index: int) -> None:
        """Wait for the tries in flight, apply them, stop the worker."""
        self.collect(mapper, frame_index, wait=True)
        if self.pool is not None:
            self.pool.shutdown()

    def _run(self, iid: int, frame, entry: dict):
        """One try, in order; one after an accepted try of the same object is skipped."""
        if iid in self._won:
            entry["skipped"] = "an earlier try was accepted"
            return None
        found = self.search(iid, frame, entry)
        if found is not None:
            self._won.add(iid)
        return found

    @staticmethod
    def _apply(mapper, iid: int, found) -> None:
        if found is not None and iid in mapper.tracks:  # not merged into another meanwhile
            prior, T = found
            mapper.add_prior(iid, prior, T)


class _LibrarySearch:
    """CLIP retrieval of the best library match, then :func:`check_prior` on it."""

    def __init__(self, library, retriever):
        self.library, self.retriever = library, retriever

    def __call__(self, iid: int, frame, entry: dict):

        m = self.retriever.match(frame.color, np.asarray(frame.instances) == iid)
        if m is None:
            return None
        entry.update(match=m.object_id, score=round(m.score, 4))
        if not m.accepted:
            return None
        t0 = time.perf_counter()
        prior = library_prior(self.library, m.object_id)
        res = check_prior(iid, prior, frame)
        entry.update(accepted=res["accepted"], fitness=res["fitness"], mask_ratio=res["mask_ratio"])
        entry["candidates"] = [
            {
                "candidate": m.object_id,
                "rank": 0,
                "shortlist_score": entry["score"],
                "fitness": round(res["fitness"], 4),
                "mask_ratio": round(res["mask_ratio"], 4),
                "accepted": res["accepted"],
                "seconds": round(time.perf_counter() - t0, 4),
            }
        ]
        return (prior, res["T_scene_lib"]) if res["accepted"] else None


class OraclePriors:
    """Ground-truth retrieval and registration: the library object whose ``instance_id`` is
    the sequence's id, placed by its ``T_world_canonical`` (a library built from this scene)."""

    kind = "oracle"

    def __init__(self, library):
        self.library = library
        self.by_instance = {}
        for oid in library.ids:
            iid = library.info(oid).instance_id
            if iid is not None:
                self.by_instance[int(iid)] = oid

    def attempt(self, mapper, iid: int, frame, tries: list, frame_index: int) -> None:

        if tries:
            return
        oid = self.by_instance.get(iid)
        if oid is not None:
            T = self.library.info(oid).T_world_canonical
            mapper.add_prior(iid, library_prior(self.library, oid), T)
        tries.append(
            {"frame": frame_index, "match": oid, "oracle": True, "accepted": oid is not None}
        )

    def _pending_ids(self) -> set[int]:
        return {iid for iid, _, _ in self._pending}

    def collect(self, mapper, frame_index: int, wait: bool = False) -> None:
        """Nothing in flight: every attempt is applied at once."""

    def close(self, mapper, frame_index: int) -> None:
        """Nothing to stop."""
