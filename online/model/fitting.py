"""Fitting object models to RGB-D views: one object, or K objects at once (batched).

Each step draws, per object, ``rays_masked`` object rays and ``rays_free`` mask-0 rays from all
fit views (:class:`online.model.sampling.RayPool`), samples points on them (13 near the surface
+ 1 closer to the camera; 24 uniform in the box for mask-0 rays), renders eqs. (1)–(3), and
takes
one AdamW step on the losses (4)–(6) (paper: lr 5e-3 grids, 3.5e-4 MLPs, weight decay 0.1,
500 steps × 9600 rays for library objects).

Batched fitting stacks the K objects' grids and MLPs (:class:`online.model.field.ObjectModel`)
and sums their losses: one forward, one backward, one optimiser step for all K. Every object
has its own seeded ray sampler and the same seeded initialisation, so an object fitted in a
batch follows the same trajectory as fitted alone (up to float rounding).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from online.camera import backproject_depth
from online.configs import to_dict
from online.model.config import FitConfig, ModelConfig
from online.model.field import ObjectModel, box_from_points
from online.model.losses import ray_losses, total_loss
from online.model.render import composite
from online.model.sampling import RayPool, free_segment, ray_box, surface_t, uniform_t
from online.views import ViewSet

__all__ = [
    "Diverged",
    "FitResult",
    "fit_object",
    "fit_objects",
    "split_views",
    "object_box",
    "resolve_device",
    "step_loss",
]


@dataclass
class FitResult:
    """One fitted object."""

    model: ObjectModel
    """The fitted single-object model (K = 1)."""
    report: dict
    """Loss curve, timings, held-out view errors (JSON-able)."""
    fit_views: np.ndarray
    """(V,) indices of the views fitted on."""
    K: np.ndarray = field(repr=False, default=None)
    """(V, 3, 3) intrinsics of the fit views."""
    T_world_cam: np.ndarray = field(repr=False, default=None)
    """(V, 4, 4) poses of the fit views."""
    hw: tuple[int, int] = (0, 0)
    """Image size (H, W) of the views."""

    def store_meta(self) -> dict:
        """The ``views`` part of the stored model's metadata (poses, intrinsics, size)."""
        return {
            "K": np.asarray(self.K).tolist(),
            "T_world_cam": np.asarray(self.T_world_cam).tolist(),
            "hw": list(self.hw),
        }


def resolve_device(device: str) -> torch.device:
    """``auto`` → ``cuda`` when available, else ``cpu``; ``cuda`` without a CUDA GPU is a
    ValueError saying so."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if str(device).startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device {device!r} asked for, but torch sees no CUDA GPU here")
    return torch.device(device)


def split_views(n_views: int, holdout: int) -> tuple[np.ndarray, np.ndarray]:
    """Evenly spaced held-out views (none when fewer than holdout + 2 views). Returns fit, held."""
    if holdout <= 0 or n_views < holdout + 2:
        return np.arange(n_views), np.zeros(0, np.int64)
    held = np.unique(np.round(np.linspace(0, n_views - 1, holdout + 2)[1:-1]).astype(np.int64))
    fit = np.setdiff1d(np.arange(n_views), held)
    return fit, held


def object_box(
    views: ViewSet, indices: np.ndarray, cfg: ModelConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Box of the back-projected object pixels of some views, with the model's margin."""
    pts = []
    for v in indices:
        d = np.where(views.mask[v], views.depth[v], 0.0)
        pts.append(backproject_depth(d, views.K[v], views.T_world_cam[v]))
    pts = np.concatenate(pts) if pts else np.zeros((0, 3))
    if len(pts) == 0:
        raise ValueError("no object pixel with depth in the fit views")
    return box_from_points(pts, cfg)


