"""Object-level online mapping from posed RGB-D frames with instance masks (paper §3.1).

Given camera poses from an external SLAM system (as the paper), :meth:`ObjectMapper.add_frame`
takes one frame — colour (H, W, 3) in [0, 1], z-depth (H, W) in metres, instance ids (H, W),
K, ``T_world_cam`` — and:

1. **observations**: every instance id (but ``ignore_ids``) with at least ``min_pixels`` pixels
   with depth (paper: 100) observes its object; a new id starts a *track*: a single-object
   model whose box is the observation's back-projected points with the model's 10 % margin,
   grown by ``box_growth`` about its centre (the object is still being discovered);
2. **keyframes** (vMAP's criterion, as the paper): the first observation of an object and every
   ``keyframe_every``-th frame (25) are kept — frames of the stream, or with
   ``keyframe_count="object"`` the object's own observations as vMAP counts — at most
   ``max_keyframes`` (20) per object, the oldest but the first dropped (``keyframe_prune``:
   vMAP's random one but the two newest). A view is stored cropped to the image of the model's box and
   the instance mask (its K shifted), with its :class:`~online.model.sampling.RayPool`;
3. **fitting**: ``steps_per_frame`` (3) steps for all tracked objects at once — their models
   stacked (:meth:`ObjectModel.stack`) ``batch`` at a time (all on a GPU, one on the CPU), one
   forward / backward, :class:`StackedAdamW` with per-object step counts, split again — each object drawing ``fit.rays`` rays (9600) from
   its current observation, its newest keyframe (vMAP's two newest) and random older keyframes
   (``keyframes_per_step``, 6 views in all).
   Sampling, losses and learning rates are the library fit's (:mod:`online.model.fitting`),
   the rates of an object from scratch times ``lr_decay``'s f(s) of its own step count s
   (:class:`~online.model.optim.LrDecay`: high while it is young, lower once it has settled).
4. **pausing** (``pause``; the paper's future work: "optimization can be paused after
   converging on the currently stored keyframes"): an object not observed in a frame that
   has taken ``pause_steps`` (B) steps on its current keyframe set (and ``pause_min_steps``
   in all) is not stepped — no ray
   pools, no stacking, no optimiser state touched — until it is observed again
   (:mod:`online.pausing`: with n the steps since its keyframe set last changed,
   pause ⇔ n ≥ B, or optionally a loss plateau). ``Track.steps`` / ``Track.frames_paused``
   count what it cost.

Boxes: the paper updates boxes with a 10 % margin and interpolates its models into the new box
(not detailed). Here a box is fixed while an object's observed points stay inside it; when more
than ``regrow_fraction`` of an observation's points fall outside, the track gets a box around
all its keyframes and the observation (grown by ``box_growth``), and a new model there that
first learns the old one's occupancy and colour (min(``transfer_steps``, steps the old model
took) of :func:`online.model.transfer.transfer_model`; 0: from scratch); ``report["restarts"]`` counts
these box updates.

Background (``background=True``): the pixels of ``ignore_ids`` with depth feed one more track,
id ``BACKGROUND``, keyframes every ``background_keyframe_every`` (50) frames, with one of two
models (``background_kind``):

- ``hashgrid`` (default): the object model with 2^16 entries per level (``background_model``)
  in a box given per scene (``background_box``; pixels beyond it unused) or grown like an
  object's, fitted like an object in a stack of its own each step. Object pixels are neither
  surface nor empty space for it (the background goes on behind objects).
- ``vmap_mlp`` (the paper's: it "reuses vMAP's background model" and its parameters): vMAP's
  MLP over a positional encoding, its rays, bins, loss and optimiser
  (:mod:`online.model.background_mlp`, ``background_mlp``), ``iters_per_frame`` (20) AdamW
  iterations per frame on rays drawn over whole images; object pixels are empty for it up to
  their depth + 5 cm, as vMAP's "other" pixels. The box (given, or the bounds of every
  background point seen) is only where it is meshed.

Priors (paper §3.2): :meth:`ObjectMapper.add_prior` starts an object from a registered library
model — its parameters, frame and box; observations are re-expressed in that frame — and
mixes views synthesized from it (:mod:`online.model.keyframes`) into every step: half the views
and half the rays, sampled with 24 uniform points. :meth:`ObjectMapper.try_prior` registers a
candidate (Open3D FPFH + RANSAC + ICP, the paper's fitness and reprojection tests) and starts
the object from it when accepted; choosing the candidate (``online.retrieval.Retriever``) and
when to try is the caller's (the paper suggests a separate thread).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import torch

from online import mapper_rays as rays
from online.camera import backproject_depth
from online.ids import BACKGROUND
from online.mapper_config import MapperConfig
from online.model.background_mlp import BackgroundMLP
from online.model.field import ObjectModel, box_from_points
from online.model.keyframes import check_rigid, synthesize_keyframes
from online.model.optim import LrDecay, ObjectOptState, StackedAdamW
from online.model.sampling import RayPool
from online.pausing import PauseState
from online.register import check_prior
from online.sequences.frame import Frame, check_frame
from online.views import ViewSet, to_uint8

__all__ = ["BACKGROUND", "MapperConfig", "ObjectMapper"]


@dataclass
class Track:
    """One object being mapped."""

    id: int
    model: ObjectModel
    opt: ObjectOptState
    keyframes: list[tuple[ViewSet, RayPool]]
    first_frame: int
    rng: np.random.Generator
    """Its own ray / keyframe sampler (seed, id): a track's fit does not depend on the others."""
    gen: torch.Generator
    """Its own point sampler (seed, id)."""
    frames_seen: int = 0
    restarts: int = 0
    T_model_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    """World → the model's frame: identity, or the inverse registration of a library prior."""
    synthetic: list[RayPool] = field(default_factory=list)
    """Ray pools of the views synthesized from the prior (its frame), empty without one."""
    seen_box: tuple[np.ndarray, np.ndarray] | None = None
    """(min xyz, max xyz) world bounds of every point it was observed with, for meshes on the
    object's own box (:meth:`ObjectMapper.object_box`)."""
    steps: int = 0
    """Optimisation steps taken (all, box restarts and priors included)."""
    frames_paused: int = 0
    """Frames in which it had keyframes but was paused (not stepped)."""
    transfer_steps: int = 0
    """Distillation steps spent carrying its model into grown boxes (``MapperConfig.transfer_steps``)."""
    solo: StackedAdamW | None = None
    """While it is stepped alone (a batch of one: the CPU's), the optimiser bound to ``model``
    itself, kept from frame to frame, so its step neither stacks nor splits (copies of every
    parameter and moment, twice a frame); None otherwise. ``opt`` is stale while it is set:
    read :meth:`optimiser_state`."""

    def optimiser_state(self) -> ObjectOptState:
        """Its AdamW state (step count and moments), wherever it is kept."""
        return self.solo.states()[0] if self.solo is not None else self.opt

    def reset_optimiser(self) -> None:
        """A fresh AdamW state (a new model: box update, prior)."""
        self.opt, self.solo = ObjectOptState(), None

    pausing: PauseState = field(default_factory=PauseState)
    """Its pause criterion's state (:mod:`online.pausing`)."""


