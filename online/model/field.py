"""The neural object model: K stacked objects, each a box, two hash grids and two MLP heads.

For object k with world box [b_min, b_max] (axis-aligned, with margin) a world point p maps to

    x = (p − b_min) / (b_max − b_min) ∈ [0, 1]³
    h_s = G_shape(x)  ∈ R^{L·F},   h_a = G_app(x) ∈ R^{L·F}         (hash grids)
    o(p) = sigmoid(s · MLP_occ(h_s)) · [x ∈ [0, 1]³]    (occupancy, 0 outside; s = 10 as vMAP)
    c(p) = sigmoid(MLP_col([h_a, h_s]))  ∈ [0, 1]³                    (colour)

All K objects' parameters are stacked along a leading dimension (grids (K, n_params), MLP
weights (K, in, out)), so one batched forward / backward / optimiser step serves K objects:
AdamW is element-wise, hence a stack of K objects trains exactly like K separate models.
A model with K = 1 is one object (what :mod:`online.model.store` saves).
"""

from __future__ import annotations

import math
import warnings
from functools import cache

import numpy as np
import torch
from torch import nn

from online.camera import camera_rays
from online.model import _backend, hashgrid_cpu, hashgrid_cuda
from online.model.config import ModelConfig
from online.model.hashgrid import GridLayout, check_inputs, encode_reference, init_params
from online.shapes import check_shape

__all__ = ["ObjectModel", "StackedMLP", "box_from_points"]


def box_from_points(points: np.ndarray, cfg: ModelConfig) -> tuple[np.ndarray, np.ndarray]:
    """World AABB of ``points`` (M, 3) with the model's margin.

    ``centre ± max((1 + box_margin) · half_extent, half_extent + box_min_pad)``.
    Returns: box_min (3,), box_max (3,) float64.
    """
    points = np.asarray(points, dtype=np.float64)
    if len(check_shape(points, ("M", 3), "points")) == 0:
        raise ValueError(f"points must be (M > 0, 3), got {points.shape}")
    lo, hi = points.min(axis=0), points.max(axis=0)
    c, h = (lo + hi) / 2.0, (hi - lo) / 2.0
    h = np.maximum(h * (1.0 + cfg.box_margin), h + cfg.box_min_pad)
    return c - h, c + h


class StackedMLP(nn.Module):
    """K independent MLPs ``dims[0] → … → dims[-1]`` with ReLU between layers, run with bmm.

    Layer i: ``y = x @ W_i + b_i`` with W_i (K, d_i, d_{i+1}), b_i (K, 1, d_{i+1}); initialised
    like ``nn.Linear`` (uniform ±1/sqrt(d_i)).
    """

    def __init__(self, K: int, dims: list[int], generator: torch.Generator | None = None):
        super().__init__()
        self.dims = list(dims)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for a, b in zip(dims[:-1], dims[1:]):
            bound = 1.0 / math.sqrt(a)
            w = (torch.rand((1, a, b), generator=generator) * 2 - 1) * bound
            bias = (torch.rand((1, 1, b), generator=generator) * 2 - 1) * bound
            self.weights.append(nn.Parameter(w.repeat(K, 1, 1)))
            self.biases.append(nn.Parameter(bias.repeat(K, 1, 1)))

    def forward(self, x: torch.Tensor, objs: slice = slice(None)) -> torch.Tensor:
        """x (K', N, dims[0]) → (K', N, dims[-1]) (no activation on the output), with the MLPs
        of objects ``objs`` (K' of them; default all)."""
        w0 = self.weights[0][objs]
        check_shape(x, (w0.shape[0], "N", w0.shape[1]), "x")
        n = len(self.weights)
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(b[objs], x, w[objs])
            if i < n - 1:
                x = torch.relu(x)
        return x


