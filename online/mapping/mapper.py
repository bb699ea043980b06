"""Object-level online mapping from posed RGB-D frames with instance masks (paper §3.1).

Given camera poses from an external SLAM system (as the paper), :meth:`ObjectMapper.add_frame`
takes one frame — colour (H, W, 3) in [0, 1], z-depth (H, W) in metres, instance ids (H, W),
K, ``T_world_cam`` — and:

1. **observations**: every instance id (but ``ignore_ids``) with at least ``min_pixels`` pixels
   with depth (paper: 100) observes its object; a new id starts a *track*: a single-object
   model whose box is the observation's back-projected points with the model's 10 % margin,
   grown by ``box_growth`` about its centre (the object is still being discovered);
2. **keyframes** (vMAP's criterion, as the paper): the first observation of an object and every
   ``keyframes.every``-th frame (25) are kept — frames of the stream, or with
   ``keyframes.count: object`` the object's own observations as vMAP counts — at most
   ``keyframes.max`` (20) per object, the oldest but the first dropped (``keyframes.prune``:
   vMAP's random one but the two newest), cropped to the image of the model's box and the
   instance mask (K shifted), with its :class:`~online.model.sampling.RayPool`;
3. **fitting**: ``steps_per_frame`` (3) steps for all tracked objects at once — their models
   stacked (:meth:`ObjectModel.stack`) ``batch`` at a time (all on a GPU, one on the CPU), one
   forward / backward, :class:`StackedAdamW` with per-object step counts, split again — each
   object drawing ``fit.rays`` rays (9600) from its current observation, its newest keyframe
   and random older ones (``keyframes.per_step``, 6 views in all).
   Sampling, losses and rates are the library fit's (:mod:`online.model.fitting`), an object
   from scratch's rates times ``lr_decay``'s f(its step count) (:class:`~online.model.optim.LrDecay`).
4. **pausing** (``pause.enabled``; the paper's future work): an object not observed in a frame
   that has taken ``pause.steps`` (B) steps on its current keyframe set (and
   ``pause.min_steps`` in all) is not stepped until observed again (:mod:`online.mapping.pausing`).

Boxes: the paper updates boxes with a 10 % margin and interpolates its models into the new box
(not detailed). Here a box is fixed while an object's observed points stay inside it; when more
than ``regrow_fraction`` of an observation's points fall outside, the track gets a box around
all its keyframes and the observation (grown by ``box_growth``), and a new model there that
first learns the old one's occupancy and colour (min(``transfer_steps``, steps the old model
took) of :func:`online.model.transfer.transfer_model`; 0: from scratch); ``report["restarts"]`` counts
these box updates.

Background (``background.enabled``): the pixels of ``ignore_ids`` with depth feed one more track,
id ``BACKGROUND``, keyframes every ``background.keyframe_every`` (50) frames, with one of two
models (``background.kind``; each a kind of track, :mod:`online.mapping.tracks`):

- ``hashgrid`` (default): the object model with 2^16 entries per level (``background.model``)
  in a box given per scene (``background.box``; pixels beyond it unused) or grown like an
  object's, fitted like an object in a stack of its own each step. Object pixels are neither
  surface nor empty space for it (the background goes on behind objects).
- ``vmap_mlp`` (the paper's: it "reuses vMAP's background model" and its parameters): vMAP's
  MLP over a positional encoding, its rays, bins, loss and optimiser
  (:mod:`online.model.background_mlp`, ``background.mlp``), ``iters_per_frame`` (20) AdamW
  iterations per frame on rays drawn over whole images; object pixels are empty for it up to
  their depth + 5 cm, as vMAP's "other" pixels. The box (given, or the bounds of every
  background point seen) is only where it is meshed.

Priors (paper §3.2): :meth:`ObjectMapper.add_prior` starts an object from a registered library
model — its parameters, frame and box; observations are re-expressed in that frame — and
mixes views synthesized from it (:mod:`online.model.keyframes`) into every step: half the views
and half the rays, sampled with 24 uniform points. :meth:`ObjectMapper.try_prior` registers a
candidate (Open3D FPFH + RANSAC + ICP, the paper's fitness and reprojection tests) and starts
the object from it when accepted; choosing the candidate and when to try is the caller's
(:mod:`online.mapping.priors`), as is :meth:`~ObjectMapper.move_prior` (a refined pose) and
:meth:`~ObjectMapper.drop_prior` (a prior later views contradict).
"""