class ObjectMapper:
    """Maps every object of a posed RGB-D stream with instance masks (see the module docstring)."""

    def __init__(self, cfg: MapperConfig | None = None):
        self.cfg = cfg or MapperConfig()
        c = self.cfg
        if (
            min(
                c.keyframe_every, c.max_keyframes, c.keyframes_per_step, c.background_keyframe_every
            )
            < 1
        ):
            raise ValueError(
                f"keyframe_every, max_keyframes, keyframes_per_step must be >= 1, got "
                f"{c.keyframe_every}, {c.max_keyframes}, {c.keyframes_per_step}"
            )
        if c.pause_window < 1 or not c.pause_tol >= 0 or min(c.pause_steps, c.pause_min_steps) < 0:
            raise ValueError(
                f"pause_window must be >= 1, pause_tol >= 0, pause_steps and pause_min_steps "
                f">= 0, got {c.pause_window}, {c.pause_tol}, {c.pause_steps}, {c.pause_min_steps}"
            )
        if (
            min(c.steps_per_frame, c.transfer_steps, c.batch) < 0
            or c.min_pixels < 1
            or c.box_growth < 1
        ):
            raise ValueError(
                f"steps_per_frame, transfer_steps, batch >= 0, min_pixels >= 1, "
                f"box_growth >= 1 needed, got {c.steps_per_frame}, "
                f"{c.transfer_steps}, {c.batch}, {c.min_pixels}, {c.box_growth}"
            )
        from online.model.fitting import resolve_device

        self.device = resolve_device(c.fit.device)
        self.tracks: dict[int, Track] = {}
        self.frame = -1

    # --- frames ------------------------------------------------------------------------------
    def add_frame(self, frame: Frame) -> dict:
        """Take one :class:`~online.sequences.Frame` (colour (H, W, 3) in [0, 1] or uint8,
        z-depth (H, W) in metres with 0 = none, instance ids (H, W), K (3, 3), T_world_cam
        (4, 4) camera-to-world; module docstring). Returns a report: frame index, observed /
        new / keyframed / restarted / stepped / paused object ids, the stepped objects' losses
        of the last step."""
        color, depth, instances, K, T_world_cam = check_frame(frame)
        self.frame += 1
        rep = {
            "frame": self.frame,
            "observed": [],
            "new": [],
            "keyframes": [],
            "restarts": [],
            "stepped": [],
            "paused": [],
        }
        current: dict[int, RayPool] = {}
        for iid in np.unique(instances):
            iid = int(iid)
            inst_mask = instances == iid
            m = inst_mask & (depth > 0)
            if iid in self.cfg.ignore_ids or m.sum() < self.cfg.min_pixels:
                continue
            pts = backproject_depth(np.where(m, depth, 0.0), K, T_world_cam)
            track = self._track_for(iid, pts, rep)
            lo, hi = pts.min(0), pts.max(0)
            if track.seen_box is not None:
                lo, hi = np.minimum(lo, track.seen_box[0]), np.maximum(hi, track.seen_box[1])
            track.seen_box = (lo, hi)
            T_obj = track.T_model_world @ np.asarray(T_world_cam, np.float64)
            view = rays.crop_view(color, depth, inst_mask, K, T_obj, track.model)
            self._observe(track, view, self.cfg.keyframe_every, rep, current)
        if self.cfg.background:
            self._observe_background(color, depth, instances, K, T_world_cam, rep, current)
        rep["loss"] = self._optimise(current, rep)
        return rep

    def _observe_background(self, color, depth, instances, K, T_world_cam, rep, current) -> None:
        """The background's observation: pixels of ``ignore_ids`` with depth (inside the fixed
        box, if any); the other pixels are neither surface nor empty space for it. vMAP's
        (``vmap_mlp``): the whole image, object pixels as its "other" pixels, the box only
        where it is meshed."""
        bg = np.isin(instances, self.cfg.ignore_ids) & (depth > 0)
        pts = backproject_depth(np.where(bg, depth, 0.0), K, T_world_cam)
        if self.cfg.background_kind == "vmap_mlp":
            return self._observe_background_mlp(
                color, depth, instances, K, T_world_cam, pts, rep, current
            )
        if self.cfg.background_box is not None:
            lo, hi = (np.asarray(b, np.float64) for b in self.cfg.background_box)
            inside = ((pts >= lo) & (pts <= hi)).all(1)
            bg.reshape(-1)[np.flatnonzero(bg.reshape(-1))[~inside]] = False
            pts = pts[inside]
        if len(pts) < self.cfg.min_pixels:
            return
        track = self._track_for(BACKGROUND, pts, rep)
        view = rays.crop_view(
            color,
            np.where(bg, depth, 0.0),
            np.ones_like(bg),
            K,
            np.asarray(T_world_cam, np.float64),
            track.model,
        )
        self._observe(track, view, self.cfg.background_keyframe_every, rep, current)

    def _observe_background_mlp(
        self, color, depth, instances, K, T_world_cam, pts, rep, current
    ) -> None:
        """vMAP's background observation: the whole frame (``mask``: its background pixels),
        when it has ``min_pixels`` background pixels with depth; the mesh box is the given
        ``background_box`` or the bounds of every background point seen so far."""
        if len(pts) < self.cfg.min_pixels:
            return
        t = self.tracks.get(BACKGROUND)
        if t is None:
            rep["new"].append(BACKGROUND)
            model = BackgroundMLP(
                self.cfg.background_mlp,
                pts.min(0),
                pts.max(0),
                seed=int(np.random.SeedSequence([self.cfg.seed, 2**32 - 1]).generate_state(1)[0]),
            )
            t = self._start(BACKGROUND, model.to(self.device))
        lo, hi = pts.min(0), pts.max(0)
        if t.seen_box is not None:
            lo, hi = np.minimum(lo, t.seen_box[0]), np.maximum(hi, t.seen_box[1])
        t.seen_box = (lo, hi)
        if self.cfg.background_box is not None:
            t.model.box_min, t.model.box_max = (
                np.asarray(b, np.float64).copy() for b in self.cfg.background_box
            )
        else:
            t.model.set_box(lo, hi)
        view = ViewSet(
            color=to_uint8(np.asarray(color))[None],
            depth=np.asarray(depth, np.float32)[None],
            mask=np.isin(instances, self.cfg.ignore_ids)[None],
            K=np.asarray(K, np.float64)[None],
            T_world_cam=np.asarray(T_world_cam, np.float64)[None],
        )
        self._observe(t, view, self.cfg.background_keyframe_every, rep, current)

    def _observe(self, track: Track, view: ViewSet, every: int, rep: dict, current: dict) -> None:
        """A track's observation this frame: its ray pool (vMAP's background: the view
        itself, it draws from whole images), and a keyframe on its first frame and every
        ``every``-th."""
        if isinstance(track.model, BackgroundMLP):
            pool = view
        else:
            pool = self._pool(view, track.model.box_min, track.model.box_max)
        current[track.id] = pool
        track.frames_seen += 1
        track.pausing.observed()
        rep["observed"].append(track.id)
        k = track.frames_seen - 1  # this observation's number for the track
        count = k if self.cfg.keyframe_count == "object" else self.frame
        if k == 0 or count % every == 0:
            self._add_keyframe(track, view, pool)
            track.pausing.new_keyframes()
            rep["keyframes"].append(track.id)

    def _pool(self, view: ViewSet, lo: np.ndarray, hi: np.ndarray) -> RayPool:
        """A view's ray pool in box [lo, hi], with the fit's mask-0 rule (``fit.free_space``)."""
        fc = self.cfg.fit
        return RayPool(
            view, lo, hi, free_margin=fc.free_margin if fc.free_space == "to_depth" else None
        )

    def _start(self, iid: int, model: ObjectModel) -> Track:
        seed = [self.cfg.seed, iid % (1 << 32)]  # BACKGROUND (-1) → 2^32 − 1
        gen = torch.Generator(device=self.device).manual_seed(
            int(np.random.SeedSequence(seed).generate_state(1)[0])
        )
        t = Track(iid, model, ObjectOptState(), [], self.frame, np.random.default_rng(seed), gen)
        self.tracks[iid] = t
        return t

    def _track_for(self, iid: int, pts: np.ndarray, rep: dict) -> Track:
        t = self.tracks.get(iid)
        if t is None:
            rep["new"].append(iid)
            return self._start(iid, self._new_model(pts, iid))
        if t.synthetic:  # a prior keeps its box (registration placed it)
            return t
        lo, hi = t.model.box_min, t.model.box_max
        outside = ((pts < lo) | (pts > hi)).any(1).mean()
        if outside > self.cfg.regrow_fraction:
            kf = [
                backproject_depth(np.where(v.mask[0], v.depth[0], 0.0), v.K[0], v.T_world_cam[0])
                for v, _ in t.keyframes
            ]
            allpts = np.concatenate([pts, *kf])
            old, t.model = t.model, self._new_model(allpts, iid)
            n_transfer = min(self.cfg.transfer_steps, t.steps)
            if n_transfer > 0:
                from online.model.transfer import transfer_model

                fc = self.cfg.fit
                transfer_model(
                    old,
                    t.model,
                    allpts[:: max(1, len(allpts) // 50000)],
                    n_transfer,
                    sigma=fc.sigma,
                    lr_grid=fc.lr_grid,
                    lr_mlp=fc.lr_mlp,
                    weight_decay=fc.weight_decay,
                    seed=self.cfg.seed,
                )
                t.transfer_steps += n_transfer
            t.reset_optimiser()
            lo, hi = t.model.box_min, t.model.box_max
            t.keyframes = [(v, self._pool(v, lo, hi)) for v, _ in t.keyframes]
            t.restarts += 1
            t.pausing.new_keyframes()
            rep["restarts"].append(iid)
        return t

    def _new_model(self, pts: np.ndarray, iid: int) -> ObjectModel:
        mc = self.cfg.background_model if iid == BACKGROUND else self.cfg.model
        if iid == BACKGROUND and self.cfg.background_box is not None:
            lo, hi = (np.asarray(b, np.float64) for b in self.cfg.background_box)
        else:
            lo, hi = box_from_points(pts, mc)
            c, half = (lo + hi) / 2, (hi - lo) / 2 * self.cfg.box_growth
            lo, hi = c - half, c + half
        return ObjectModel(mc, lo, hi, backend=self.cfg.fit.backend, seed=self.cfg.seed).to(
            self.device
        )

    def _add_keyframe(self, track: Track, view: ViewSet, pool: RayPool) -> None:
        track.keyframes.append((view, pool))
        if len(track.keyframes) <= self.cfg.max_keyframes:
            return
        if self.cfg.keyframe_prune == "random" and len(track.keyframes) > 2:
            del track.keyframes[int(track.rng.integers(0, len(track.keyframes) - 2))]
        else:
            del track.keyframes[1]  # the oldest but the first

    # --- priors ------------------------------------------------------------------------------
    def add_prior(
        self,
        iid: int,
        model: ObjectModel,
        K: np.ndarray,
        T_lib_cam: np.ndarray,
        hw: tuple[int, int],
        T_scene_lib: np.ndarray,
        size: int | None = 64,
    ) -> None:
        """Map object ``iid`` from a registered library prior (paper §3.2).

        The object's model becomes a copy of the prior (its frame and box; ``T_scene_lib`` maps
        that frame into the scene), its observations are re-expressed in that frame, and views
        synthesized from the prior at the poses it was fitted on (K (V, 3, 3), T_lib_cam
        (V, 4, 4), images hw, rendered at ``size``) join its sampling: half of each step's views
        and rays (:mod:`online.model.keyframes`; 24 uniform points per ray).
        """

        T = check_rigid(T_scene_lib)
        if model.K != 1:
            raise ValueError(f"a prior is one object (K = 1), got K = {model.K}")
        prior = ObjectModel.stack([model]).to(self.device)  # a copy
        syn = synthesize_keyframes(prior, K, T_lib_cam, hw, np.eye(4), size=size)
        lo, hi = prior.box_min, prior.box_max
        t = self.tracks.get(iid) or self._start(iid, prior)
        move = np.linalg.inv(T) @ np.linalg.inv(t.T_model_world)  # old model frame → the prior's
        t.model, t.T_model_world = prior, np.linalg.inv(T)
        t.reset_optimiser()
        t.pausing.new_keyframes()
        views = [replace(v, T_world_cam=move @ v.T_world_cam) for v, _ in t.keyframes]
        t.keyframes = [(v, self._pool(v, lo, hi)) for v in views]
        t.synthetic = [RayPool(syn, lo, hi, indices=[i]) for i in range(syn.n_views)]

    def try_prior(
        self,
        iid: int,
        model: ObjectModel,
        K: np.ndarray,
        T_lib_cam: np.ndarray,
        hw: tuple[int, int],
        frame: Frame,
        reg=None,
        n_views: int = 8,
    ) -> dict:
        """Register a candidate prior (e.g. the retrieved library object) to object ``iid``'s
        observation in ``frame`` (a :class:`~online.sequences.Frame`) with the paper's
        tests (:func:`online.register.check_prior`) and start the object from it when they pass.

        Returns: accepted, fitness, mask_ratio, T_scene_lib (4, 4).
        """

        res = check_prior(iid, model, K, T_lib_cam, hw, frame, reg, n_views)
        if res["accepted"]:
            self.add_prior(iid, model, K, T_lib_cam, hw, res["T_scene_lib"])
        return res

    # --- fitting -----------------------------------------------------------------------------
    def _optimise(self, current: dict[int, RayPool], rep: dict) -> dict[int, float]:
        """``steps_per_frame`` steps of every tracked object but the paused: objects with a
        prior first, then the others (two slices of one stack, gradients of both before the
        one optimiser step); the background (another architecture) in a stack of its own.
        Then the unobserved ones that are due are paused (:mod:`online.pausing`)."""
        live = [t for t in self.tracks.values() if t.keyframes or t.id in current]
        c = self.cfg
        for t in live:
            if t.pausing.paused and t.id not in current:
                t.frames_paused += 1
                rep["paused"].append(t.id)
        live = [t for t in live if not (t.pausing.paused and t.id not in current)]
        rep["stepped"] = [t.id for t in live] if c.steps_per_frame else []
        objs = [t for t in live if t.id != BACKGROUND]
        objs = [t for t in objs if t.synthetic] + [t for t in objs if not t.synthetic]
        b = self.cfg.batch or (len(objs) if self.device.type == "cuda" else 1)
        losses = {}
        for i in range(0, len(objs), max(1, b)):
            losses.update(self._optimise_stack(objs[i : i + max(1, b)], current))
        bg = [t for t in live if t.id == BACKGROUND]
        if bg and isinstance(bg[0].model, BackgroundMLP):
            losses.update(self._step_background_mlp(bg[0], current))
        else:
            losses.update(self._optimise_stack(bg, current) if bg else {})
        for t in live:
            if c.pause and t.id not in current:
                t.pausing.paused = t.pausing.due(
                    c.pause_steps, c.pause_window, c.pause_tol, c.pause_min_steps
                )
        return losses

    def _optimise_stack(self, tracks: list[Track], current: dict[int, RayPool]):
        from online.model.fitting import step_loss

        if not tracks or self.cfg.steps_per_frame == 0:
            return {}
        fc = self.cfg.fit
        decay = LrDecay() if tracks[0].id == BACKGROUND else self.cfg.lr_decay  # objects only
        decayed = [not t.synthetic for t in tracks]  # a prior is past training from scratch
        solo = len(tracks) == 1 and tracks[0].model.K == 1
        if solo:  # its own model, its optimiser kept on the track: nothing to stack or split
            t = tracks[0]
            if t.solo is None or t.solo.model is not t.model:
                t.solo = StackedAdamW(
                    t.model,
                    [t.opt],
                    fc.lr_grid,
                    fc.lr_mlp,
                    fc.weight_decay,
                    decay=decay,
                    decayed=decayed,
                )
            model, opt = t.model, t.solo
        else:
            states = [t.optimiser_state() for t in tracks]
            for t in tracks:
                t.solo = None
            model = ObjectModel.stack([t.model for t in tracks])
            opt = StackedAdamW(
                model,
                states,
                fc.lr_grid,
                fc.lr_mlp,
                fc.weight_decay,
                decay=decay,
                decayed=decayed,
            )
        n_prior = sum(1 for t in tracks if t.synthetic)
        chunks = [c for c in (slice(0, n_prior), slice(n_prior, len(tracks))) if c.stop > c.start]
        plans = [self._plan(tracks[c], current) for c in chunks]
        per_step = []
        for _ in range(self.cfg.steps_per_frame):
            opt.zero_grad()
            logs = []
            for c, plan in zip(chunks, plans):
                draws = [plan(t) for t in tracks[c]]
                loss, lg = step_loss(model, draws, [t.gen for t in tracks[c]], fc, c)
                loss.backward()
                logs.append(lg["total"].detach())
            opt.step()
            per_step.append(torch.cat(logs))
        if not solo:
            for t, single, state in zip(tracks, model.split(), opt.states()):
                t.model, t.opt = single, state
        hist = torch.stack(per_step).cpu().numpy()  # (steps, objects)
        for k, t in enumerate(tracks):
            t.steps += len(hist)
            t.pausing.record(hist[:, k].tolist(), t.id in current, self.cfg.pause_window)
        return {t.id: float(hist[-1, k]) for k, t in enumerate(tracks)}

    def _step_background_mlp(self, t: Track, current: dict) -> dict[int, float]:
        """vMAP's background: ``background_mlp.iters_per_frame`` iterations over its keyframes
        and the current view (the newest last), as the pause criterion's history too."""
        if self.cfg.steps_per_frame == 0:
            return {}
        views = [v for v, _ in t.keyframes]
        cur = current.get(t.id)
        if cur is not None and not any(v is cur for v in views):
            views.append(cur)
        hist = t.model.fit_frame(views, t.gen)
        t.steps += len(hist)
        t.pausing.record(list(hist), t.id in current, self.cfg.pause_window)
        return {t.id: hist[-1]}

    def _plan(self, tracks: list[Track], current: dict[int, RayPool]):
        """The per-step ray draw of a chunk of tracks (all with a prior, or all without):
        equal ray counts for every track of the chunk. Returns track → draw tuple."""
        fc, n_views = self.cfg.fit, self.cfg.keyframes_per_step
        prior = bool(tracks[0].synthetic)
        n_real_views = (n_views + 1) // 2 if prior else n_views
        pools = {t.id: rays.pools(t, current.get(t.id), n_real_views) for t in tracks}
        real = fc.rays - fc.rays // 2 if prior else fc.rays
        has_free = all(any(p.n_free for p in pools[t.id]) for t in tracks)
        n_free = round(real * (1 - fc.masked_fraction)) if has_free else 0
        n_syn = fc.rays // 2
        n_syn_free = round(n_syn * (1 - fc.masked_fraction))

        def draw(t: Track):
            obj, free = rays.draw(pools[t.id], t.rng, real - n_free, n_free, self.device)
            if not prior:
                return obj, free
            pick = t.rng.choice(
                len(t.synthetic), size=min(n_views // 2 or 1, len(t.synthetic)), replace=False
            )
            syn = [t.synthetic[i] for i in sorted(pick)]
            s_obj, s_free = rays.draw(syn, t.rng, n_syn - n_syn_free, n_syn_free, self.device)
            if s_free is None:  # no mask-0 pixel in these views: all from the object
                s_obj = rays.draw(syn, t.rng, n_syn, 0, self.device)[0]
            return obj, free, (rays.cat_batches([s_obj, s_free]) if s_free is not None else s_obj)

        return draw

    # --- results -----------------------------------------------------------------------------
    def object_box(self, iid: int) -> tuple[np.ndarray, np.ndarray]:
        """The object's own box in its model's frame: the bounds of every point it was
        observed with, with the model's margin (``centre ± (1 + 10 %) · half extent``,
        :func:`~online.model.field.box_from_points`), not grown by ``box_growth``; a prior's
        (and the background's) is its model's box."""
        t = self.tracks[iid]
        if t.synthetic or iid == BACKGROUND or t.seen_box is None:
            return t.model.box_min.copy(), t.model.box_max.copy()
        return box_from_points(np.stack(t.seen_box), t.model.cfg)

    def mesh(
        self,
        iid: int,
        voxel: float = 0.005,
        grid: int | None = None,
        max_side: int | None = None,
        fill_cavities: bool = True,
    ):
        """The object's surface, coloured, world frame: marching cubes of its model at
        ``voxel`` metres over its model's box (at most ``max_side`` points per axis), or on
        ``grid`` points per axis over its own box (:meth:`object_box`; RO-MAP's 64³ spans
        the object's box with the paper's 10 % margin). ``fill_cavities`` fills enclosed
        empty space first (:mod:`online.model.extract`); the background's (``BACKGROUND``)
        never is (a room is one big cavity)."""
        from online.model.extract import extract_mesh

        if iid not in self.tracks:
            raise KeyError(f"object {iid} was never observed; known: {sorted(self.tracks)}")
        t = self.tracks[iid]
        box = self.object_box(iid) if grid is not None else None
        mesh = extract_mesh(
            t.model,
            voxel=voxel,
            grid=grid,
            max_side=max_side,
            box=box,
            fill_cavities=fill_cavities and iid != BACKGROUND,
        )
        return mesh.apply_transform(np.linalg.inv(t.T_model_world)) if len(mesh.vertices) else mesh
