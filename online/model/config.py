"""Configs of the neural object model (:class:`ModelConfig`) and of its fitting (:class:`FitConfig`).

Defaults are the paper's (supplementary §3.1–3.2) where it gives a number, tiny-cuda-nn's
hash-grid defaults otherwise (see ``docs/model.md``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Backend = Literal["auto", "torch", "cpu", "cuda"]


def check_device_name(device: str) -> None:
    """ValueError unless ``device`` names auto, cpu, cuda or cuda:N (whether a GPU is there is
    checked where the device is used, so configs load on machines without one)."""
    import re

    if not isinstance(device, str) or not re.fullmatch(r"auto|cpu|cuda(:\d+)?", device):
        raise ValueError(f"device must be auto, cpu, cuda or cuda:N, got {device!r}")


@dataclass
class ModelConfig:
    """Architecture of one object model: two hash grids (shape, appearance) and two MLP heads."""

    n_levels: int = 16
    """Hash-grid levels L (per grid)."""
    n_features: int = 2
    """Features per level F (per grid); a grid outputs L·F features."""
    log2_table_size: int = 11
    """log2 of the entries per level T (at most 16 × 2 × 2^11 = 65,536 parameters per grid).
    With ``base_resolution`` 4 the 4 coarsest levels are dense and smaller (64, 216, 512, 1336
    entries), so a grid holds 2 × (2128 + 12 × 2048) = 53,408 parameters; the paper's "around
    65k" is tiny-cuda-nn's layout at base resolution 16 (all 16 levels hashed: 65,536), which
    did not converge here (``base_resolution``)."""
    base_resolution: int = 4
    """Coarsest level resolution N_min. Not tiny-cuda-nn's 16: with 2^11 entries a 16³ level is
    already hashed, and fits then get stuck with the whole box occupied; 4 keeps the 4 coarsest
    levels dense (collision-free), see docs/model.md."""
    per_level_scale: float = 1.4
    """Growth b between levels: scale_l = N_min · b^l − 1 (finest ≈ 4 · 1.4^15 ≈ 620)."""
    hidden: int = 32
    """Width of the MLP hidden layers."""
    occ_layers: int = 1
    """Hidden layers of the occupancy head (shape features → logit)."""
    color_layers: int = 1
    """Hidden layers of the colour head ([appearance, shape] features → RGB)."""
    color_uses_shape: bool = True
    """Feed the shape features to the colour head too (not only the appearance features)."""
    box_margin: float = 0.1
    """Margin added to the box extent: box = centre ± (1 + margin) · half extent (paper: 10 %)."""
    box_min_pad: float = 0.01
    """At least this much (metres) on each side of the box, so that flat objects get a volume."""
    occ_logit_scale: float = 10.0
    """o = sigmoid(scale · MLP_occ(h_s)) (vMAP / UNISURF multiply the raw output by 10): makes
    the occupancy move fast enough at the paper's small MLP learning rate."""
    occ_bias_init: float = -3.0
    """Initial bias of the occupancy logit: o ≈ sigmoid(−3) ≈ 0.05 everywhere at start, so that
    the transmittance of eq. (1) is not saturated (with o = 0.5 on 24 samples the mask-loss
    gradient would be ~0.5^23)."""
    init_scale: float = 1e-4
    """Hash-table entries start uniform in ±init_scale (tiny-cuda-nn)."""

    def __post_init__(self) -> None:
        """Every field in its bounds (a model file or library is checked against these before
        anything is allocated): 1 ≤ L ≤ 64, 1 ≤ F ≤ 32, 1 ≤ log2 T ≤ 24, N_min ≥ 2, b ≥ 1 with
        the finest scale N_min · b^(L−1) ≤ 2^20, 1 ≤ hidden ≤ 4096, 0 ≤ layers ≤ 32, and finite
        margins, scales and biases."""
        import math

        ints = (
            "n_levels",
            "n_features",
            "log2_table_size",
            "base_resolution",
            "hidden",
            "occ_layers",
            "color_layers",
        )
        for name in ints:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int):
                raise ValueError(f"{name} must be an integer, got {v!r}")
        if not (
            1 <= self.n_levels <= 64
            and 1 <= self.n_features <= 32
            and 1 <= self.log2_table_size <= 24
        ):
            raise ValueError(
                f"bad grid size: levels {self.n_levels} (1..64), features {self.n_features} "
                f"(1..32), log2 table {self.log2_table_size} (1..24)"
            )
        for name in (
            "per_level_scale",
            "box_margin",
            "box_min_pad",
            "occ_logit_scale",
            "occ_bias_init",
            "init_scale",
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
        if self.per_level_scale < 1.0 or self.base_resolution < 2:
            raise ValueError(
                f"per_level_scale must be ≥ 1 and base_resolution ≥ 2, got "
                f"{self.per_level_scale}, {self.base_resolution}"
            )
        finest = math.log2(self.base_resolution) + (self.n_levels - 1) * math.log2(
            self.per_level_scale
        )
        if finest > 20:
            raise ValueError(
                f"finest grid scale base_resolution · per_level_scale^(n_levels − 1) = "
                f"2^{finest:.1f} is beyond 2^20"
            )
        if not (
            1 <= self.hidden <= 4096 and 0 <= self.occ_layers <= 32 and 0 <= self.color_layers <= 32
        ):
            raise ValueError(
                f"bad MLP size: hidden {self.hidden} (1..4096), layers "
                f"{self.occ_layers}/{self.color_layers} (0..32)"
            )
        if self.box_margin < 0 or self.box_min_pad < 0 or self.occ_logit_scale <= 0:
            raise ValueError(
                f"box_margin, box_min_pad must be ≥ 0 and occ_logit_scale > 0, got "
                f"{self.box_margin}, {self.box_min_pad}, {self.occ_logit_scale}"
            )


@dataclass
class FitConfig:
    """Fitting one (or K stacked) object model(s) to RGB-D views (paper: library fitting)."""

    steps: int = 500
    """Optimisation steps (paper: 500 for library objects)."""
    rays: int = 9600
    """Rays per step and object, drawn from all views (paper: 9600)."""
    masked_fraction: float = 0.75
    """Share of the rays drawn among object pixels (mask 1); the others among box pixels with mask 0."""
    n_surface: int = 13
    """Points per object ray drawn from N(D(u), σ) (paper: 13)."""
    n_near: int = 1
    """Points per object ray drawn uniformly between the box entry and D(u) − 3σ (paper: 1)."""
    n_free: int = 24
    """Points per mask-0 ray, stratified uniformly on its empty segment (``free_space``). The
    paper gives 24 uniform points for synthesized views and 14 per ray of the current views;
    priorlib's default gives mask-0 rays the 24 (the paper profile: 14)."""
    n_synthetic: int = 24
    """Points per ray of a view synthesized from a prior, stratified uniformly in the box
    (paper: 24)."""
    free_space: Literal["box", "to_depth"] = "box"
    """Where a mask-0 ray is empty. ``box``: on its whole box segment [t_near, t_far], even
    behind another object occluding this one. ``to_depth`` (vMAP's rule: its other-object
    pixels are sampled up to their depth + ``other_eps`` with an opacity target 0): a ray with
    measured depth D is empty on [t_near, min(t_far, D + free_margin)] only — what lies behind
    the occluder is unknown — and one whose D + free_margin ≤ t_near (an occluder in front of
    the whole box) is not drawn; rays without depth stay box-long."""
    free_margin: float = 0.05
    """Metres behind a mask-0 ray's depth still taken as empty under ``to_depth`` (vMAP's
    ``other_eps``: 5 cm)."""
    sigma: float = 0.05 / 3.0
    """σ of the surface samples in metres (paper: 3σ = 5 cm on Replica)."""
    lr_grid: float = 5e-3
    """AdamW learning rate of the hash grids (paper)."""
    lr_mlp: float = 3.5e-4
    """AdamW learning rate of the MLP heads (paper)."""
    weight_decay: float = 0.1
    """AdamW weight decay of all parameters (paper)."""
    w_color: float = 5.0
    """Weight of the colour loss (eq. 4; vMAP's default)."""
    w_depth: float = 1.0
    """Weight of the depth loss (eq. 5; vMAP's default)."""
    w_mask: float = 10.0
    """Weight of the mask loss (eq. 6; vMAP's default)."""
    loss_mean: Literal["rays", "masked"] = "rays"
    """What the colour and depth losses (eqs. 4, 5) are averaged over: ``rays``, all of an
    object's rays of the step (mask-0 ones add 0); ``masked``, its mask-1 rays only, as vMAP
    (``reduce_batch_loss`` with its masks), whose weights 5 / 1 / 10 these are. The paper does
    not say; with 75 % masked rays ``rays`` is ``masked`` at 0.75× the colour and depth
    weights. The mask loss (eq. 6) is averaged over all rays either way."""
    var_eps: float = 1e-4
    """Added to sqrt(V̂) in eq. 5 (the variance itself is detached, as in vMAP)."""
    holdout_views: int = 2
    """Views kept out of fitting to report the held-out depth error (0: none)."""
    eval_pixels: int = 4096
    """Pixels per held-out view (object and mask-0 pixels alike) rendered for the report."""
    eval_samples: int = 128
    """Points per ray, uniform in the box, when rendering held-out views (no depth is given)."""
    seed: int = 0
    """Seed of the initialisation and of the ray sampling."""
    backend: Backend = "auto"
    """Hash-grid implementation: auto (cuda on GPU, else the fast CPU path), torch, cpu, cuda."""
    device: str = "auto"
    """Torch device: auto (cuda when available), cpu, cuda, cuda:1 ..."""
    batch_chunk: int = 0
    """Objects per forward/backward pass when fitting K at once (0: all on a GPU, on the CPU as
    many as fit in ``cpu_chunk_points``); always one optimiser step for all K."""
    cpu_chunk_points: int = 200_000
    """Points per pass on the CPU when ``batch_chunk`` is 0 (paper settings: 158k per object)."""
    threads: int = 0
    """Torch CPU threads (0: leave torch's setting)."""
    log_every: int = 10
    """Record the loss every this many steps in the report."""

    def __post_init__(self) -> None:
        """Every value finite and in its range before any work (issue 27: a learning rate of
        1e4 or ``.nan`` fitted NaN models that were indexed): learning rates in (0, 1], weight
        decay in [0, 1], loss weights in [0, 1e4], σ in (0, 1] m, ``var_eps`` in (0, 1]."""
        import math

        for name, v in vars(self).items():
            if isinstance(v, float) and not math.isfinite(v):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
        for name, lo, hi, open_lo in (
            ("lr_grid", 0.0, 1.0, True),
            ("lr_mlp", 0.0, 1.0, True),
            ("weight_decay", 0.0, 1.0, False),
            ("w_color", 0.0, 1e4, False),
            ("w_depth", 0.0, 1e4, False),
            ("w_mask", 0.0, 1e4, False),
            ("var_eps", 0.0, 1.0, True),
            ("sigma", 0.0, 1.0, True),
            ("free_margin", 0.0, 10.0, False),
        ):
            v = getattr(self, name)
            if not (lo < v <= hi if open_lo else lo <= v <= hi):
                raise ValueError(
                    f"{name} must be in {'(' if open_lo else '['}{lo:g}, {hi:g}], got {v!r}"
                )
        if self.loss_mean not in ("rays", "masked"):
            raise ValueError(f"loss_mean must be rays or masked, got {self.loss_mean!r}")
        if self.threads < 0 or self.log_every < 1 or self.holdout_views < 0:
            raise ValueError(
                f"need threads >= 0, log_every >= 1 and holdout_views >= 0, got "
                f"{self.threads}, {self.log_every}, {self.holdout_views}"
            )
        if self.steps < 0 or self.rays < 1:
            raise ValueError(f"steps must be ≥ 0 and rays ≥ 1, got {self.steps}, {self.rays}")
        if not 0.0 < self.masked_fraction <= 1.0:
            raise ValueError(f"masked_fraction must be in (0, 1], got {self.masked_fraction}")
        if self.free_margin < 0 or self.n_synthetic < 1:
            raise ValueError(
                f"need free_margin >= 0 and n_synthetic >= 1, got "
                f"{self.free_margin}, {self.n_synthetic}"
            )
        if self.n_surface < 1 or self.n_near < 0 or self.n_free < 1:
            raise ValueError(
                f"bad samples per ray: surface {self.n_surface}, near {self.n_near}, free {self.n_free}"
            )
        if self.sigma <= 0:
            raise ValueError(f"sigma must be > 0, got {self.sigma}")
        from online.configs import check_bounds

        check_bounds(
            "fit",
            self,
            steps=(0, 10_000_000),
            rays=(1, 1 << 20),
            n_surface=(1, 1024),
            n_near=(0, 1024),
            n_free=(1, 1024),
            n_synthetic=(1, 1024),
            holdout_views=(0, 1000),
            eval_pixels=(1, 1 << 22),
            eval_samples=(1, 4096),
            batch_chunk=(0, 4096),
            cpu_chunk_points=(1, 1 << 27),
            threads=(0, 1024),
            log_every=(1, 10_000_000),
        )
        check_device_name(self.device)

    @property
    def rays_masked(self) -> int:
        """Object rays per step: round(rays · masked_fraction), at least 1."""
        return max(1, int(round(self.rays * self.masked_fraction)))

    @property
    def rays_free(self) -> int:
        """Mask-0 rays per step: rays − rays_masked."""
        return self.rays - self.rays_masked