from __future__ import annotations

import numpy as np
import torch

from online.ids import BACKGROUND
from online.mapping import rays
from online.mapping.config import MapperConfig
from online.mapping.trackedits import TrackEdits, seen_points
from online.mapping.tracks import Observation, Track, TrackKind, kinds_for
from online.mapping.unseen import SeenEmpty
from online.model.field import ObjectModel, box_from_points
from online.model.optim import ObjectOptState, StackedAdamW
from online.model.sampling import RayPool
from online.sequences.frame import Frame, check_frame
from online.views import ViewSet

__all__ = ["BACKGROUND", "MapperConfig", "ObjectMapper", "Track"]


class ObjectMapper(TrackEdits):
    """Maps every object of a posed RGB-D stream with instance masks (see the module docstring).
    The kinds of track it maps (objects, a background) are :mod:`online.mapping.tracks`'."""

    def __init__(self, cfg: MapperConfig | None = None):
        from online.model.fitting import resolve_device

        self.cfg = cfg or MapperConfig()
        self.kinds: list[TrackKind] = kinds_for(self.cfg)
        self.device = resolve_device(self.cfg.fit.device)
        self.tracks: dict[int, Track] = {}
        self.frame = -1

    # --- frames ------------------------------------------------------------------------------
    def add_frame(self, frame: Frame) -> dict:
        """Take one :class:`~online.sequences.Frame` (colour (H, W, 3) in [0, 1] or uint8,
        z-depth (H, W) in metres with 0 = none, instance ids (H, W), K (3, 3), T_world_cam
        (4, 4) camera-to-world; module docstring). Returns a report: frame index, observed /
        new / keyframed / restarted / stepped / paused object ids, the stepped objects' losses
        of the last step."""
        obs = Observation(*check_frame(frame))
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
        for kind in self.kinds:
            kind.observe(self, obs, rep, current)
        rep["loss"] = self._optimise(current, rep)
        return rep

    def observe(self, track: Track, view: ViewSet, every: int, rep: dict, current: dict) -> None:
        """A track's observation this frame: its ray pool (:meth:`TrackKind.pool`), and a
        keyframe on its first frame and every ``every``-th."""
        current[track.id] = track.kind.pool(self, track, view)
        if self.cfg.unseen_inside and track.kind.fill_cavities:  # a kind with an inside
            if track.seen_empty is None:
                track.seen_empty = SeenEmpty(track.model.box_min, track.model.box_max)
            track.seen_empty.add(view)
        track.frames_seen += 1
        track.pausing.observed()
        rep["observed"].append(track.id)
        k = track.frames_seen - 1  # this observation's number for the track
        count = k if self.cfg.keyframes.count == "object" else self.frame
        if k == 0 or count % every == 0:
            self._add_keyframe(track, view, current[track.id])
            track.pausing.new_keyframes()
            rep["keyframes"].append(track.id)

    def ray_pool(self, view: ViewSet, lo: np.ndarray, hi: np.ndarray) -> RayPool:
        """A view's ray pool in box [lo, hi], with the fit's mask-0 rule (``fit.free_space``)."""
        fc = self.cfg.fit
        return RayPool(
            view, lo, hi, free_margin=fc.free_margin if fc.free_space == "to_depth" else None
        )

    def start(self, iid: int, model, kind: TrackKind) -> Track:
        """A new track of ``kind`` with its own samplers (seed, id)."""
        seed = [self.cfg.seed, iid % (1 << 32)]  # BACKGROUND (-1) → 2^32 − 1
        gen = torch.Generator(device=self.device).manual_seed(
            int(np.random.SeedSequence(seed).generate_state(1)[0])
        )
        rng = np.random.default_rng(seed)
        t = Track(iid, model, ObjectOptState(), [], self.frame, rng, gen, kind=kind)
        self.tracks[iid] = t
        return t

    def track_for(self, iid: int, pts: np.ndarray, rep: dict, kind: TrackKind) -> Track:
        """Track ``iid`` for observed world points (N, 3): a new one, or the known one, given a
        larger box when more than ``regrow_fraction`` of the points fall outside its box."""
        t = self.tracks.get(iid)
        if t is None:
            rep["new"].append(iid)
            return self.start(iid, kind.new_model(self, pts, iid), kind)
        if t.synthetic:  # a prior keeps its box (registration placed it)
            return t
        lo, hi = t.model.box_min, t.model.box_max
        if ((pts < lo) | (pts > hi)).any(1).mean() > self.cfg.regrow_fraction:
            self.regrow(t, pts)
            rep["restarts"].append(iid)
        return t

    def regrow(self, t: Track, pts: np.ndarray) -> None:
        """Give track ``t`` a box around all its keyframes' points and ``pts`` (N, 3, its
        model's frame), and a new model there that first learns the old one's occupancy and
        colour (``transfer_steps``); its keyframes' ray pools move to the new box."""
        allpts = np.concatenate([pts, *seen_points([v for v, _ in t.keyframes])])
        old, t.model = t.model, t.kind.new_model(self, allpts, t.id)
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
        t.keyframes = [(v, self.ray_pool(v, lo, hi)) for v, _ in t.keyframes]
        self.rerecord(t, np.eye(4))
        t.restarts += 1
        t.pausing.new_keyframes()

    def grown_model(self, pts: np.ndarray, mc) -> ObjectModel:
        """A model of architecture ``mc`` on the points' box (with its margin) grown by
        ``box_growth`` about its centre (the object is still being discovered)."""
        lo, hi = box_from_points(pts, mc)
        c, half = (lo + hi) / 2, (hi - lo) / 2 * self.cfg.box_growth
        return self.model_in(mc, c - half, c + half)

    def model_in(self, mc, lo: np.ndarray, hi: np.ndarray) -> ObjectModel:
        """A new model of architecture ``mc`` in box [lo, hi] on the mapper's device."""
        model = ObjectModel(mc, lo, hi, backend=self.cfg.fit.backend, seed=self.cfg.seed)
        return model.to(self.device)

    def _add_keyframe(self, track: Track, view: ViewSet, pool: RayPool) -> None:
        track.keyframes.append((view, pool))
        if len(track.keyframes) <= self.cfg.keyframes.max:
            return
        if self.cfg.keyframes.prune == "random" and len(track.keyframes) > 2:
            del track.keyframes[int(track.rng.integers(0, len(track.keyframes) - 2))]
        else:
            del track.keyframes[1]  # the oldest but the first

    # --- priors: :class:`~online.mapping.trackedits.TrackEdits`
    def takes_priors(self, iid: int) -> bool:
        """Whether object ``iid`` is of a kind priors are tried for (not the background)."""
        t = self.tracks.get(iid)
        return t is not None and t.kind.takes_priors

    # --- fitting -----------------------------------------------------------------------------
    def _optimise(self, current: dict[int, RayPool], rep: dict) -> dict[int, float]:
        """``steps_per_frame`` steps of every tracked object but the paused, kind by kind
        (:meth:`TrackKind.step`: the objects with a prior first, then the others, two slices of
        one stack; the background in a stack of its own). Then the unobserved ones that are due
        are paused (:mod:`online.mapping.pausing`)."""
        live = [t for t in self.tracks.values() if t.keyframes or t.id in current]
        pc = self.cfg.pause
        for t in live:
            if t.pausing.paused and t.id not in current:
                t.frames_paused += 1
                rep["paused"].append(t.id)
        live = [t for t in live if not (t.pausing.paused and t.id not in current)]
        rep["stepped"] = [t.id for t in live] if self.cfg.steps_per_frame else []
        losses = {}
        for kind in self.kinds:
            mine = [t for t in live if t.kind is kind]
            if mine:
                losses.update(kind.step(self, mine, current))
        for t in live:
            if pc.enabled and t.id not in current:
                t.pausing.paused = t.pausing.due(pc.steps, pc.window, pc.tol, pc.min_steps)
        return losses

    def optimise_stack(self, tracks: list[Track], current: dict[int, RayPool]):
        """One stack of ``tracks`` (a kind's; those with a prior first) stepped
        ``steps_per_frame`` times: one forward / backward per slice, one optimiser step."""
        from online.model.fitting import step_loss

        if not tracks or self.cfg.steps_per_frame == 0:
            return {}
        fc = self.cfg.fit
        decay = tracks[0].kind.lr_decay()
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
            t.pausing.record(hist[:, k].tolist(), t.id in current, self.cfg.pause.window)
        return {t.id: float(hist[-1, k]) for k, t in enumerate(tracks)}

    def _plan(self, tracks: list[Track], current: dict[int, RayPool]):
        """The per-step ray draw of a chunk of tracks (all with a prior, or all without):
        equal ray counts for every track of the chunk. Returns track → draw tuple."""
        fc, n_views = self.cfg.fit, self.cfg.keyframes.per_step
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
        """The object's own box in its model's frame (:meth:`TrackKind.own_box`: for an object
        the bounds of every point it was observed with, with the model's margin, not grown by
        ``box_growth``; a prior's, and the background's, is its model's box)."""
        t = self.tracks[iid]
        return t.kind.own_box(t)

    def mesh(
        self,
        iid: int,
        voxel: float = 0.005,
        grid: int | None = None,
        max_side: int | None = None,
        fill_cavities: bool = True,
        close_at_box: bool = True,
        unseen_inside: bool = False,
    ):
        """The object's surface, coloured, world frame: marching cubes of its model at
        ``voxel`` metres over its model's box (at most ``max_side`` points per axis), or on
        ``grid`` points per axis over its own box (:meth:`object_box`; RO-MAP's 64³ spans
        the object's box with the paper's 10 % margin). ``fill_cavities`` fills enclosed
        empty space first (:mod:`online.model.extract`); never for a kind that has none to
        fill (the background: a room is one big cavity). ``unseen_inside``: over its own box
        (within the model's), space its views never saw empty is inside
        (:mod:`online.mapping.unseen`)."""
        from online.model.extract import extract_mesh

        if iid not in self.tracks:
            raise KeyError(f"object {iid} was never observed; known: {sorted(self.tracks)}")
        t = self.tracks[iid]
        box = self.object_box(iid) if grid is not None or unseen_inside else None
        known = t.seen_empty if unseen_inside else None
        if known is not None:
            lo, hi = box
            box = (np.maximum(lo, t.model.box_min), np.minimum(hi, t.model.box_max))
        mesh = extract_mesh(
            t.model,
            voxel=voxel,
            grid=grid,
            max_side=max_side,
            box=box,
            fill_cavities=fill_cavities and t.kind.fill_cavities,
            close_at_box=close_at_box,
            known=known,
        )
        return mesh.apply_transform(np.linalg.inv(t.T_model_world)) if len(mesh.vertices) else mesh

    # --- what a run reads back (the Mapper interface of :mod:`online.mapping.run`) ----------
    @property
    def maps_background(self) -> bool:
        """Whether it maps the background (``background.enabled``)."""
        return self.cfg.background.enabled

    def run_mesh(self, iid: int, mc):
        """Track ``iid``'s mesh at a run's :class:`~online.mapping.config.MeshConfig`."""
        t = self.tracks[iid]
        return self.mesh(iid, **t.kind.mesh_args(mc))

    def why_empty(self, iid: int, o: dict) -> str:
        """Why an observed track's mesh is empty (``o``: its log: frames, keyframes)."""
        t = self.tracks[iid]
        return (
            f"its model had {t.steps} optimisation step(s) over {len(o['frames'])} frame(s) "
            f"seen, {len(o['keyframes'])} keyframe(s): too few to learn its occupancy (map "
            "more frames or raise --steps-per-frame)"
        )

    def costs(self, iid: int) -> dict:
        """What track ``iid`` cost: steps, frames paused, distillation steps."""
        t = self.tracks[iid]
        return {
            "steps": t.steps,
            "frames_paused": t.frames_paused,
            "transfer_steps": t.transfer_steps,
            **({"prior_pixels_kept_out": t.carve_kept} if t.synthetic else {}),
            **({"merged_steps": {str(g): n for g, n in t.merged.items()}} if t.merged else {}),
        }

    def box(self, iid: int):
        """Track ``iid``'s model box now: (min xyz, max xyz) in the model's frame and
        ``T_world_box`` (4, 4), the model's frame in the world."""
        t = self.tracks[iid]
        lo, hi = (np.asarray(b, np.float64) for b in (t.model.box_min, t.model.box_max))
        return lo, hi, np.linalg.inv(t.T_model_world)

    def background_box(self):
        """The background model's final (min xyz, max xyz) box (given, or grown online), or
        None without a background track."""
        t = self.tracks.get(BACKGROUND)
        if t is None:
            return None
        return (np.asarray(t.model.box_min).tolist(), np.asarray(t.model.box_max).tolist())