class Diverged(FloatingPointError):
    """A fit whose loss or parameters became NaN or infinite: object ``index`` of the stack
    (issue 27: such a model used to be saved and indexed)."""

    def __init__(self, index: int, what: str):
        self.index = index
        super().__init__(
            f"the fit diverged: {what} (lower the learning rates lr_grid / lr_mlp or the loss "
            "weights); nothing is written for this object"
        )


def check_finite_losses(vals: dict[str, np.ndarray], step: int) -> None:
    """:class:`Diverged` for the first object (K,) whose logged loss ``vals`` is not finite."""
    for name, v in vals.items():
        bad = np.flatnonzero(~np.isfinite(v))
        if len(bad):
            k = int(bad[0])
            raise Diverged(k, f"loss '{name}' is {float(v[k])} at step {step}")


def check_finite_model(model: ObjectModel, k: int, steps: int) -> None:
    """:class:`Diverged` (object ``k``) unless every parameter of single ``model`` is finite."""
    for name, t in model.object_state(0).items():
        t = np.asarray(t)
        if not np.isfinite(t).all():
            n = int((~np.isfinite(t)).sum())
            raise Diverged(k, f"{n} of {t.size} values of {name} are NaN/inf after {steps} steps")


def _stack(batches, name):
    return torch.stack([getattr(b, name) for b in batches])


def step_loss(model, draws, gens, cfg: FitConfig, objs: slice = slice(None)):
    """Forward of one step for objects ``objs`` of the stack (all by default): sampling, the
    model, eqs. (1)–(6). Returns (total loss, per-object logs).

    draws, gens: per object of ``objs`` (object RayBatch, free RayBatch or None[, synthesized
    RayBatch]), generator; every object draws the same numbers of rays (the stack's tensors are
    (K, R, ...)). Rays of synthesized views (paper §3.2) are sampled like mask-0 rays
    (``n_synthetic`` points uniform in the box) but keep their rendered colour / depth / mask targets."""
    K = len(draws)
    bmin, bmax = model.boxes_min[objs], model.boxes_max[objs]
    obj = [d[0] for d in draws]
    o, dr = _stack(obj, "origins"), _stack(obj, "dirs")
    t0, _, _ = ray_box(o, dr, bmin, bmax)
    tm = torch.stack(
        [
            surface_t(obj[k].depth, t0[k], cfg.n_surface, cfg.n_near, cfg.sigma, gens[k])
            for k in range(K)
        ]
    )  # (K, Rm, Sm)
    Rm, Sm = tm.shape[1:]
    pts = [(o[:, :, None] + dr[:, :, None] * tm[..., None]).reshape(K, Rm * Sm, 3)]
    synth = [d[2] if len(d) > 2 else None for d in draws]
    has_synth = all(b is not None for b in synth)
    n_col = Rm * Sm
    if has_synth:  # rays of synthesized views: uniform in the box, with their targets
        os_, ds = _stack(synth, "origins"), _stack(synth, "dirs")
        s0, s1, _ = ray_box(os_, ds, bmin, bmax)
        ts = torch.stack([uniform_t(s0[k], s1[k], cfg.n_synthetic, gens[k]) for k in range(K)])
        Rs, Ss = ts.shape[1:]
        pts.append((os_[:, :, None] + ds[:, :, None] * ts[..., None]).reshape(K, Rs * Ss, 3))
        n_col += Rs * Ss
    free = [d[1] for d in draws]
    has_free = all(f is not None for f in free)
    if has_free:
        of, df = _stack(free, "origins"), _stack(free, "dirs")
        tf = free_t(free, bmin, bmax, cfg, gens)
        Ru, Su = tf.shape[1:]
        pts.append((of[:, :, None] + df[:, :, None] * tf[..., None]).reshape(K, Ru * Su, 3))
    occ, col = model.query(torch.cat(pts, dim=1), n_color=n_col, objs=objs)
    # eqs. (1)-(6): fused per ray on the fast CPU path, the reference composite + losses else
    losses = _losses_cpu if model.backend == "cpu" else _losses_reference
    targets = (_stack(obj, "color"), _stack(obj, "depth"), _stack(obj, "mask"))
    om = occ[:, : Rm * Sm].reshape(K, Rm, Sm)
    cm = col[:, : Rm * Sm].reshape(K, Rm, Sm, 3)
    parts = [losses(om, tm, cm, *targets, cfg.var_eps)]
    masks = [targets[2]]
    if has_synth:
        a, b = Rm * Sm, n_col
        tgt = (_stack(synth, "color"), _stack(synth, "depth"), _stack(synth, "mask"))
        masks.append(tgt[2])
        parts.append(
            losses(
                occ[:, a:b].reshape(K, Rs, Ss),
                ts,
                col[:, a:b].reshape(K, Rs, Ss, 3),
                *tgt,
                cfg.var_eps,
            )
        )
    if has_free:
        zeros = occ.new_zeros((K, Ru))
        z3 = occ.new_zeros((K, Ru, 3))
        om = occ[:, n_col:].reshape(K, Ru, Su)
        parts.append(losses(om, tf, None, z3, zeros, zeros, cfg.var_eps))
    masked = None
    if cfg.loss_mean == "masked":  # vMAP's reduction: colour and depth over mask-1 rays
        masked = sum((m > 0.5).sum(-1) for m in masks)  # (K,)
    return total_loss(parts, cfg.w_color, cfg.w_depth, cfg.w_mask, masked)


