"""vMAP's background model: one MLP over a fixed positional encoding of world points.

The paper "reuses vMAP's background model" with vMAP's parameters (kxhit/vMAP: ``model.py``
``OccupancyMap``, ``embedding.py`` ``UniDirsEmbed``, ``vmap.py`` ``sample_3d_points``,
``loss.py`` ``step_batch_loss``, ``configs/*/config_*_vMAP.json``). A world point p (metres;
vMAP's background centre is the world origin) is encoded as

    x = p / s                                   (s: ``scale``, vMAP's bg_scale: 5 Replica, 10 ScanNet)
    γ(p) = [x, sin(π 2^0 Dx), sin(π 2^1 Dx), …, sin(π 2^F Dx)] ∈ R^{3 + 21 (F + 1)}

with D (21, 3) the 21 axes of the icosahedron and the icosidodecahedron (:func:`unidirections`;
learned with the network, as vMAP's ``B_layer``) and F = ``n_unidir_funcs`` (5). The network,
hidden width h (vMAP's ``hidden_feature_size_bg``: 128), ReLU after every hidden layer:

    γ_g = γ[: 3 + 21 (G + 1)]    (G = ``geometry_funcs`` = 3: frequencies 2^0 … 2^3, 87 values)
    γ_c = γ[3 + 21 (G + 1) :]    (the higher frequencies 2^4, 2^5: 42 values)
    a = ReLU(W1 γ_g);  a = ReLU(W2 a);  a = ReLU(W3 [a, γ_g]);  a = ReLU(W4 a)
    o(p) = sigmoid(10 · w_o·a)                       (occupancy; ``occupancy_scale`` 10)
    c(p) = sigmoid(W_c2 ReLU(W_c1 [a, γ_c]))         (colour in [0, 1]³)

Parameters (h = 128): 87·h+h, h·h+h, (h+87)·h+h, h·h+h, h+1, (h+42)·h+h, 3h+3 = 94,340, plus
the 63 direction entries: 94,403 (:func:`count_parameters`).

Rays (per frame, as vMAP): ``iters_per_frame`` (20) · ``window`` (10) − 2 views drawn at random
among the stored ones and the two newest appended, each giving ``rays / window`` (120) pixels
uniformly over the whole image; iteration i uses views i·window … (i+1)·window − 1 (1200 rays).
Points along a ray with measured z-depth d (``n_bins_cam2surface`` + ``n_bins`` = 5 + 9):

    5 stratified in [0, d − ε]                                   (ε = ``surface_eps``, 0.1 m)
    background pixel: 9 sorted draws d + clip(N(0, (ε/3)²), −ε, ε)
    object pixel:     9 stratified in [d − ε, d + ε_o]          (ε_o = ``other_eps``, 5 cm)
    no depth:         14 stratified in [0, max d of the frame's draw]

Object pixels are "other" pixels for the background, as vMAP treats them: their rays must stay
empty up to their depth + 5 cm (the background is free behind them). Loss per iteration, with
w_i = o_i ∏_{j<i} (1 − o_j + 1e-10), D = Σ w_i z_i, V = Σ w_i (z_i − D)² (no gradient),
C = Σ w_i c_i, O = Σ w_i, b the background pixels, v those with depth, a all:

    L = mean_{b∩v} |D − d| / (√V + 1e-4) + 5 · mean_b Σ_rgb |C − c| + 10 · mean_a |O − [b]|

(vMAP's pixels of unknown state, label −1, do not occur in priorlib's inputs.) AdamW, lr 1e-3,
weight decay 0.013 on every parameter, ``iters_per_frame`` (20) iterations per frame.

Not vMAP's: the mesh box is axis-aligned (the given ``background_box`` or the bounds of every
background point seen, divided by vMAP's ``bound_extent`` 0.995 about the centre; vMAP meshes
an oriented box of its keyframes' points), meshed like the objects (:mod:`online.model.extract`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

__all__ = [
    "BackgroundMLP",
    "VmapBackgroundConfig",
    "count_parameters",
    "unidirections",
    "vmap_bins",
    "vmap_loss",
]


@dataclass
class VmapBackgroundConfig:
    """vMAP's background model and its fitting (``configs/Replica/config_replica_room0_vMAP.json``;
    the module docstring has the formulas)."""

    hidden: int = 128
    """Hidden width h of every layer (vMAP: hidden_feature_size_bg 128; its objects: 32)."""
    n_unidir_funcs: int = 5
    """F: sines at frequencies π·2^0 … π·2^F of the 21 projections (vMAP: 5, so 6 bands)."""
    geometry_funcs: int = 3
    """G: bands 2^0 … 2^G feed the occupancy trunk, the rest only the colour head (vMAP: the
    first 21·(3+1)+3 = 87 encoding values)."""
    scale: float = 5.0
    """s: points are divided by s before encoding (vMAP's bg_scale: Replica 5, ScanNet 10)."""
    occupancy_scale: float = 10.0
    """o = sigmoid(occupancy_scale · raw) (vMAP: 10, as UNISURF)."""
    lr: float = 1e-3
    """AdamW learning rate of every parameter (vMAP: 1e-3)."""
    weight_decay: float = 0.013
    """AdamW weight decay of every parameter (vMAP: 0.013)."""
    iters_per_frame: int = 20
    """Optimisation iterations of the background per frame (vMAP: iters_per_frame 20)."""
    rays: int = 1200
    """Rays per iteration (vMAP: n_per_optim_bg 1200)."""
    window: int = 10
    """Views per iteration, ``rays // window`` pixels each (vMAP: window_size_bg 10)."""
    n_bins_cam2surface: int = 5
    """Stratified points between the camera and d − ε (vMAP: n_bins_cam2surface_bg 5)."""
    n_bins: int = 9
    """Points about the measured depth (vMAP: n_bins 9)."""
    surface_eps: float = 0.1
    """ε in metres: the surface band half width (vMAP: surface_eps 0.1)."""
    other_eps: float = 0.05
    """ε_o in metres: an object pixel's ray is empty up to its depth + ε_o (vMAP: other_eps)."""
    color_scaling: float = 5.0
    """Weight of the colour loss (vMAP: 5)."""
    opacity_scaling: float = 10.0
    """Weight of the opacity loss (vMAP: 10)."""
    bound_extent: float = 0.995
    """The mesh box: the seen bounds' half extent / bound_extent about their centre (vMAP's
    background: 0.995)."""

    def __post_init__(self) -> None:
        ints = (self.hidden, self.iters_per_frame, self.window, self.n_bins, self.n_unidir_funcs)
        if min(ints) < 1 or self.n_bins_cam2surface < 0 or self.rays < self.window:
            raise ValueError(
                f"hidden, iters_per_frame, window, n_bins, n_unidir_funcs >= 1, "
                f"n_bins_cam2surface >= 0, rays >= window needed, got {ints}, "
                f"{self.n_bins_cam2surface}, {self.rays}"
            )
        if not 0 <= self.geometry_funcs < self.n_unidir_funcs:
            raise ValueError(
                f"geometry_funcs must be in [0, n_unidir_funcs), got "
                f"{self.geometry_funcs} with n_unidir_funcs {self.n_unidir_funcs}"
            )
        if not (
            self.scale > 0
            and self.lr > 0
            and self.weight_decay >= 0
            and self.surface_eps > 0
            and self.other_eps >= 0
            and 0 < self.bound_extent <= 1
        ):
            raise ValueError(
                "scale, lr, surface_eps > 0, weight_decay, other_eps >= 0 and "
                f"bound_extent in (0, 1] needed, got {self}"
            )


def unidirections() -> np.ndarray:
    """The 21 axes (unit vectors, one per antipodal pair) of vMAP's encoding: the 6 axes
    through the icosahedron's vertices, cyclic permutations of (0, ±1, φ)/√(1 + φ²), and the
    15 through the icosidodecahedron's, cyclic permutations of (1, 0, 0) and of
    (φ/2, ±1/2, ±1/(2φ)), φ = (1 + √5)/2. vMAP lists the same 21 axes as numbers, in another
    order and with other signs (sin is odd: a sign flips the features, which the first layer
    absorbs). Returns (21, 3) float64."""
    phi = (1 + math.sqrt(5)) / 2
    base = [np.array([0.0, s, phi]) / math.sqrt(1 + phi * phi) for s in (1.0, -1.0)]
    base += [np.array([1.0, 0.0, 0.0])]
    base += [np.array([phi / 2, a / 2, b / (2 * phi)]) for a in (1.0, -1.0) for b in (1.0, -1.0)]
    dirs = [np.roll(v, k) for v in base for k in range(3)]
    return np.stack(dirs)


def count_parameters(cfg: VmapBackgroundConfig) -> int:
    """The hand count of the module docstring: trunk, occupancy and colour heads (weights and
    biases) and the 21 × 3 directions."""
    h = cfg.hidden
    n_g = 3 + 21 * (cfg.geometry_funcs + 1)
    n_c = 21 * (cfg.n_unidir_funcs - cfg.geometry_funcs)
    trunk = (n_g * h + h) + (h * h + h) + ((h + n_g) * h + h) + (h * h + h)
    return trunk + (h + 1) + ((h + n_c) * h + h) + (3 * h + 3) + 21 * 3


class BackgroundMLP(nn.Module):
    """vMAP's background network (module docstring) with the mesh box and the AdamW optimiser
    of its fit; :func:`online.model.extract.extract_mesh` meshes it like an object model
    (``box_min``, ``box_max``, ``device``, :meth:`occupancy`, :meth:`color`)."""

    def __init__(self, cfg: VmapBackgroundConfig, box_min, box_max, seed: int = 0):
        super().__init__()
        self.cfg = cfg
        g = torch.Generator().manual_seed(int(seed))
        h = cfg.hidden
        self.n_geometry = 3 + 21 * (cfg.geometry_funcs + 1)
        n_color = 21 * (cfg.n_unidir_funcs - cfg.geometry_funcs)
        self.directions = nn.Parameter(torch.tensor(unidirections(), dtype=torch.float32))
        self.register_buffer("bands", 2.0 ** torch.arange(cfg.n_unidir_funcs + 1).float())
        dims = {
            "fc1": (self.n_geometry, h),
            "fc2": (h, h),
            "fc3": (h + self.n_geometry, h),
            "fc4": (h, h),
            "occ": (h, 1),
            "col1": (h + n_color, h),
            "col2": (h, 3),
        }
        for name, (a, b) in dims.items():
            with torch.random.fork_rng(devices=[]):  # nn.Linear's own init: global RNG untouched
                lin = nn.Linear(a, b)
            with torch.no_grad():  # vMAP: xavier-normal weights, nn.Linear's uniform biases
                lin.weight.normal_(0.0, math.sqrt(2.0 / (a + b)), generator=g)
                lin.bias.uniform_(-1 / math.sqrt(a), 1 / math.sqrt(a), generator=g)
            setattr(self, name, lin)
        self.box_min = np.asarray(box_min, np.float64).copy()
        self.box_max = np.asarray(box_max, np.float64).copy()
        self.optimizer: torch.optim.Optimizer | None = None

    @property
    def device(self) -> torch.device:
        return self.directions.device

    def encode(self, p: torch.Tensor) -> torch.Tensor:
        """γ(p): (..., 3) world points → (..., 3 + 21 (F + 1)), the layout of the module
        docstring: [x, the 21 sines at 2^0, the 21 at 2^1, …]."""
        x = p / self.cfg.scale
        proj = x @ self.directions.T  # (..., 21)
        bands = (proj[..., None, :] * self.bands[:, None]).flatten(-2)  # band-major
        return torch.cat([x, torch.sin(math.pi * bands)], -1)

    def forward(self, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """p (..., 3) world → (occupancy (...), colour (..., 3))."""
        e = self.encode(p)
        e_g, e_c = e[..., : self.n_geometry], e[..., self.n_geometry :]
        a = torch.relu(self.fc2(torch.relu(self.fc1(e_g))))
        a = torch.relu(self.fc4(torch.relu(self.fc3(torch.cat([a, e_g], -1)))))
        occ = torch.sigmoid(self.cfg.occupancy_scale * self.occ(a)[..., 0])
        col = torch.sigmoid(self.col2(torch.relu(self.col1(torch.cat([a, e_c], -1)))))
        return occ, col

    def occupancy(self, p: torch.Tensor) -> torch.Tensor:
        """p (1, N, 3) → (1, N) occupancy in [0, 1] (everywhere: the field has no box)."""
        return self(p)[0]

    def color(self, p: torch.Tensor) -> torch.Tensor:
        """p (1, N, 3) → (1, N, 3) colour in [0, 1]."""
        return self(p)[1]

    def set_box(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """The mesh box from bounds (3,) (3,): centre ± half extent / ``bound_extent``."""
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        c, half = (lo + hi) / 2, (hi - lo) / 2 / self.cfg.bound_extent
        self.box_min, self.box_max = c - half, c + half

    def fit_frame(self, views: list, gen: torch.Generator) -> list[float]:
        """One frame's ``iters_per_frame`` AdamW iterations on ``views``: single-view
        :class:`~online.views.ViewSet` s, the oldest first (the two last are the newest), whose
        ``mask`` is the background pixels (the other pixels are objects). Rays drawn as the
        module docstring says with ``gen`` (on this model's device). Returns each iteration's
        loss."""
        c, dev = self.cfg, self.device
        if self.optimizer is None:
            self.optimizer = torch.optim.AdamW(
                self.parameters(), lr=c.lr, weight_decay=c.weight_decay
            )
        n_draw = c.iters_per_frame * c.window
        two = len(views) > 2  # vMAP: with more than 2 views, the two newest always
        ids = torch.randint(0, len(views), (n_draw - 2 * two,), generator=gen, device=dev).tolist()
        ids += [len(views) - 2, len(views) - 1] if two else []
        per = c.rays // c.window
        o, d, col, dep, bg = _draw_pixels(views, ids, per, gen, dev)
        z = vmap_bins(dep, bg, c, gen)
        out = []
        for it in range(c.iters_per_frame):
            s = slice(it * c.window * per, (it + 1) * c.window * per)
            occ, rgb = self(o[s, None] + d[s, None] * z[s, :, None])
            loss = vmap_loss(occ, rgb, z[s], dep[s], col[s], bg[s], c)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            out.append(float(loss.detach()))
        return out


def _draw_pixels(views: list, ids: list[int], per: int, gen: torch.Generator, dev):
    """``per`` pixels uniformly over the whole image of each view ``ids[k]`` (vMAP's background
    box is the image). Returns origins (R, 3), z-unit directions (R, 3), colours (R, 3) in
    [0, 1], depths (R,) and background flags (R,) bool, R = len(ids) · per, view-major."""
    o, d, col, dep, bg = [], [], [], [], []
    for k in ids:
        v = views[k]
        H, W = v.hw
        u = (torch.rand(per, generator=gen, device=dev) * W).long().cpu().numpy()
        r = (torch.rand(per, generator=gen, device=dev) * H).long().cpu().numpy()
        K, T = v.K[0], v.T_world_cam[0]
        cam = np.stack([(u - K[0, 2]) / K[0, 0], (r - K[1, 2]) / K[1, 1], np.ones(per)], -1)
        d.append(cam @ T[:3, :3].T)
        o.append(np.broadcast_to(T[:3, 3], (per, 3)))
        col.append(v.color_u8(0)[r, u] / 255.0)
        dep.append(v.depth[0, r, u])
        bg.append(v.mask[0, r, u])

    def t(xs, dtype=torch.float32):
        return torch.as_tensor(np.concatenate(xs), dtype=dtype, device=dev)

    return t(o), t(d), t(col), t(dep), t(bg, torch.bool)


def _stratified(lo: torch.Tensor, hi: torch.Tensor, n: int, gen: torch.Generator) -> torch.Tensor:
    """n stratified samples per ray in [lo, hi] (R,): lo + (k + U(0, 1)) (hi − lo) / n."""
    k = torch.arange(n, device=lo.device, dtype=lo.dtype)
    u = torch.rand(len(lo), n, generator=gen, device=lo.device, dtype=lo.dtype)
    return lo[:, None] + (k + u) * ((hi - lo) / n)[:, None]


def vmap_bins(
    depth: torch.Tensor, bg: torch.Tensor, cfg: VmapBackgroundConfig, gen: torch.Generator
) -> torch.Tensor:
    """vMAP's z-depths along rays of measured depth (R,) (0 = none) and background flags (R,)
    (the module docstring). Returns (R, n_bins_cam2surface + n_bins), increasing per ray."""
    nc, nb, eps = cfg.n_bins_cam2surface, cfg.n_bins, cfg.surface_eps
    z = torch.zeros(len(depth), nc + nb, device=depth.device, dtype=torch.float32)
    valid = depth > 0
    zero = torch.zeros_like(depth)
    if (~valid).any():
        far = depth.max().expand(int((~valid).sum()))
        z[~valid] = _stratified(zero[~valid], far, nc + nb, gen)
    if valid.any():
        dv = depth[valid]
        zv = torch.empty(len(dv), nc + nb, device=depth.device)
        zv[:, :nc] = _stratified(zero[valid], dv - eps, nc, gen)
        b = bg[valid]
        near = torch.empty(int(b.sum()), nb, device=depth.device).normal_(
            0.0, eps / 3, generator=gen
        )
        zv[b, nc:] = dv[b, None] + near.sort(-1).values.clamp(-eps, eps)
        zv[~b, nc:] = _stratified(dv[~b] - eps, dv[~b] + cfg.other_eps, nb, gen)
        z[valid] = zv
    return z


def vmap_loss(
    occ: torch.Tensor,
    rgb: torch.Tensor,
    z: torch.Tensor,
    depth: torch.Tensor,
    color: torch.Tensor,
    bg: torch.Tensor,
    cfg: VmapBackgroundConfig,
) -> torch.Tensor:
    """vMAP's loss (module docstring) of occupancies (R, S) and colours (R, S, 3) at z (R, S),
    for rays with measured depth (R,), colour (R, 3) and background flags (R,). A term with no
    ray to average is 0 (as vMAP)."""
    free = torch.cat([torch.ones_like(occ[:, :1]), 1 - occ[:, :-1] + 1e-10], -1)
    w = occ * torch.cumprod(free, -1)
    D = (w * z).sum(-1)
    V = (w * (z - D[:, None]) ** 2).sum(-1).detach()
    C = (w[..., None] * rgb).sum(-2)
    opa = w.sum(-1)

    def mean(x, m):
        return (x * m).sum() / (m.sum() + 1e-10) if m.any() else x.sum() * 0.0

    bgf = bg.float()
    l_depth = mean((D - depth).abs() / (V.sqrt() + 1e-4), (bg & (depth > 0)).float())
    l_col = mean((C - color).abs().sum(-1), bgf)
    l_opa = mean((opa - bgf).abs(), torch.ones_like(bgf))
    return l_depth + cfg.color_scaling * l_col + cfg.opacity_scaling * l_opa
