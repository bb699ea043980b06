"""What is mapped: a :class:`Track` (one object's or the background's state) and the kinds of
track behind one interface, :class:`TrackKind` — how tracks of the kind are found in a frame
(``observe``), how an observation becomes rays (``pool``), how a new model is made
(``new_model``), how the kind's tracks are stepped (``step``) and meshed. The mapper's loop
(:mod:`online.mapping.mapper`) calls these and never asks which kind it holds.

Kinds: :class:`Objects` (one hash-grid model per instance id; priors), :class:`HashGridBackground`
(the object model with larger tables for the pixels of the ignored ids) and
:class:`VmapBackground` (vMAP's MLP background, its own rays and optimiser). A new kind is a
subclass here and one line in :func:`kinds_for`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np
import torch

from online.camera import backproject_depth
from online.ids import BACKGROUND
from online.mapping import rays
from online.mapping.pausing import PauseState
from online.mapping.unseen import SeenEmpty
from online.model.background_mlp import BackgroundMLP
from online.model.field import ObjectModel, box_from_points
from online.model.optim import LrDecay, ObjectOptState, StackedAdamW
from online.model.sampling import RayPool
from online.views import ViewSet, to_uint8

__all__ = [
    "Background",
    "HashGridBackground",
    "Objects",
    "Observation",
    "Track",
    "TrackKind",
    "VmapBackground",
    "kinds_for",
]


@dataclass
class Observation:
    """One checked frame: colour (H, W, 3), z-depth (H, W) in metres, instance ids (H, W),
    K (3, 3), T_world_cam (4, 4)."""

    color: np.ndarray
    depth: np.ndarray
    instances: np.ndarray
    K: np.ndarray
    T_world_cam: np.ndarray


@dataclass
class Track:
    """One object (or the background) being mapped."""

    id: int
    model: ObjectModel
    opt: ObjectOptState
    keyframes: list[tuple[ViewSet, RayPool]]
    first_frame: int
    rng: np.random.Generator
    """Its own ray / keyframe sampler (seed, id): a track's fit does not depend on the others."""
    gen: torch.Generator
    """Its own point sampler (seed, id)."""
    kind: TrackKind | None = None
    """What kind of track it is (how it is observed, stepped and meshed)."""
    frames_seen: int = 0
    restarts: int = 0
    T_model_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    """World → the model's frame: identity, or the inverse registration of a library prior."""
    synthetic: list[RayPool] = field(default_factory=list)
    """Ray pools of the views synthesized from the prior (its frame), empty without one."""
    seen_empty: SeenEmpty | None = None
    """What its views saw empty (``unseen_inside``; :mod:`online.mapping.unseen`)."""
    carve_kept: int = 0
    """Synthesized pixels left out because the object's keyframes saw a surface their rays
    would carve (``MapperConfig.prior_keeps_real``)."""
    seen_box: tuple[np.ndarray, np.ndarray] | None = None
    """(min xyz, max xyz) world bounds of every point it was observed with, for meshes on the
    object's own box (:meth:`TrackKind.own_box`)."""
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
    pausing: PauseState = field(default_factory=PauseState)
    """Its pause criterion's state (:mod:`online.mapping.pausing`)."""
    merged: dict[int, int] = field(default_factory=dict)
    """Tracks merged into it (``--associate`` found them the same object): id → the steps its
    model had taken (:meth:`~online.mapping.trackedits.TrackEdits.merge`)."""

    def optimiser_state(self) -> ObjectOptState:
        """Its AdamW state (step count and moments), wherever it is kept."""
        return self.solo.states()[0] if self.solo is not None else self.opt

    def reset_optimiser(self) -> None:
        """A fresh AdamW state (a new model: box update, prior)."""
        self.opt, self.solo = ObjectOptState(), None

    def see(self, pts: np.ndarray) -> None:
        """Grow :attr:`seen_box` by observed world points (N, 3)."""
        lo, hi = pts.min(0), pts.max(0)
        if self.seen_box is not None:
            lo, hi = np.minimum(lo, self.seen_box[0]), np.maximum(hi, self.seen_box[1])
        self.seen_box = (lo, hi)