def free_t(
    free: list, bmin: torch.Tensor, bmax: torch.Tensor, cfg: FitConfig, gens
) -> torch.Tensor:
    """Sample depths of mask-0 rays: per object k (free[k] a RayBatch, gens[k] its generator),
    ``cfg.n_free`` stratified points on each ray's empty segment — its box segment, cut at the
    measured depth + ``free_margin`` under ``free_space="to_depth"`` (vMAP's occluder rule,
    :func:`online.model.sampling.free_segment`). bmin, bmax (K, 3). Returns (K, R, n_free)."""
    of, df = _stack(free, "origins"), _stack(free, "dirs")
    f0, f1, _ = ray_box(of, df, bmin, bmax)
    margin = cfg.free_margin if cfg.free_space == "to_depth" else None
    f0, f1 = free_segment(f0, f1, _stack(free, "depth"), margin)
    return torch.stack([uniform_t(f0[k], f1[k], cfg.n_free, gens[k]) for k in range(len(free))])


def _losses_reference(occ, t, col, color, depth, mask, var_eps):
    """Eqs. (1)-(3) (:func:`composite`) then (4)-(6) (:func:`ray_losses`): per-ray losses."""
    return ray_losses(composite(occ, t, col), color, depth, mask, var_eps)


def _losses_cpu(occ, t, col, color, depth, mask, var_eps):
    """The same, fused per ray in C++ (:mod:`online.model.render_cpu`)."""
    from online.model.render_cpu import ray_losses_fused

    return ray_losses_fused(occ, t, col, color, depth, mask, var_eps)


