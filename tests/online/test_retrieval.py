"""Retrieval: best object by its best view, brute force exact, HNSW with the same interface."""

from __future__ import annotations

import numpy as np
import pytest

from online.retrieval import (
    BruteForceIndex,
    CentroidIndex,
    HnswIndex,
    RetrievalConfig,
    make_index,
)


def _unit(x):
    return (x / np.linalg.norm(x, axis=-1, keepdims=True)).astype(np.float32)


def _library(n=60, v=8, d=32, seed=0):
    rng = np.random.default_rng(seed)
    return _unit(rng.normal(size=(n, v, d))).astype(np.float16)


def _naive(emb, valid, q):
    """Reference: loop over objects, score = max over valid views."""
    best = []
    for o in range(emb.shape[0]):
        s = [float(emb[o, j].astype(np.float32) @ q) for j in range(emb.shape[1]) if valid[o, j]]
        if s:
            best.append(
                (
                    max(s),
                    o,
                    int(np.argmax(np.where(valid[o], emb[o].astype(np.float32) @ q, -np.inf))),
                )
            )
    return sorted(best, key=lambda t: -t[0])


@pytest.mark.parametrize("holes", [False, True])
def test_brute_force_equals_naive_ranking(holes):
    emb = _library()
    rng = np.random.default_rng(1)
    valid = np.ones(emb.shape[:2], bool)
    if holes:
        valid = rng.uniform(size=valid.shape) > 0.3
        valid[5] = False  # an object without any embedded view is never returned
        valid[-1] = False
    idx = BruteForceIndex(emb, valid)
    for _ in range(10):
        q = _unit(rng.normal(size=32))
        scores, objs, views = idx.search(q, k=5)
        ref = _naive(emb, valid, q)[:5]
        assert [int(o) for o in objs[0]] == [o for _, o, _ in ref]
        np.testing.assert_allclose(scores[0], [s for s, _, _ in ref], atol=1e-5)
        assert [int(v) for v in views[0]] == [v for _, _, v in ref]
        assert 5 not in objs[0] and emb.shape[0] - 1 not in objs[0]


def test_own_view_is_found_with_score_one():
    emb = _library()
    idx = BruteForceIndex(emb)
    q = emb[17, 3].astype(np.float32)
    scores, objs, views = idx.search(q, 3)
    assert (objs[0, 0], views[0, 0]) == (17, 3)
    assert scores[0, 0] == pytest.approx(1.0, abs=2e-3)
    assert scores[0, 1] < 0.9


def test_batch_queries_and_input_checks():
    emb = _library()
    idx = BruteForceIndex(emb)
    q = emb[[1, 2, 3], 0].astype(np.float32)
    _, objs, _ = idx.search(q, 2)
    assert objs[:, 0].tolist() == [1, 2, 3]
    with pytest.raises(ValueError, match=r"\(B, 32\)"):
        idx.search(np.zeros((2, 31), np.float32), 1)
    with pytest.raises(ValueError, match=r"\(N, V, D\)"):
        BruteForceIndex(np.zeros((4, 32), np.float32))


def test_hnsw_agrees_with_brute_force():
    pytest.importorskip("hnswlib")
    emb = _library(n=400, v=10, d=48, seed=2)
    valid = np.random.default_rng(3).uniform(size=emb.shape[:2]) > 0.1
    cfg = RetrievalConfig(backend="hnsw", threads=2)
    ann, exact = HnswIndex(emb, valid, cfg), BruteForceIndex(emb, valid)
    rng = np.random.default_rng(4)
    # queries near library views (as real queries are), plus pure noise
    o = rng.integers(0, 400, 150)
    v = rng.integers(0, 10, 150)
    q = _unit(emb[o, v].astype(np.float32) + 0.15 * rng.normal(size=(150, 48)))
    sa, oa, va = ann.search(q, 5)
    se, oe, ve = exact.search(q, 5)
    agree = (oa[:, 0] == oe[:, 0]).mean()
    assert agree >= 0.97, agree
    same = oa[:, 0] == oe[:, 0]
    np.testing.assert_allclose(sa[same, 0], se[same, 0], atol=1e-4)
    assert (va[same, 0] == ve[same, 0]).all()
    assert (np.diff(sa, axis=1) <= 1e-6).all()  # ranked best first


def _clustered(n=300, v=12, d=64, seed=5):
    """CLIP-like: a common direction, a class direction, an object direction, view noise."""
    rng = np.random.default_rng(seed)
    g = _unit(rng.normal(size=d))
    cls = _unit(rng.normal(size=(10, d)))[rng.integers(0, 10, n)]
    obj = _unit(rng.normal(size=(n, d)))
    views = _unit(rng.normal(size=(n, v, d)))
    e = np.sqrt(0.5) * g + np.sqrt(0.15) * cls[:, None] + np.sqrt(0.2) * obj[:, None]
    return _unit(e + np.sqrt(0.15) * views).astype(np.float16), (g, cls, obj)  # as stored


def test_centroid_shortlist_is_exact_when_exhaustive_and_agrees_on_clustered_data():
    emb, (g, cls, obj) = _clustered()
    valid = np.random.default_rng(6).uniform(size=emb.shape[:2]) > 0.2
    exact = BruteForceIndex(emb, valid)
    rng = np.random.default_rng(7)
    o = rng.integers(0, emb.shape[0], 100)
    new_view = _unit(rng.normal(size=(100, emb.shape[2])))
    e = np.sqrt(0.5) * g + np.sqrt(0.15) * cls[o] + np.sqrt(0.2) * obj[o]
    q = _unit(e + np.sqrt(0.15) * new_view)  # unseen views of known objects
    se, oe, ve = exact.search(q, 5)
    assert (oe[:, 0] == o).mean() > 0.95 and (se[:, 0] > 0.7).all()
    full = CentroidIndex(emb, valid, shortlist=emb.shape[0])
    sf, of, vf = full.search(q, 5)
    np.testing.assert_allclose(sf, se, atol=1e-5)  # same ranked scores (ties may swap ids)
    same = np.abs(np.diff(se, axis=1)).min(axis=1) > 1e-5
    np.testing.assert_array_equal(of[same], oe[same])
    np.testing.assert_array_equal(vf[same], ve[same])
    short = CentroidIndex(emb, valid, shortlist=16)
    ss, os_, vs = short.search(q, 1)
    assert (os_[:, 0] == oe[:, 0]).mean() >= 0.98
    ok = os_[:, 0] == oe[:, 0]
    np.testing.assert_allclose(ss[ok, 0], se[ok, 0], atol=1e-5)


def test_make_index_auto_switches_on_size():
    emb = _library(n=20, v=5)
    assert isinstance(make_index(emb, None, RetrievalConfig()), BruteForceIndex)
    assert isinstance(make_index(emb, None, RetrievalConfig(ann_min_vectors=50)), CentroidIndex)
    forced = RetrievalConfig(backend="brute", ann_min_vectors=1)
    assert isinstance(make_index(emb, None, forced), BruteForceIndex)
    pytest.importorskip("hnswlib")
    assert isinstance(make_index(emb, None, RetrievalConfig(backend="hnsw")), HnswIndex)
