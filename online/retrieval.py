"""Retrieval: which library object does a masked crop show? (paper §3.2)

The query crop is embedded (:mod:`online.encoder`), compared by cosine similarity with every
view embedding of the library, and each object is scored by its best view:

    score(o) = max_v ⟨q, e_{o,v}⟩        (q and e L2-normalised, so this is the cosine)

The best object is accepted when its score ≥ ``threshold`` (0.7, the paper's filter). Search
backends behind one interface (:class:`VectorIndex`), all returning objects ranked by their
best view: exact brute-force matrix search (default), a two-stage centroid shortlist with exact
re-ranking (``auto`` for large libraries), and an HNSW graph over all views (hnswlib,
``priorlib[ann]``). ``benchmarks/retrieval.py`` compares them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal, Protocol

import numpy as np

from online.crop import prepare
from online.errors import InputError, require
from online.shapes import check_shape

if TYPE_CHECKING:
    from online.library import Library

__all__ = [
    "RetrievalConfig",
    "Match",
    "VectorIndex",
    "BruteForceIndex",
    "HnswIndex",
    "CentroidIndex",
    "make_index",
    "Retriever",
]


@dataclass
class RetrievalConfig:
    """Retrieval settings."""

    threshold: float = 0.7
    """Accept the best object only if its cosine similarity is at least this (paper: 0.7)."""
    backend: Literal["auto", "brute", "centroid", "hnsw"] = "auto"
    """Search backend; ``auto``: brute force below ``ann_min_vectors`` views, else ``centroid``."""
    ann_min_vectors: int = 100_000
    """Number of library views from which ``auto`` leaves brute force."""
    shortlist: int = 64
    """Objects re-ranked exactly by the ``centroid`` backend."""
    top_k: int = 5
    """Objects kept in a match's ranking."""
    hnsw_m: int = 16
    """HNSW graph degree (hnswlib ``M``)."""
    hnsw_ef_construction: int = 100
    """HNSW build-time beam width."""
    hnsw_ef_search: int = 128
    """HNSW query-time beam width (≥ the number of views fetched per query)."""
    hnsw_views: int = 64
    """Nearest views fetched per query by HNSW before grouping them by object."""
    threads: int = 2
    """Threads for building and querying the HNSW index."""


@dataclass
class Match:
    """The best library object for a query."""

    object_id: str
    """Best object's id."""
    score: float
    """Its best view's cosine similarity with the query."""
    view: int
    """Index of that best-matching library view (into the object's render poses)."""
    accepted: bool
    """``score >= threshold``."""
    ranking: list[tuple[str, float, int]] = field(default_factory=list)
    """Top objects as (id, score, view), best first."""


