"""Changes to a mapper's tracks from outside its frame loop: a library prior started
(:meth:`TrackEdits.add_prior`, paper §3.2), moved to a refined pose, dropped when later views
contradict it; a track merged into another (:meth:`TrackEdits.merge`: ``--associate`` found
them one object). :class:`~online.mapping.mapper.ObjectMapper` has these methods; choosing a
candidate, when to try and when to merge are the caller's (:mod:`online.mapping.priors`,
:mod:`online.mapping.run`)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from online.camera import backproject_depth
from online.mapping import rays
from online.mapping.tracks import Track
from online.model.field import ObjectModel
from online.model.keyframes import PriorCandidate, check_rigid
from online.model.sampling import RayPool
from online.register import check_prior
from online.sequences.frame import Frame
from online.views import ViewSet

__all__ = ["TrackEdits", "seen_points"]


class TrackEdits:
    """The prior and merge methods of :class:`~online.mapping.mapper.ObjectMapper` (module
    docstring); they use its ``tracks``, ``cfg``, ``kinds``, ``device``, ``start``,
    ``ray_pool``, ``regrow`` and ``_add_keyframe``."""

    def has_prior(self, iid: int) -> bool:
        """Whether object ``iid`` is mapped from a prior (no more tries for it)."""
        return bool(self.tracks[iid].synthetic)

    def add_prior(
        self,
        iid: int,
        prior: PriorCandidate,
        T_scene_lib: np.ndarray,
        size: int | None = 64,
    ) -> None:
        """Map object ``iid`` from a registered library prior (paper §3.2).

        The object's model becomes a copy of the prior's model (its frame and box;
        ``T_scene_lib`` maps that frame into the scene), its observations are re-expressed in
        that frame, and views synthesized from the prior at the poses it was fitted on
        (:class:`~online.model.keyframes.PriorCandidate`, rendered at ``size``) join its
        sampling: half of each step's views and rays (:mod:`online.model.keyframes`; 24 uniform
        points per ray).
        """

        T = check_rigid(T_scene_lib)
        if prior.model.K != 1:
            raise ValueError(f"a prior is one object (K = 1), got K = {prior.model.K}")
        model = ObjectModel.stack([prior.model]).to(self.device)  # a copy
        syn = replace(prior, model=model).synthesize(np.eye(4), size=size)
        lo, hi = model.box_min, model.box_max
        t = self.tracks.get(iid) or self.start(iid, model, self.kinds[0])
        t.model = model
        t.reset_optimiser()
        t.pausing.new_keyframes()
        views = self._reframe(t, np.linalg.inv(T))
        if self.cfg.prior_keeps_real and views:
            t.carve_kept = rays.keep_real_surfaces(syn, np.concatenate(seen_points(views)))
        t.synthetic = [RayPool(syn, lo, hi, indices=[i]) for i in range(syn.n_views)]
        if t.seen_empty is not None:
            t.seen_empty.add(syn)

    def move_prior(self, iid: int, T_scene_lib: np.ndarray) -> None:
        """Place object ``iid``'s prior at a refined pose (its model and synthesized views stay
        in the prior's frame; the keyframes are re-expressed in it)."""
        self._reframe(self.tracks[iid], np.linalg.inv(check_rigid(T_scene_lib)))

    def drop_prior(self, iid: int) -> None:
        """Map object ``iid`` from its real keyframes alone again (a prior that later views
        contradict): a new model on the box of their points, in the world frame, the
        synthesized views gone."""
        t = self.tracks[iid]
        views = self._reframe(t, np.eye(4))
        t.model = t.kind.new_model(self, np.concatenate(seen_points(views)), iid)
        t.keyframes = [(v, self.ray_pool(v, t.model.box_min, t.model.box_max)) for v in views]
        self.rerecord(t, np.eye(4))
        t.synthetic, t.carve_kept = [], 0
        t.reset_optimiser()
        t.pausing.new_keyframes()

    def rerecord(self, t: Track, move: np.ndarray) -> None:
        """Carry track ``t``'s record of what it saw empty into its model's frame and box now
        (``move`` (4, 4): its old frame → the new one), its keyframes added again."""
        if t.seen_empty is not None:
            lo, hi, views = t.model.box_min, t.model.box_max, [v for v, _ in t.keyframes]
            t.seen_empty = t.seen_empty.moved(move, lo, hi, views)

    def _reframe(self, t: Track, M: np.ndarray) -> list[ViewSet]:
        """Track ``t``'s keyframes re-expressed in the model frame M (4, 4: world → model), their
        ray pools in its model's box. Returns the views."""
        move = M @ np.linalg.inv(t.T_model_world)
        t.T_model_world = M
        views = [replace(v, T_world_cam=move @ v.T_world_cam) for v, _ in t.keyframes]
        t.keyframes = [(v, self.ray_pool(v, t.model.box_min, t.model.box_max)) for v in views]
        self.rerecord(t, move)
        return views

    def try_prior(
        self, iid: int, prior: PriorCandidate, frame: Frame, reg=None, n_views: int = 8
    ) -> dict:
        """Register a candidate prior (e.g. the retrieved library object) to object ``iid``'s
        observation in ``frame`` (a :class:`~online.sequences.Frame`) with the paper's
        tests (:func:`online.register.check_prior`) and start the object from it when they pass.

        Returns: accepted, fitness, mask_ratio, T_scene_lib (4, 4).
        """

        res = check_prior(iid, prior, frame, reg, n_views)
        if res["accepted"]:
            self.add_prior(iid, prior, res["T_scene_lib"])
        return res

    def merge(self, keep: int, gone: int) -> None:
        """Track ``gone`` is the same object as ``keep`` (``--associate`` folded it into the
        older): ``keep`` takes ``gone``'s real keyframes, re-expressed in its model's frame
        (its box regrown to hold their points, unless a prior placed it), its frames seen and
        its bounds; ``gone``'s model, and a prior of its own, are dropped and it leaves the
        map. When ``keep`` has no track yet (never enough pixels), ``gone``'s becomes it."""
        g = self.tracks.pop(gone, None)
        if g is None:
            return
        k = self.tracks.get(keep)
        if k is None:
            self.tracks[keep] = g
            g.id = keep
            return
        to_keep = k.T_model_world @ np.linalg.inv(g.T_model_world)
        views = [replace(v, T_world_cam=to_keep @ v.T_world_cam) for v, _ in g.keyframes]
        if views and not k.synthetic:
            pts = np.concatenate(seen_points(views))
            lo, hi = k.model.box_min, k.model.box_max
            if ((pts < lo) | (pts > hi)).any(1).mean() > self.cfg.regrow_fraction:
                self.regrow(k, pts)
        for v in views:  # after its own: the keyframe pruning rule applies to the lot
            self._add_keyframe(k, v, self.ray_pool(v, k.model.box_min, k.model.box_max))
            if k.seen_empty is not None:
                k.seen_empty.add(v)
        if g.seen_box is not None:
            k.see(np.stack(g.seen_box))
        k.frames_seen += g.frames_seen
        k.merged[gone] = g.steps
        k.pausing.new_keyframes()


def seen_points(views: list[ViewSet]) -> list[np.ndarray]:
    """Each keyframe's object points (its mask's pixels with depth) in its views' frame."""
    return [
        backproject_depth(np.where(v.mask[0], v.depth[0], 0.0), v.K[0], v.T_world_cam[0])
        for v in views
    ]