class ObjectModel(nn.Module):
    """K object models (K = 1: one object). See the module docstring for the formulas.

    Args:
        cfg: architecture.
        boxes_min, boxes_max: (K, 3) or (3,) world boxes (with margin already applied).
        backend: hash-grid implementation (``auto``, ``torch``, ``cpu``, ``cuda``).
        seed: initialisation seed; every object of the stack gets the same initial parameters,
            so an object trained in a batch starts exactly as it would alone.
    """

    def __init__(
        self,
        cfg: ModelConfig,
        boxes_min: np.ndarray,
        boxes_max: np.ndarray,
        backend: str = "auto",
        seed: int = 0,
    ):
        super().__init__()
        bmin = np.atleast_2d(np.asarray(boxes_min, dtype=np.float64))
        bmax = np.atleast_2d(np.asarray(boxes_max, dtype=np.float64))
        check_shape(bmin, ("K", 3), "boxes_min")
        check_shape(bmax, bmin.shape, "boxes_max")
        if not np.all(bmax > bmin):
            raise ValueError(f"empty box: min {bmin.tolist()} max {bmax.tolist()}")
        K = bmin.shape[0]
        self.cfg = cfg
        self.K = K
        self.layout = GridLayout.from_config(cfg)
        self._backend = backend
        g = torch.Generator().manual_seed(int(seed))
        self.shape_grid = nn.Parameter(init_params(1, self.layout, cfg.init_scale, g).repeat(K, 1))
        self.app_grid = nn.Parameter(init_params(1, self.layout, cfg.init_scale, g).repeat(K, 1))
        nf = self.layout.n_output
        self.occ_mlp = StackedMLP(K, [nf] + [cfg.hidden] * cfg.occ_layers + [1], g)
        with torch.no_grad():
            self.occ_mlp.biases[-1].fill_(cfg.occ_bias_init / cfg.occ_logit_scale)
        cin = nf * (2 if cfg.color_uses_shape else 1)
        self.color_mlp = StackedMLP(K, [cin] + [cfg.hidden] * cfg.color_layers + [3], g)
        self.register_buffer("boxes_min", torch.tensor(bmin, dtype=torch.float32))
        self.register_buffer("boxes_max", torch.tensor(bmax, dtype=torch.float32))
        self._box64 = (bmin, bmax)

    # --- boxes and backend -------------------------------------------------------------------
    @property
    def box_min(self) -> np.ndarray:
        """(3,) float64 world box minimum of a single-object model (K = 1)."""
        self._need_single("box_min")
        return self._box64[0][0].copy()

    @property
    def box_max(self) -> np.ndarray:
        """(3,) float64 world box maximum of a single-object model (K = 1)."""
        self._need_single("box_max")
        return self._box64[1][0].copy()

    def _need_single(self, what: str) -> None:
        if self.K != 1:
            raise ValueError(
                f"{what} is for one object; this model stacks K={self.K}: use boxes_min"
            )

    @property
    def device(self) -> torch.device:
        return self.shape_grid.device

    @property
    def backend(self) -> str:
        """The hash-grid implementation in use on the current device (``auto`` resolved)."""
        return resolve_backend(self._backend, self.device)

    @backend.setter
    def backend(self, value: str) -> None:
        resolve_backend(value, self.device)  # validates
        self._backend = value

    # --- fields --------------------------------------------------------------------------------
    def normalize(
        self, p: torch.Tensor, objs: slice = slice(None)
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """World points p (K', N, 3) of objects ``objs`` → x (K', N, 3) in box coordinates,
        inside (K', N) bool."""
        kk = len(range(self.K)[objs])
        check_shape(p, (kk, "N", 3), "points")
        lo = self.boxes_min[objs, None, :]
        x = (p - lo) / (self.boxes_max[objs, None, :] - lo)
        inside = ((x >= 0) & (x <= 1)).all(dim=-1)
        return x.clamp(0.0, 1.0), inside

    def features(self, x: torch.Tensor, which: str, objs: slice = slice(None)) -> torch.Tensor:
        """Grid features of box coordinates x (K', N, 3) of objects ``objs``: (K', N, L·F);
        which ∈ {shape, app}."""
        params = self.shape_grid if which == "shape" else self.app_grid
        return encode(x, params[objs], self.layout, self.backend)

    def query(
        self, p: torch.Tensor, n_color: int | None = None, objs: slice = slice(None)
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Occupancy and colour at world points.

        Args:
            p: (K, N, 3) world points.
            n_color: colour only for the first ``n_color`` points of each object (None: all,
                0: none) — the fit needs colour only on object rays.
            objs: evaluate only these objects of the stack (p then holds K' = their count).
        Returns: occupancy (K, N) in [0, 1] (0 outside the box), colour (K, n_color, 3) or None.
        """
        x, inside = self.normalize(p, objs)
        n = p.shape[1] if n_color is None else n_color
        if self.backend == "cpu":
            return self._query_cpu(x, inside, n, objs)
        hs = self.features(x, "shape", objs)
        occ = torch.sigmoid(self.cfg.occ_logit_scale * self.occ_mlp(hs, objs)[..., 0]) * inside
        if n == 0:
            return occ, None
        ha = self.features(x[:, :n].contiguous(), "app", objs)
        inp = torch.cat([ha, hs[:, :n]], dim=-1) if self.cfg.color_uses_shape else ha
        return occ, torch.sigmoid(self.color_mlp(inp, objs))

    def _query_cpu(self, x, inside, n: int, objs: slice):
        """:meth:`query` on the fast CPU path (:mod:`online.model.field_cpu`: both grids in one
        kernel pass, both heads in one autograd node); same formulas as the reference."""
        from online.model.field_cpu import mlp_heads

        def head(m: StackedMLP):
            return [w[objs] for w in m.weights], [b[objs] for b in m.biases]

        logit, raw = mlp_heads(
            x,
            n,
            self.layout,
            self.shape_grid[objs],
            self.app_grid[objs],
            head(self.occ_mlp),
            head(self.color_mlp),
            self.cfg.color_uses_shape,
        )
        occ = torch.sigmoid(self.cfg.occ_logit_scale * logit[..., 0]) * inside
        return occ, (torch.sigmoid(raw) if n > 0 else None)

    def occupancy(self, p: torch.Tensor) -> torch.Tensor:
        """(K, N, 3) world points → (K, N) occupancy."""
        return self.query(p, n_color=0)[0]

    def color(self, p: torch.Tensor) -> torch.Tensor:
        """(K, N, 3) world points → (K, N, 3) colour in [0, 1]."""
        return self.query(p)[1]

    # --- rendering -----------------------------------------------------------------------------
    def render_rays(
        self,
        origins: torch.Tensor,
        dirs: torch.Tensor,
        n_samples: int = 24,
        generator: torch.Generator | None = None,
        chunk: int = 65536,
        depth: str = "composite",
    ) -> dict[str, torch.Tensor]:
        """Render rays with ``n_samples`` points stratified uniformly over their box segment
        (how library views are synthesized, paper §3.2; eqs. 1–3). ``depth``: ``composite``
        (eq. 2, D̂, M̂-weighted), or ``surface``: where the occupancy first crosses ½
        (:func:`online.model.render.surface_depth`; D̂ / M̂ lies on average half a sample
        spacing behind the surface), D̂ / M̂ on rays that never reach ½ (not M̂-weighted).

        Args: origins, dirs (K, R, 3) world (dirs with camera-frame z = 1, so t is z-depth).
        Returns: dict color (K, R, 3), depth (K, R), mask (K, R), var (K, R); rays that miss
        the box render 0.
        """
        from online.model.render import composite, surface_depth
        from online.model.sampling import ray_box, uniform_t

        if depth not in ("composite", "surface"):
            raise ValueError(f"depth must be 'composite' or 'surface', got {depth!r}")

        check_shape(origins, (self.K, "R", 3), "origins")
        check_shape(dirs, tuple(origins.shape), "dirs")
        outs = []
        for a in range(0, origins.shape[1], chunk):
            o, d = origins[:, a : a + chunk], dirs[:, a : a + chunk]
            t0, t1, hit = ray_box(o, d, self.boxes_min, self.boxes_max)
            t = uniform_t(t0, t1, n_samples, generator=generator)  # (K, r, S)
            pts = o[:, :, None, :] + d[:, :, None, :] * t[..., None]
            Kk, r, S = t.shape
            occ, col = self.query(pts.reshape(Kk, r * S, 3))
            occ = occ.view(Kk, r, S) * hit[..., None]
            out = composite(occ, t, col.view(Kk, r, S, 3))
            if depth == "surface":

                def field(p, hit=hit):
                    return self.occupancy(p) * hit

                fallback = out["depth"] / out["mask"].clamp_min(1e-6)  # D̂ / M̂
                out["depth"] = surface_depth(field, o, d, occ, t, fallback)
            outs.append(out)
        return {
            k: torch.cat([o[k] for o in outs], dim=1) for k in ("color", "depth", "mask", "var")
        }

    @torch.no_grad()
    def render_view(
        self,
        K: np.ndarray,
        T_world_cam: np.ndarray,
        width: int,
        height: int,
        n_samples: int = 24,
        depth: str = "composite",
    ) -> dict[str, np.ndarray]:
        """Render one camera of a single-object model (K = 1): images color (H, W, 3), depth,
        mask, var (H, W) float32, in the conventions of :mod:`online.camera`; ``depth`` as
        :meth:`render_rays`."""

        self._need_single("render_view")
        o, d = camera_rays(K, T_world_cam, width, height)
        dev = self.device
        o_t = torch.as_tensor(o, dtype=torch.float32, device=dev)[None]
        d_t = torch.as_tensor(d, dtype=torch.float32, device=dev)[None]
        g = torch.Generator(device=dev).manual_seed(0)
        out = self.render_rays(o_t, d_t, n_samples, generator=g, depth=depth)
        res = {k: v[0].float().cpu().numpy() for k, v in out.items()}
        res["color"] = res["color"].reshape(height, width, 3)
        for k in ("depth", "mask", "var"):
            res[k] = res[k].reshape(height, width)
        return res

    # --- stacking ------------------------------------------------------------------------------
    def param_groups(self, lr_grid: float, lr_mlp: float, weight_decay: float) -> list[dict]:
        """AdamW parameter groups: grids at ``lr_grid``, MLP heads at ``lr_mlp``."""
        mlp = list(self.occ_mlp.parameters()) + list(self.color_mlp.parameters())
        return [
            {
                "params": [self.shape_grid, self.app_grid],
                "lr": lr_grid,
                "weight_decay": weight_decay,
            },
            {"params": mlp, "lr": lr_mlp, "weight_decay": weight_decay},
        ]

    def object_state(self, k: int) -> dict[str, np.ndarray]:
        """Parameters of object k as numpy arrays without the K dimension (boxes excluded)."""
        sd = self.state_dict()
        return {
            name: t[k].detach().cpu().numpy().copy()
            for name, t in sd.items()
            if name not in ("boxes_min", "boxes_max")
        }

    def split(self) -> list[ObjectModel]:
        """The K objects as K single-object models (copies, on the same device)."""
        out = []
        for k in range(self.K):
            m = ObjectModel(self.cfg, self._box64[0][k], self._box64[1][k], self._backend)
            m.load_object_state(self.object_state(k))
            out.append(m.to(self.device))
        return out

    def load_object_state(self, state: dict[str, np.ndarray], k: int = 0) -> None:
        """Set object k's parameters from :meth:`object_state`-style arrays (strict keys)."""
        own = {n: p for n, p in self.state_dict().items() if n not in ("boxes_min", "boxes_max")}
        missing, extra = sorted(set(own) - set(state)), sorted(set(state) - set(own))
        if missing or extra:
            raise ValueError(f"model state mismatch: missing {missing}, unexpected {extra}")
        with torch.no_grad():
            for name, t in own.items():
                arr = torch.as_tensor(np.asarray(state[name]), dtype=t.dtype)
                check_shape(arr, tuple(t.shape[1:]), name)
                t[k].copy_(arr.to(t.device))

    @classmethod
    def stack(cls, models: list[ObjectModel], backend: str | None = None) -> ObjectModel:
        """One K-object model from single-object models of the same config."""
        if not models:
            raise ValueError("stack needs at least one model")
        cfg = models[0].cfg
        if any(m.cfg != cfg for m in models):
            raise ValueError("all stacked models must share one ModelConfig")
        bmin = np.concatenate([m._box64[0] for m in models])
        bmax = np.concatenate([m._box64[1] for m in models])
        out = cls(cfg, bmin, bmax, backend or models[0]._backend)
        k = 0
        for m in models:
            for j in range(m.K):
                out.load_object_state(m.object_state(j), k)
                k += 1
        return out.to(models[0].device)


BACKENDS = ("torch", "cpu", "cuda")


@cache
def _warn_once(msg: str) -> None:
    warnings.warn(msg, RuntimeWarning, stacklevel=3)


def resolve_backend(backend: str, device: torch.device | str) -> str:
    """Pick an implementation: ``auto`` → ``cuda`` on a GPU, else ``cpu`` when its kernel builds,
    else ``torch`` (with a warning). An explicit ``cpu`` that cannot build also falls back."""
    device = torch.device(device)
    if backend not in ("auto",) + BACKENDS:
        raise ValueError(
            f"unknown hash-grid backend {backend!r}; known: auto, {', '.join(BACKENDS)}"
        )
    if backend == "auto":
        backend = "cuda" if device.type == "cuda" else "cpu"
    if backend == "cuda" and device.type != "cuda":
        raise ValueError(f"backend 'cuda' needs a CUDA device, got {device}")
    if backend == "cpu":
        if device.type != "cpu":
            raise ValueError(f"backend 'cpu' runs on the CPU, got device {device}")

        if not _backend.available():
            _warn_once(
                "fast CPU hash-grid kernel unavailable "
                f"({_backend.build_error()}); using the (slower) torch reference"
            )
            return "torch"
    return backend


def encode(
    x: torch.Tensor, params: torch.Tensor, layout: GridLayout, backend: str = "torch"
) -> torch.Tensor:
    """Hash encoding of K grids with the named implementation (see :func:`resolve_backend`).

    Args: x (K, N, 3) float32 in [0, 1]; params (K, n_params) float32.
    Returns: (K, N, L·F) float32. Only ``params`` receives gradients (all backends).
    """
    check_inputs(x, params, layout)
    if backend == "torch":
        return encode_reference(x, params, layout)
    if backend == "cpu":
        return hashgrid_cpu.encode(x, params, layout)
    if backend == "cuda":
        return hashgrid_cuda.encode(x, params, layout)
    raise ValueError(f"unknown hash-grid backend {backend!r}; known: {', '.join(BACKENDS)}")