class VectorIndex(Protocol):
    """Search N objects × V views of unit vectors; objects ranked by their best view."""

    def search(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Queries (B, D) → ``(scores, objects, views)``, each (B, k'), k' = min(k, N), best first.

        Entries past the objects found are score −inf, object −1.
        """
        ...


def _check_emb(embeddings: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    check_shape(embeddings, ("N", "V", "D"), "embeddings")
    if valid is None:
        valid = np.ones(embeddings.shape[:2], bool)
    check_shape(valid, embeddings.shape[:2], "valid")
    return valid.astype(bool)


def _check_q(q: np.ndarray, dim: int) -> np.ndarray:
    q = np.asarray(q, np.float32)
    if q.ndim == 1:
        q = q[None]
    check_shape(q, ("B", dim), "queries")
    return q


def _top_objects(obj_scores: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(B, N) per-object scores → (B, k) best objects and their scores, best first."""
    k = min(k, obj_scores.shape[1])
    part = np.argpartition(-obj_scores, k - 1, axis=1)[:, :k]
    s = np.take_along_axis(obj_scores, part, axis=1)
    order = np.argsort(-s, axis=1, kind="stable")
    return np.take_along_axis(part, order, axis=1), np.take_along_axis(s, order, axis=1)


class BruteForceIndex:
    """Exact search: one (B, D) × (D, R) product over the R valid view rows.

    Args:
        embeddings: (N, V, D) unit vectors (float16 or float32).
        valid: (N, V) bool, rows that hold an embedding (None: all).
    """

    def __init__(self, embeddings: np.ndarray, valid: np.ndarray | None = None):
        valid = _check_emb(embeddings, valid)
        self.n_objects, self.n_views, self.dim = embeddings.shape
        self._dense = bool(valid.all())
        if self._dense:
            self._m = np.ascontiguousarray(embeddings.reshape(-1, self.dim), dtype=np.float32)
        else:
            obj, view = np.nonzero(valid)  # row-major: grouped by object
            self._m = np.ascontiguousarray(embeddings[obj, view], dtype=np.float32)
            self._row_obj, self._row_view = obj, view
            self._has = np.zeros(self.n_objects, bool)
            self._has[obj] = True
            self._starts = np.searchsorted(obj, np.arange(self.n_objects))

    def search(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q = _check_q(q, self.dim)
        sims = q @ self._m.T  # (B, R)
        if self._dense:
            sims = sims.reshape(q.shape[0], self.n_objects, self.n_views)
            best_view = sims.argmax(axis=2)  # (B, N)
            obj_scores = np.take_along_axis(sims, best_view[..., None], axis=2)[..., 0]
            objs, scores = _top_objects(obj_scores, k)
            return scores, objs, np.take_along_axis(best_view, objs, axis=1)
        if self._m.shape[0] == 0:
            b = q.shape[0]
            return np.full((b, 0), -np.inf), np.full((b, 0), -1), np.full((b, 0), -1)
        with_views = np.flatnonzero(self._has)  # their starts are strictly increasing
        obj_scores = np.full((q.shape[0], self.n_objects), -np.inf, np.float32)
        obj_scores[:, with_views] = np.maximum.reduceat(sims, self._starts[with_views], axis=1)
        objs, scores = _top_objects(obj_scores, k)
        views = np.empty_like(objs)
        for b in range(q.shape[0]):
            for j, o in enumerate(objs[b]):
                lo = self._starts[o]
                hi = self._starts[o + 1] if o + 1 < self.n_objects else self._m.shape[0]
                views[b, j] = self._row_view[lo + int(np.argmax(sims[b, lo:hi]))] if hi > lo else -1
        objs = np.where(np.isfinite(scores), objs, -1)
        return scores, objs, views


class HnswIndex:
    """Approximate search with an HNSW graph over all valid view rows (hnswlib, inner product).

    The ``hnsw_views`` nearest views are fetched and grouped by object (an object's score is its
    best fetched view), so the best object is exact whenever its best view is found.
    """

    def __init__(
        self,
        embeddings: np.ndarray,
        valid: np.ndarray | None = None,
        cfg: RetrievalConfig | None = None,
    ):

        hnswlib = require("hnswlib", "ann", "the ANN retrieval index")
        cfg = cfg or RetrievalConfig()
        valid = _check_emb(embeddings, valid)
        self.n_objects, self.n_views, self.dim = embeddings.shape
        self.cfg = cfg
        obj, view = np.nonzero(valid)
        self._row_obj, self._row_view = obj, view
        data = np.ascontiguousarray(embeddings[obj, view], dtype=np.float32)
        self._index = hnswlib.Index(space="ip", dim=self.dim)
        self._index.init_index(
            max_elements=max(1, len(data)), ef_construction=cfg.hnsw_ef_construction, M=cfg.hnsw_m
        )
        self._index.set_num_threads(cfg.threads)
        if len(data):
            self._index.add_items(data, np.arange(len(data)))
        self._index.set_ef(max(cfg.hnsw_ef_search, cfg.hnsw_views))
        self._n_rows = len(data)

    def search(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q = _check_q(q, self.dim)
        b = q.shape[0]
        k = min(k, self.n_objects)
        scores = np.full((b, k), -np.inf)
        objs = np.full((b, k), -1, np.int64)
        views = np.full((b, k), -1, np.int64)
        n = min(max(self.cfg.hnsw_views, k), self._n_rows)
        if n == 0:
            return scores, objs, views
        labels, dists = self._index.knn_query(q, k=n)
        for i in range(b):
            seen: dict[int, int] = {}
            for lab, d in zip(labels[i], dists[i]):  # nearest first
                o = int(self._row_obj[lab])
                if o in seen:
                    continue
                j = len(seen)
                seen[o] = j
                scores[i, j], objs[i, j], views[i, j] = 1.0 - d, o, self._row_view[lab]
                if j + 1 == k:
                    break
        return scores, objs, views


class CentroidIndex:
    """Two-stage search: shortlist objects by their mean view, then exact best-view re-rank.

    Stage 1 scores each object by ``⟨q, c_o⟩`` with ``c_o`` the normalised mean of its valid
    views (N dot products instead of N·V); stage 2 computes the exact best-view score of the
    ``shortlist`` best objects and ranks them. Exact whenever the best object is shortlisted,
    which it is when an object's views are more alike than different objects are (CLIP). No
    build step and no extra package; holds the embeddings as float32 (N·V·D·4 bytes), like
    :class:`BruteForceIndex`.
    """

    def __init__(
        self, embeddings: np.ndarray, valid: np.ndarray | None = None, shortlist: int = 64
    ):
        valid = _check_emb(embeddings, valid)
        self.n_objects, self.n_views, self.dim = embeddings.shape
        self.shortlist = int(shortlist)
        self._emb = np.ascontiguousarray(embeddings, dtype=np.float32)  # (N, V, D)
        self._valid = valid
        c = np.einsum("nvd,nv->nd", self._emb, valid.astype(np.float32))
        norm = np.linalg.norm(c, axis=1, keepdims=True)
        self._has = norm[:, 0] > 0
        self._c = np.ascontiguousarray(c / np.maximum(norm, 1e-12), dtype=np.float32)

    def search(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q = _check_q(q, self.dim)
        b = q.shape[0]
        k = min(k, self.n_objects)
        cs = q @ self._c.T  # (B, N)
        cs[:, ~self._has] = -np.inf
        m = min(max(self.shortlist, k), int(self._has.sum()))
        scores = np.full((b, k), -np.inf)
        objs = np.full((b, k), -1, np.int64)
        views = np.full((b, k), -1, np.int64)
        if m == 0:
            return scores, objs, views
        cand, _ = _top_objects(cs, m)  # (B, m)
        for i in range(b):
            sims = self._emb[cand[i]] @ q[i]  # (m, V)
            sims[~self._valid[cand[i]]] = -np.inf
            best_v = sims.argmax(axis=1)
            best_s = sims[np.arange(len(cand[i])), best_v]
            order = np.argsort(-best_s, kind="stable")[:k]
            n = len(order)
            scores[i, :n], objs[i, :n], views[i, :n] = best_s[order], cand[i][order], best_v[order]
        return scores, objs, views


def make_index(
    embeddings: np.ndarray, valid: np.ndarray | None, cfg: RetrievalConfig
) -> BruteForceIndex | CentroidIndex | HnswIndex:
    """The backend ``cfg.backend`` asks for (``auto``: brute force, centroid for large libraries)."""
    if cfg.backend == "hnsw":
        return HnswIndex(embeddings, valid, cfg)
    large = embeddings.shape[0] * embeddings.shape[1] >= cfg.ann_min_vectors
    if cfg.backend == "centroid" or (cfg.backend == "auto" and large):
        return CentroidIndex(embeddings, valid, cfg.shortlist)
    return BruteForceIndex(embeddings, valid)


class Retriever:
    """Retrieval over a library: embed a masked crop, find the best object by its best view.

    Args:
        library: an open :class:`online.library.Library` with embeddings.
        encoder: query encoder with ``dim``, ``model_name`` and ``embed(inputs (B, 3, S, S))``
            (e.g. :class:`online.encoder.OnnxImageEncoder`); only needed by :meth:`retrieve`.
        cfg: retrieval settings.
    """

    def __init__(self, library: Library, encoder=None, cfg: RetrievalConfig | None = None):
        library.require_embeddings()
        self.library = library
        self.cfg = cfg or RetrievalConfig()
        self.encoder = encoder
        if encoder is not None:
            library.check_dim(encoder.dim)
            if encoder.model_name != library.clip_model:
                raise InputError(
                    library.path,
                    f"library embeddings come from {library.clip_model!r}, the query encoder is "
                    f"{encoder.model_name!r}: export the library's model (priorlib export-clip)",
                )
        self.ids = library.index_ids
        self.index = make_index(library.embeddings, library.valid, self.cfg)

    def match_embedding(self, q: np.ndarray) -> Match | None:
        """Best object for one (D,) unit query embedding (None if the library has no views)."""
        scores, objs, views = self.index.search(np.asarray(q, np.float32)[None], self.cfg.top_k)
        ranking = [
            (self.ids[int(o)], float(s), int(v))
            for s, o, v in zip(scores[0], objs[0], views[0])
            if o >= 0
        ]
        if not ranking:
            return None
        oid, score, view = ranking[0]
        return Match(oid, score, view, score >= self.cfg.threshold, ranking)

    def match(self, color: np.ndarray, mask: np.ndarray) -> Match | None:
        """Best object for a view's masked crop, accepted or not (None: mask too small).

        Args:
            color: (H, W, 3) float in [0, 1] (or uint8).
            mask: (H, W) bool, the object's pixels.
        """
        if self.encoder is None:
            raise ValueError("Retriever was built without an encoder; use match_embedding")
        x = prepare(color, mask, self.library.crop, self.library.preprocess)
        if x is None:
            return None
        return self.match_embedding(self.encoder.embed(x[None])[0])

    def retrieve(self, color: np.ndarray, mask: np.ndarray) -> Match | None:
        """Like :meth:`match` but None unless the best score reaches the threshold."""
        m = self.match(color, mask)
        return m if m is not None and m.accepted else None
