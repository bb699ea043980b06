"""Retrieval without CLIP weights: a geometric shortlist, then the paper's registration tests.

For an observed object (its masked pixels with depth in one frame) every library object is
scored from what the library already holds — its fitted model, rendered at ``views`` of the
poses it was fitted on (64 px, as :func:`online.register.check_prior` does) into points P_o
(library frame) with colours. The shortlist plays the part of the paper's CLIP retrieval,
filter included: objects scoring below ``min_score`` are not candidates (the paper drops CLIP
matches under a cosine of 0.7); of the others the ``candidates`` best are registered and tested
in score order (:func:`online.register.check_prior`: FPFH + RANSAC + ICP, fitness ≥ 0.8, ≥ 90 %
of the prior's points inside the mask, looked up with one pixel of tolerance:
:attr:`online.register.RegistrationConfig.mask_pixels`), and the first that passes both tests
is the prior (the best-scored, as CLIP's best match is); none passing means no prior.

Shortlist score of library object o for observation q, both described by the same two
rotation-invariant statistics of their points X (N, 3) and colours C (N, 3) in [0, 1]:

* extents e(X): the 2–98 % percentile spans of X along its principal axes (eigenvectors of its
  covariance), sorted, largest first;
* colour histogram h(C): the joint RGB histogram with ``bins`` bins per channel, summing to 1.

    size(q, o)   = exp(−Σ_{i<2} log²(e_i(q) / e_i(o)) / (2 σ²))
    colour(q, o) = Σ_b √(h_b(q) · h_b(o))                      (Bhattacharyya coefficient)
    score(q, o)  = colour(q, o) · size(q, o)                    ∈ [0, 1]

Only the two largest extents enter ``size``: one view sees an object's silhouette whole but
only part of its depth. σ = ``size_sigma`` (0.3: a 30 % size difference costs a factor 0.6).
The score never sees instance ids, poses or class names. It orders the candidates and, with
``min_score``, rules out those that do not look like the observation (a box of another colour
and nearly the same size passes the geometric tests: measured in
``benchmarks/retrieval_geometry.py``); what is accepted among the rest is decided by
registration alone.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from online.camera import backproject_depth
from online.model.keyframes import library_prior
from online.register import RegistrationConfig, check_prior

__all__ = ["GeometryConfig", "ObjectDescriptor", "describe", "shortlist_score", "GeometrySearch"]


@dataclass
class GeometryConfig:
    """Settings of the geometric shortlist (:class:`GeometrySearch`)."""

    candidates: int = 3
    """Best-scored library objects registered per try (all of them when the library is smaller)."""
    min_score: float = 0.2
    """Shortlist score below which a library object is not registered (the part of the paper's
    CLIP filter, cosine ≥ 0.7). Measured on the demo and seed-3 scenes
    (``benchmarks/retrieval_geometry.py``): an object's own entry scores 0.56–0.98, every
    other ≤ 0.021. 0: every shortlisted object is registered."""
    bins: int = 4
    """Colour histogram bins per RGB channel (bins³ joint bins)."""
    size_sigma: float = 0.3
    """σ of the size term, in natural-log units of the extent ratio."""
    views: int = 8
    """Views of each library object rendered for its points (those check_prior registers to)."""
    render_size: int = 64
    """Longer side (pixels) of those renders."""
    max_points: int = 20000
    """Points kept (evenly strided) for the extents and histograms."""
    voxel_pixels: float = 2.0
    """Features and RANSAC at voxel v = ``voxel_pixels`` · the observation's median pixel
    footprint z / f_x when that exceeds 1 cm (the fitness measured at v too), then ICP refined
    on 1 cm clouds (``RegistrationConfig.refine_voxel``): a far or low-resolution view has
    points sparser than 1 cm, where the 1 cm recipe's normals and FPFH features see too few
    neighbours (0: always the 1 cm recipe)."""

    pose_search: bool = True
    """Place a candidate by :func:`online.posesearch.search_pose` over every view of the object
    so far (hypotheses from RANSAC and the prior's quarter turns, scored by explained points and
    free-space violations in each view, colour breaking ties, an ambiguous choice deferred to
    the next keyframe) instead of the paper's one-view tests alone (False: those,
    :func:`online.register.check_prior`)."""
    drop_explained: float = 0.6
    """An accepted prior is dropped when a later keyframe's view has less than this share of its
    points explained by it (:meth:`GeometrySearch.follow`; acceptance needs 0.9)."""
    drop_violated: float = 0.3
    """… or more than this share of its points in view in front of the measured depth
    (acceptance allows 0.1)."""
    disambiguate: bool = False
    """Put an accepted pose against its near-symmetric alternatives and keep the one whose
    colours agree best with the observation (:func:`online.symmetry.disambiguate`, issue 25
    §1); the record goes into the try's ``symmetry``. Off by default until measured on maps
    (``benchmarks/retrieval_geometry.py --disambiguate`` measures the poses)."""

    def __post_init__(self):
        if self.candidates < 1 or self.bins < 1 or self.views < 1 or self.render_size < 8:
            raise ValueError(f"need candidates, bins, views >= 1 and render_size >= 8: {self}")
        if not self.size_sigma > 0 or self.max_points < 10:
            raise ValueError(f"need size_sigma > 0 and max_points >= 10: {self}")
        if not 0 <= self.min_score <= 1:
            raise ValueError(f"need 0 <= min_score <= 1: {self}")


@dataclass
class ObjectDescriptor:
    """The shortlist statistics of one point set (module docstring)."""

    extents: np.ndarray
    """(3,) principal extents in metres, largest first."""
    hist: np.ndarray
    """(bins³,) joint RGB histogram, sums to 1."""
    n_points: int
    """Points it was computed from."""


def describe(points: np.ndarray, colors: np.ndarray, cfg: GeometryConfig) -> ObjectDescriptor:
    """Extents and colour histogram of points (N, 3) with colours (N, 3) in [0, 1]."""
    pts = np.asarray(points, np.float64)
    col = np.asarray(colors, np.float64)
    if len(pts) != len(col):
        raise ValueError(f"points and colours differ in length: {len(pts)} vs {len(col)}")
    step = max(1, len(pts) // cfg.max_points)
    pts, col = pts[::step], col[::step]
    if len(pts) < 3:
        return ObjectDescriptor(np.zeros(3), np.zeros(cfg.bins**3), len(pts))
    x = pts - pts.mean(0)
    _, vecs = np.linalg.eigh(x.T @ x / len(x))
    proj = x @ vecs
    ext = np.percentile(proj, 98, axis=0) - np.percentile(proj, 2, axis=0)
    b = np.clip((col * cfg.bins).astype(np.int64), 0, cfg.bins - 1)
    idx = (b[:, 0] * cfg.bins + b[:, 1]) * cfg.bins + b[:, 2]
    hist = np.bincount(idx, minlength=cfg.bins**3).astype(np.float64)
    return ObjectDescriptor(np.sort(ext)[::-1], hist / hist.sum(), len(pts))


def shortlist_score(q: ObjectDescriptor, o: ObjectDescriptor, cfg: GeometryConfig) -> float:
    """score(q, o) = colour · size (module docstring); 0 for an empty descriptor."""
    if q.n_points < 3 or o.n_points < 3:
        return 0.0
    eq, eo = np.maximum(q.extents[:2], 1e-4), np.maximum(o.extents[:2], 1e-4)
    size = np.exp(-np.sum(np.log(eq / eo) ** 2) / (2 * cfg.size_sigma**2))
    colour = np.sum(np.sqrt(q.hist * o.hist))
    return float(colour * size)


class GeometrySearch:
    """The ``search`` of :class:`online.mapping.priors.PriorSearch` for geometric retrieval.

    Args:
        library: an open :class:`online.library.Library` (embeddings not needed).
        cfg: shortlist settings.
        ids: the library objects to consider (None: all).
    """

    def __init__(self, library, cfg: GeometryConfig | None = None, ids=None):
        self.library = library
        self.cfg = cfg or GeometryConfig()
        self.ids = list(library.ids if ids is None else ids)
        unknown = [i for i in self.ids if i not in library]
        if unknown:
            raise KeyError(f"{library.path}: no objects {unknown}")
        self._points: dict[str, np.ndarray] = {}
        self._colors: dict[str, np.ndarray] = {}
        self._desc: dict[str, ObjectDescriptor] = {}
        self._views: dict[int, object] = {}  # per object id its views (posesearch.ObjectViews)
        self._placed: dict[int, tuple[str, np.ndarray]] = {}  # per object its prior and pose
        self._surfaces: dict[str, tuple] = {}  # per library object posesearch.prior_surface

    def prior_points(self, oid: str) -> np.ndarray:
        """(M, 3) points of library object ``oid`` in its frame, rendered once and cached."""
        if oid not in self._points:
            self._prepare(oid)
        return self._points[oid]

    def descriptor(self, oid: str) -> ObjectDescriptor:
        """The shortlist statistics of library object ``oid`` (cached)."""
        if oid not in self._desc:
            self._prepare(oid)
        return self._desc[oid]

    def _prepare(self, oid: str) -> None:

        prior = library_prior(self.library, oid)
        n = len(prior.K)
        pick = np.linspace(0, n - 1, min(self.cfg.views, n)).round().astype(int)
        syn = prior.synthesize(np.eye(4), pick, size=self.cfg.render_size, depth="surface")
        pts = [
            backproject_depth(syn.depth[i], syn.K[i], syn.T_world_cam[i])
            for i in range(syn.n_views)
        ]
        cols = [syn.color[i][syn.depth[i] > 0] for i in range(syn.n_views)]
        self._points[oid] = np.concatenate(pts) if pts else np.zeros((0, 3))
        col = np.concatenate(cols) if cols else np.zeros((0, 3))
        self._colors[oid] = col / 255.0 if col.dtype == np.uint8 else col
        self._desc[oid] = describe(self._points[oid], col, self.cfg)

    def rank(
        self,
        color: np.ndarray,
        depth: np.ndarray,
        mask: np.ndarray,
        K: np.ndarray,
        T_world_cam: np.ndarray,
    ) -> list[tuple[str, float]]:
        """Library objects by shortlist score, best first, for the observation ``mask`` (H, W)
        of a frame (colour (H, W, 3), depth (H, W), K (3, 3), T_world_cam (4, 4))."""
        m = np.asarray(mask, bool) & (np.asarray(depth) > 0)
        pts = backproject_depth(np.where(m, depth, 0.0), K, T_world_cam)
        col = np.asarray(color)
        col = col[m] / 255.0 if col.dtype == np.uint8 else col[m]
        q = describe(pts, col, self.cfg)
        scored = [(oid, shortlist_score(q, self.descriptor(oid), self.cfg)) for oid in self.ids]
        return sorted(scored, key=lambda s: -s[1])

    def __call__(self, iid: int, frame, entry: dict):
        """One try for object ``iid`` in ``frame`` (a :class:`~online.sequences.Frame`):
        register the shortlist's best ``candidates`` scoring ≥ ``min_score``, in score order,
        until one passes; fills ``entry`` (match, score, accepted, fitness, mask_ratio,
        ``candidates``: one record per registration, ``below_min_score``: the shortlisted
        objects left out by the filter) and returns ``(PriorCandidate, T_scene_lib)``
        of the accepted candidate, or None."""

        color, depth, inst, Kc, Tc = (
            frame.color,
            frame.depth,
            frame.instances,
            frame.K,
            frame.T_world_cam,
        )
        t0 = time.perf_counter()
        ranked = self.rank(color, depth, np.asarray(inst) == iid, Kc, Tc)
        entry["shortlist_seconds"] = round(time.perf_counter() - t0, 4)
        z = np.asarray(depth)[(np.asarray(inst) == iid) & (np.asarray(depth) > 0)]
        reg = RegistrationConfig()
        if len(z) and self.cfg.voxel_pixels > 0:
            coarse = self.cfg.voxel_pixels * float(np.median(z)) / Kc[0, 0]
            if coarse > reg.voxel:
                reg.voxel, reg.refine_voxel = coarse, reg.voxel
        entry["voxel"] = round(reg.voxel, 4)
        short = ranked[: self.cfg.candidates]
        entry["below_min_score"] = [
            {"candidate": oid, "shortlist_score": round(score, 4)}
            for oid, score in short
            if score < self.cfg.min_score
        ]
        if self.cfg.pose_search:
            from online.posesearch import ObjectViews

            self._views.setdefault(iid, ObjectViews()).add(frame, iid)
        tries, best = [], None
        for rank, (oid, score) in enumerate(short):
            if score < self.cfg.min_score:
                break  # ranked: the rest score lower still
            t1 = time.perf_counter()
            prior = library_prior(self.library, oid)
            res = check_prior(
                iid, prior, frame, reg, n_views=self.cfg.views, points=self.prior_points(oid)
            )
            rec = {
                "candidate": oid,
                "rank": rank,
                "shortlist_score": round(score, 4),
                "fitness": round(res["fitness"], 4),
                "mask_ratio": round(res["mask_ratio"], 4),
                "accepted": res["accepted"],
            }
            if self.cfg.pose_search:
                from online.posesearch import search_pose

                found = search_pose(
                    self._points[oid],
                    self._colors[oid],
                    self._views[iid],
                    reg.voxel,
                    [res["T_scene_lib"]],
                )
                rec["one_view_accepted"] = rec["accepted"]
                res["accepted"] = rec["accepted"] = found["accepted"]
                res["T_scene_lib"] = found["T_scene_lib"]
                rec["pose_search"] = {
                    k: found.get(k)
                    for k in ("explained", "violated", "ambiguous", "chosen_by_colour", "reason")
                    if found.get(k) is not None
                }
                rec["pose_search"]["views"] = len(self._views[iid].views)
                rec["pose_search"]["rivals"] = len(found.get("rivals", []))
            rec["seconds"] = round(time.perf_counter() - t1, 4)
            tries.append(rec)
            if res["accepted"]:
                best = (oid, prior, res, score)
                break
        entry["candidates"] = tries
        if best is None:
            if ranked:
                entry.update(match=ranked[0][0], score=round(ranked[0][1], 4))
            return None
        oid, prior, res, score = best
        self._placed[iid] = (oid, res["T_scene_lib"])
        if self.cfg.disambiguate:
            from online.symmetry import disambiguate

            t2 = time.perf_counter()
            self.prior_points(oid)
            res["T_scene_lib"], rec = disambiguate(
                iid, frame, self._points[oid], self._colors[oid], res["T_scene_lib"], reg
            )
            entry["symmetry"] = {
                "chosen": rec["chosen"],
                "ambiguous": rec["ambiguous"],
                "alternatives": len(rec["alternatives"]),
                "colour_errors": [a["colour_error"] for a in rec["alternatives"]],
                "passed": [a["passed"] for a in rec["alternatives"]],
                "seconds": round(time.perf_counter() - t2, 4),
            }
        entry.update(
            match=oid,
            score=round(score, 4),
            accepted=True,
            fitness=res["fitness"],
            mask_ratio=res["mask_ratio"],
        )
        return prior, res["T_scene_lib"]

    def follow(self, iid: int, frame) -> dict | None:
        """A later keyframe of object ``iid`` with an accepted prior: is the prior, at its pose,
        contradicted by the view in ``frame`` beyond what a right prior is
        (:func:`online.posesearch.pose_cost` of that view alone: explained <
        ``drop_explained`` or violated > ``drop_violated``)? Then ``{"drop": cost}``. Else its
        pose refined by ICP on every view so far (``{"move": T_scene_lib, "moved_cm",
        "turned_deg"}``) when that scores no worse over them and moves it less than 3 cm and
        5°; None when neither (or nothing was accepted, or pose search is off)."""
        if not self.cfg.pose_search or iid not in self._placed:
            return None
        from online.posesearch import (
            ObjectViews,
            PoseSearchConfig,
            pose_cost,
            prior_surface,
            refine_pose,
        )

        oid, T = self._placed[iid]
        views = self._views.setdefault(iid, ObjectViews())
        views.add(frame, iid)
        one = ObjectViews(views=views.views[-1:])
        obs = one.points()
        if len(obs) < 10:
            return None
        pc = PoseSearchConfig()
        if oid not in self._surfaces:  # every later keyframe of every object uses it
            self._surfaces[oid] = prior_surface(self._points[oid], pc.fine_voxel)
        surf = self._surfaces[oid]
        cost = pose_cost(obs, surf, self._points[oid], T, one.views, pc)
        if cost["explained"] < self.cfg.drop_explained or cost["violated"] > self.cfg.drop_violated:
            del self._placed[iid]
            return {"drop": {k: round(v, 4) for k, v in cost.items()}}
        moved = refine_pose(self._points[oid], views, T, pc, surf)
        if moved is None:
            return None
        self._placed[iid] = (oid, moved["T_scene_lib"])
        return {"move": moved["T_scene_lib"], **{k: moved[k] for k in ("moved_cm", "turned_deg")}}