class TrackKind(ABC):
    """A kind of track (module docstring). ``mapper`` is the
    :class:`~online.mapping.mapper.ObjectMapper` whose tracks these are."""

    fill_cavities: bool = True
    """Whether its meshes may have enclosed empty space filled (a room is one big cavity)."""
    takes_priors: bool = False
    """Whether library priors are tried for its tracks."""

    def __init__(self, cfg):
        self.cfg = cfg

    @abstractmethod
    def observe(self, mapper, obs: Observation, rep: dict, current: dict) -> None:
        """Find this kind's tracks in a frame and hand each observation to
        :meth:`ObjectMapper.observe`."""

    @abstractmethod
    def new_model(self, mapper, pts: np.ndarray, iid: int):
        """A new model for track ``iid`` around observed world points (N, 3)."""

    def pool(self, mapper, track: Track, view: ViewSet):
        """What a step draws this observation's rays from: a :class:`RayPool` in its box."""
        return mapper.ray_pool(view, track.model.box_min, track.model.box_max)

    def lr_decay(self) -> LrDecay:
        """The learning-rate schedule of its tracks from scratch."""
        return LrDecay()

    @abstractmethod
    def step(self, mapper, tracks: list[Track], current: dict) -> dict[int, float]:
        """``steps_per_frame`` steps of ``tracks`` (its live ones); their last losses."""

    def own_box(self, track: Track) -> tuple[np.ndarray, np.ndarray]:
        """The box meshes on ``--grid`` span: its model's."""
        return track.model.box_min.copy(), track.model.box_max.copy()

    @abstractmethod
    def mesh_args(self, mc) -> dict:
        """:meth:`ObjectMapper.mesh`'s arguments for a run's
        :class:`~online.mapping.config.MeshConfig` ``mc``."""


class Objects(TrackKind):
    """One hash-grid model per instance id (but ``ignore_ids``) with ``min_pixels`` pixels with
    depth; boxes grow, priors start them."""

    takes_priors = True

    def observe(self, mapper, obs, rep, current) -> None:
        depth, instances = obs.depth, obs.instances
        for iid in np.unique(instances):
            iid = int(iid)
            inst_mask = instances == iid
            m = inst_mask & (depth > 0)
            if iid in self.cfg.ignore_ids or m.sum() < self.cfg.min_pixels:
                continue
            pts = backproject_depth(np.where(m, depth, 0.0), obs.K, obs.T_world_cam)
            track = mapper.track_for(iid, pts, rep, self)
            track.see(pts)
            T_obj = track.T_model_world @ np.asarray(obs.T_world_cam, np.float64)
            view = rays.crop_view(obs.color, depth, inst_mask, obs.K, T_obj, track.model)
            mapper.observe(track, view, self.cfg.keyframes.every, rep, current)

    def new_model(self, mapper, pts, iid):
        return mapper.grown_model(pts, self.cfg.model)

    def lr_decay(self) -> LrDecay:
        return self.cfg.lr_decay

    def step(self, mapper, tracks, current):
        objs = [t for t in tracks if t.synthetic] + [t for t in tracks if not t.synthetic]
        b = self.cfg.batch or (len(objs) if mapper.device.type == "cuda" else 1)
        losses = {}
        for i in range(0, len(objs), max(1, b)):
            losses.update(mapper.optimise_stack(objs[i : i + max(1, b)], current))
        return losses

    def mesh_args(self, mc) -> dict:
        return {
            "voxel": mc.voxel,
            "grid": mc.grid,
            "max_side": mc.max_side,
            "fill_cavities": self.cfg.fill_cavities,
            "close_at_box": self.cfg.close_at_box,
            "unseen_inside": self.cfg.unseen_inside,
        }

    def own_box(self, track):
        """The bounds of every point it was observed with, with the model's margin (``centre ±
        (1 + 10 %) · half extent``, :func:`~online.model.field.box_from_points`), not grown by
        ``box_growth``; a prior's is its model's box."""
        if track.synthetic or track.seen_box is None:
            return super().own_box(track)
        return box_from_points(np.stack(track.seen_box), track.model.cfg)


class Background(TrackKind):
    """What the kinds of background share: meshed at ``mesh.background_voxel``, never filled."""

    fill_cavities = False

    def mesh_args(self, mc) -> dict:
        return {"voxel": mc.background_voxel, "max_side": mc.max_side}