def _chunk_size(cfg: FitConfig, device: torch.device, K: int, points_per_object: int) -> int:
    """Objects per forward/backward pass. On a GPU all K at once (what fills the device);
    on the CPU the step is compute-bound and K-fold larger tensors only add page faults and
    cache misses (measured: K = 8 at once 0.72× the throughput of one by one), so chunks of
    at most ``cfg.cpu_chunk_points`` points, whose gradients accumulate before the one
    optimiser step."""
    if cfg.batch_chunk > 0:
        return cfg.batch_chunk
    if device.type == "cuda":
        return K
    return max(1, cfg.cpu_chunk_points // max(1, points_per_object))


@torch.no_grad()
def heldout_errors(
    model: ObjectModel, views: ViewSet, indices: np.ndarray, k: int, cfg: FitConfig
) -> dict:
    """Render object pixels and box pixels of held-out views of object ``k`` and compare.

    Returns: depth_mae_cm / depth_median_cm over object pixels (rendered D̂ vs D),
    color_mae (mean |Ĉ − C| over channels of object pixels), mask_acc (M̂ > 0.5 vs M over
    object and mask-0 box pixels), n_pixels.
    """
    if len(indices) == 0:
        return {}
    rng = np.random.default_rng(cfg.seed + 12345)
    bmin, bmax = model._box64[0][k], model._box64[1][k]
    pool = RayPool(views, bmin, bmax, indices)
    n = cfg.eval_pixels * len(indices)
    n_obj = min(pool.n_object, max(1, int(n * cfg.masked_fraction)))
    obj, free = pool.draw(rng, n_obj, min(pool.n_free, n - n_obj), device=model.device)
    sel = torch.zeros(model.K, dtype=torch.bool)
    sel[k] = True
    gen = torch.Generator(device=model.device).manual_seed(cfg.seed)
    out = {}
    res = []
    for b in [obj] + ([free] if free is not None else []):
        o = b.origins[None].expand(model.K, -1, -1).contiguous()
        d = b.dirs[None].expand(model.K, -1, -1).contiguous()
        r = model.render_rays(o, d, cfg.eval_samples, generator=gen)
        res.append({kk: v[k] for kk, v in r.items()})
    err = (res[0]["depth"] - obj.depth).abs()
    out["depth_mae_cm"] = float(err.mean()) * 100.0
    out["depth_median_cm"] = float(err.median()) * 100.0
    out["color_mae"] = float((res[0]["color"] - obj.color).abs().mean())
    m_pred = torch.cat([r["mask"] for r in res]) > 0.5
    m_true = torch.cat([obj.mask] + ([free.mask] if free is not None else [])) > 0.5
    out["mask_acc"] = float((m_pred == m_true).float().mean())
    out["n_pixels"] = int(m_true.numel())
    out["views"] = [int(i) for i in indices]
    return out


def fit_objects(
    views_list: list[ViewSet],
    model_cfg: ModelConfig | None = None,
    fit_cfg: FitConfig | None = None,
    progress: bool = True,
    init: ObjectModel | None = None,
    boxes: list[tuple[np.ndarray, np.ndarray]] | None = None,
) -> list[FitResult]:
    """Fit K = len(views_list) objects at once (one batched optimiser).

    Args:
        views_list: one ViewSet per object.
        init: optional K-object model to start from (e.g. priors from the library); its
            boxes are used and ``model_cfg`` is ignored.
        boxes: optional (box_min, box_max) per object instead of the views' boxes.
    Returns: one :class:`FitResult` per object, in order.
    """
    model_cfg = model_cfg or ModelConfig()
    cfg = fit_cfg or FitConfig()
    if not views_list:
        raise ValueError("fit_objects needs at least one ViewSet")
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    splits = [split_views(v.n_views, cfg.holdout_views) for v in views_list]
    if init is not None:
        model = init.to(device)
        model_cfg = model.cfg
        bxs = [(model._box64[0][k], model._box64[1][k]) for k in range(model.K)]
        if model.K != len(views_list):
            raise ValueError(f"init model stacks K={model.K}, got {len(views_list)} view sets")
    else:
        if boxes is not None and len(boxes) != len(views_list):
            raise ValueError(
                f"one box per view set: got {len(boxes)} boxes for {len(views_list)} view sets"
            )
        bxs = boxes or [object_box(v, s[0], model_cfg) for v, s in zip(views_list, splits)]
        model = ObjectModel(
            model_cfg,
            np.stack([b[0] for b in bxs]),
            np.stack([b[1] for b in bxs]),
            backend=cfg.backend,
            seed=cfg.seed,
        ).to(device)
    model.backend = cfg.backend if init is None else model._backend
    pools = [RayPool(v, b[0], b[1], s[0]) for v, b, s in zip(views_list, bxs, splits)]
    for i, p in enumerate(pools):
        if p.n_object == 0:
            raise ValueError(f"object {i}: no object pixel with depth in its views")
    n_free = cfg.rays_free if all(p.n_free > 0 for p in pools) else 0
    n_obj = cfg.rays - n_free if n_free == 0 else cfg.rays_masked
    rngs = [np.random.default_rng(cfg.seed) for _ in pools]
    gens = [torch.Generator(device=device).manual_seed(cfg.seed) for _ in pools]
    opt = torch.optim.AdamW(
        model.param_groups(cfg.lr_grid, cfg.lr_mlp, cfg.weight_decay), betas=(0.9, 0.999), eps=1e-8
    )
    chunk = _chunk_size(
        cfg, device, model.K, n_obj * (cfg.n_near + cfg.n_surface) + n_free * cfg.n_free
    )
    curves: list[list[dict]] = [[] for _ in pools]
    t_start = time.perf_counter()
    it = range(cfg.steps)
    if progress:
        from online.progress import progress as _bar

        it = _bar(it, desc=f"fit K={model.K}", unit="step", leave=False)
    step_s = []
    for step in it:
        t_step = time.perf_counter()
        draws = [p.draw(r, n_obj, n_free, device) for p, r in zip(pools, rngs)]
        opt.zero_grad(set_to_none=True)
        parts = []
        for a in range(0, model.K, chunk):  # gradients accumulate: Σ over chunks = Σ over objects
            sl = slice(a, a + chunk)
            loss, lg = step_loss(model, draws[sl], gens[sl], cfg, sl)
            loss.backward()
            parts.append(lg)
        logs = {k: torch.cat([p[k] for p in parts]) for k in parts[0]}
        opt.step()
        step_s.append(time.perf_counter() - t_step)
        if step % cfg.log_every == 0 or step == cfg.steps - 1:
            vals = {k: v.cpu().numpy() for k, v in logs.items()}
            check_finite_losses(vals, step)
            for k in range(model.K):
                curves[k].append({"step": step, **{n: float(v[k]) for n, v in vals.items()}})
    elapsed = time.perf_counter() - t_start
    model.eval()
    results = []
    singles = model.split()
    for k, single in enumerate(singles):
        check_finite_model(single, k, cfg.steps)
    for k, (views, (fit_idx, held_idx)) in enumerate(zip(views_list, splits)):
        report = {
            "steps": cfg.steps,
            "rays_per_step": n_obj + n_free,
            "rays_object": n_obj,
            "rays_free": n_free,
            "batch_k": model.K,
            "backend": model.backend,
            "device": str(device),
            "seconds": elapsed,
            "seconds_per_object": elapsed / model.K,
            "steps_per_s": cfg.steps / elapsed if elapsed > 0 else None,
            "median_step_s": float(np.median(step_s)) if step_s else None,
            "box_min": bxs[k][0].tolist(),
            "box_max": bxs[k][1].tolist(),
            "n_views_fit": int(len(fit_idx)),
            "final_loss": curves[k][-1] if curves[k] else None,
            "loss_curve": curves[k],
            "heldout": heldout_errors(model, views, held_idx, k, cfg),
            "fit_config": to_dict(cfg),
        }
        results.append(
            FitResult(
                model=singles[k],
                report=report,
                fit_views=fit_idx,
                K=views.K[fit_idx],
                T_world_cam=views.T_world_cam[fit_idx],
                hw=views.hw,
            )
        )
    return results


def fit_object(
    views: ViewSet,
    model_cfg: ModelConfig | None = None,
    fit_cfg: FitConfig | None = None,
    progress: bool = True,
) -> FitResult:
    """Fit one object (:func:`fit_objects` with K = 1)."""
    return fit_objects([views], model_cfg, fit_cfg, progress)[0]
