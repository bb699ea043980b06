"""The settings of :class:`online.mapper.ObjectMapper` (one dataclass, every field documented;
the mapper's module docstring gives the rules they set)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from online.model.background_mlp import VmapBackgroundConfig
from online.model.config import FitConfig, ModelConfig
from online.model.optim import LrDecay


@dataclass
class MapperConfig:
    """Online mapping settings (defaults: the paper's / vMAP's)."""

    keyframe_every: int = 25
    """Every n-th frame is a keyframe for the objects it shows (vMAP: 25)."""
    keyframe_count: Literal["frame", "object"] = "frame"
    """What ``keyframe_every`` counts. ``frame``: frame f of the stream is a keyframe for the
    objects it shows when f % n = 0 (and an object's first observation is one). ``object``
    (vMAP): an object's k-th observation (k = 0, 1, ...) is a keyframe when k % n = 0, so an
    object seen in frames 7, 9, 40, ... keyframes its 1st, 26th, 51st ... view."""
    max_keyframes: int = 20
    """Keyframes kept per object (vMAP: 20)."""
    keyframe_prune: Literal["oldest", "random"] = "oldest"
    """Which keyframe goes when more than ``max_keyframes`` are kept. ``oldest``: the oldest
    but the first; ``random`` (vMAP): one drawn uniformly among all but the two newest (the
    first too), with the track's seeded generator."""
    steps_per_frame: int = 3
    """Optimisation steps per frame, all objects at once (paper: 3)."""
    keyframes_per_step: int = 6
    """Views each object draws its rays from per step: the current one + random keyframes."""
    batch: int = 0
    """Objects per stacked step; 0 = auto: all of them on a GPU, one at a time on the CPU
    (measured there: stacking gains nothing, ``benchmarks/mapper.py``). Results do not depend
    on it (each object has its own samplers and optimiser state)."""
    min_pixels: int = 100
    """Pixels with depth an instance needs in a frame to count as observed (paper: 100)."""
    box_growth: float = 1.5
    """A new track's model box: the observed box (with margin) scaled by this about its centre."""
    regrow_fraction: float = 0.05
    """Give a track a larger box when more than this fraction of points is outside."""
    transfer_steps: int = 100
    """Steps distilling the old model into the new box's (:mod:`online.model.transfer`) when a
    box grows, at most as many as the old model has taken (a model k steps old holds what k
    steps put in: a box outgrown in its first frames costs a few steps, not this many);
    0 restarts from scratch."""
    ignore_ids: tuple[int, ...] = (0,)
    """Instance ids that are not objects (no label, background)."""
    background: bool = False
    """Also map the background — the pixels of ``ignore_ids`` — with one more model
    (``background_kind``), a track of id ``BACKGROUND``."""
    background_box: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    """(min xyz, max xyz) world box of the background model (vMAP: a bound per scene); pixels
    beyond it are not used by the hash-grid background (vMAP's uses every pixel and is meshed
    in this box). None: from its first observation, restarted when outgrown (vMAP's: the
    bounds of every background point seen)."""
    background_keyframe_every: int = 50
    """Keyframe interval of the background (vMAP: 50)."""
    background_model: ModelConfig = field(
        default_factory=lambda: ModelConfig(log2_table_size=16, hidden=64)
    )
    """The background's architecture with ``background_kind="hashgrid"``: the object model
    with 2^16 entries per level (a room)."""
    background_kind: Literal["hashgrid", "vmap_mlp"] = "hashgrid"
    """The background's model. ``hashgrid``: ``background_model``, fitted like an object (its
    rays, sampling, losses, ``steps_per_frame``); object pixels are neither surface nor empty
    space for it. ``vmap_mlp`` (vMAP's, the paper's): o(p) = sigmoid(10 · MLP(γ(p / s))) with
    γ vMAP's sines of 21 axes at 2^0 … 2^5 (:mod:`online.model.background_mlp`), vMAP's rays,
    bins and loss, ``background_mlp.iters_per_frame`` AdamW iterations per frame; object pixels
    are empty for it up to their depth + 5 cm (vMAP's other pixels)."""
    background_mlp: VmapBackgroundConfig = field(default_factory=VmapBackgroundConfig)
    """vMAP's background model and fit (``background_kind="vmap_mlp"``; vMAP's Replica values,
    ScanNet: ``scale`` 10)."""
    pause: bool = True
    """Pause objects not observed in the current frame once they have had ``pause_steps``
    steps on their current keyframe set and ``pause_min_steps`` in all
    (:mod:`online.pausing`); they resume when observed again. On: at B = 0, S = 400 with the
    default ``lr_decay``, ``benchmarks/mapper_scale.py`` measured the whole objects' accuracy
    and completion within 0.05 cm of a run without pausing on a 2000-frame walk past 44
    objects at 4.4× and 4.2× fewer CPU seconds (two mapper seeds; docs/mapper.md). The paper
    steps every object every frame (its profiles set it off)."""
    pause_steps: int = 0
    """B of the pause criterion: an unobserved object pauses once n ≥ B (and s ≥ S), n = steps
    taken since its keyframe set last changed (a keyframe, a box restart, a prior; steps in
    view count). 0 (default): as soon as it is not observed, once s ≥ S — with ``lr_decay``
    an object has settled by then (B = 50 / 100 measured: no better, 3.9× / 3.5×)."""
    pause_min_steps: int = 400
    """S of the pause criterion: an unobserved object pauses only once it has taken at least
    S steps in all — one that leaves view soon after it was first seen keeps going until it
    has (measured at constant learning rates: B = 100 alone cost 0.10 / 0.16 cm on the
    600-frame walk, whose objects leave view after ~100 steps; with S = 400, 0.05 / 0.04 cm).
    0: the budget alone."""
    pause_window: int = 15
    """N of the optional plateau test: mean loss L₁ of the last N unobserved steps against
    the mean L₀ of the N before."""
    pause_tol: float = 0.0
    """Also pause when L₀ − L₁ < ``pause_tol`` · L₀ (after at least 2 N unobserved steps);
    0 (default): the budget alone (the loss is too noisy at few rays, :mod:`online.pausing`)."""
    lr_decay: LrDecay = field(default_factory=lambda: LrDecay(3.0, 0.5, 800, 400))
    """The objects' learning rates (``fit.lr_grid``, ``fit.lr_mlp``) times f(s) of each
    object's own optimiser step s (:class:`online.model.optim.LrDecay`: ``start`` up to step
    ``hold``, then log-linear to ``end`` at step ``hold + steps``; s restarts with a new box).
    Not the background's, nor that of an object started from a prior (already trained: the
    paper's constant rates). Default: 3× up to step 400, 0.5× from step 1200 — an object
    settles in fewer steps and then stops drifting, so pausing it loses less
    (``benchmarks/pause_convergence.py``, ``benchmarks/mapper_scale.py``; docs/mapper.md). The
    paper's rates are constant (its profiles: start 1, end 1)."""
    seed: int = 0
    """Seed of the models' initialisation and of the ray sampling."""
    fill_cavities: bool = True
    """Fill enclosed empty space of an object's occupancy before marching cubes
    (:mod:`online.model.extract`; the background never). The paper disables all mesh
    post-processing (its profile ``workflows/paper-map.yaml`` sets false)."""
    model: ModelConfig = field(default_factory=ModelConfig)
    """The object model (the library's)."""
    fit: FitConfig = field(default_factory=lambda: FitConfig(holdout_views=0))
    """Rays per step, sampling, losses, learning rates, backend, device (the library fit's)."""