class HashGridBackground(Background):
    """The pixels of ``ignore_ids`` with depth (inside ``background.box``, if given) as one
    track of id ``BACKGROUND``: the object model with ``background.model``'s tables, fitted
    like an object in a stack of its own; object pixels are neither surface nor empty space."""

    def observe(self, mapper, obs, rep, current) -> None:
        bc = self.cfg.background
        bg = np.isin(obs.instances, self.cfg.ignore_ids) & (obs.depth > 0)
        pts = backproject_depth(np.where(bg, obs.depth, 0.0), obs.K, obs.T_world_cam)
        if bc.box is not None:
            lo, hi = (np.asarray(b, np.float64) for b in bc.box)
            inside = ((pts >= lo) & (pts <= hi)).all(1)
            bg.reshape(-1)[np.flatnonzero(bg.reshape(-1))[~inside]] = False
            pts = pts[inside]
        if len(pts) < self.cfg.min_pixels:
            return
        track = mapper.track_for(BACKGROUND, pts, rep, self)
        view = rays.crop_view(
            obs.color,
            np.where(bg, obs.depth, 0.0),
            np.ones_like(bg),
            obs.K,
            np.asarray(obs.T_world_cam, np.float64),
            track.model,
        )
        mapper.observe(track, view, bc.keyframe_every, rep, current)

    def new_model(self, mapper, pts, iid):
        box = self.cfg.background.box
        if box is None:
            return mapper.grown_model(pts, self.cfg.background.model)
        lo, hi = (np.asarray(b, np.float64) for b in box)
        return mapper.model_in(self.cfg.background.model, lo, hi)

    def step(self, mapper, tracks, current):
        return mapper.optimise_stack(tracks, current)


class VmapBackground(Background):
    """vMAP's background (``background.kind: vmap_mlp``): the whole frame when it has
    ``min_pixels`` background pixels with depth (``mask``: its background pixels), its MLP
    fitted by its own ``iters_per_frame`` iterations; the mesh box is the given
    ``background.box`` or the bounds of every background point seen so far."""

    def observe(self, mapper, obs, rep, current) -> None:
        bc = self.cfg.background
        bg = np.isin(obs.instances, self.cfg.ignore_ids)
        pts = backproject_depth(
            np.where(bg & (obs.depth > 0), obs.depth, 0.0), obs.K, obs.T_world_cam
        )
        if len(pts) < self.cfg.min_pixels:
            return
        t = mapper.tracks.get(BACKGROUND)
        if t is None:
            rep["new"].append(BACKGROUND)
            t = mapper.start(BACKGROUND, self.new_model(mapper, pts, BACKGROUND), self)
        t.see(pts)
        if bc.box is not None:
            t.model.box_min, t.model.box_max = (np.asarray(b, np.float64).copy() for b in bc.box)
        else:
            t.model.set_box(*t.seen_box)
        view = ViewSet(
            color=to_uint8(np.asarray(obs.color))[None],
            depth=np.asarray(obs.depth, np.float32)[None],
            mask=bg[None],
            K=np.asarray(obs.K, np.float64)[None],
            T_world_cam=np.asarray(obs.T_world_cam, np.float64)[None],
        )
        mapper.observe(t, view, bc.keyframe_every, rep, current)

    def new_model(self, mapper, pts, iid):
        seed = int(np.random.SeedSequence([self.cfg.seed, 2**32 - 1]).generate_state(1)[0])
        model = BackgroundMLP(self.cfg.background.mlp, pts.min(0), pts.max(0), seed=seed)
        return model.to(mapper.device)

    def pool(self, mapper, track, view):
        """The view itself: it draws from whole images."""
        return view

    def step(self, mapper, tracks, current):
        """``background.mlp.iters_per_frame`` iterations over its keyframes and the current
        view (the newest last), as the pause criterion's history too."""
        if self.cfg.steps_per_frame == 0:
            return {}
        (t,) = tracks
        views = [v for v, _ in t.keyframes]
        cur = current.get(t.id)
        if cur is not None and not any(v is cur for v in views):
            views.append(cur)
        hist = t.model.fit_frame(views, t.gen)
        t.steps += len(hist)
        t.pausing.record(list(hist), t.id in current, self.cfg.pause.window)
        return {t.id: hist[-1]}


BACKGROUND_KINDS = {"hashgrid": HashGridBackground, "vmap_mlp": VmapBackground}
"""``background.kind`` → its :class:`TrackKind`."""


def kinds_for(cfg) -> list[TrackKind]:
    """The kinds of track a :class:`~online.mapping.config.MapperConfig` maps, in the order
    they are observed and stepped: the objects, then the background (``background.enabled``)."""
    out: list[TrackKind] = [Objects(cfg)]
    if cfg.background.enabled:
        out.append(BACKGROUND_KINDS[cfg.background.kind](cfg))
    return out
