"""The fit stage: an object model fitted to the object's renders (issue 4, paper §3.2).

Reads ``<render>/views.h5`` (:func:`online.views.read_views`), fits the model with
:func:`online.model.fitting.fit_object` (paper settings by default: 500 AdamW steps × 9600 rays,
lr 5e-3 / 3.5e-4, weight decay 0.1), and writes into the stage folder:

* ``model.safetensors`` — parameters + model config + box + the fit views' K / poses
  (:func:`online.model.store.save_model`);
* ``fit_report.json`` — loss curve, timings, held-out view depth error;
* ``mesh.ply`` — a preview mesh (marching cubes on a ``preview_grid``³ grid), when enabled.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Literal

from online.atomic import write_text
from online.cliformat import add_device, add_fit_backend
from online.configs import check_bounds
from online.errors import InputError
from online.model.config import FitConfig, ModelConfig
from online.model.store import save_model
from online.views import read_views
from pipeline.engine.stage import Stage, StageContext


@dataclass
class FitStageConfig(FitConfig):
    """Fit stage settings: the :class:`FitConfig` fields, the model, and the preview mesh."""

    model: ModelConfig = field(default_factory=ModelConfig)
    """Architecture of the object model."""
    free_space: Literal["box", "to_depth"] = "to_depth"
    """The library fit's mask-0 rule (issue 25): vMAP's occluder rule, as the paper's online
    profile — a mask-0 ray is empty only up to its measured depth + ``free_margin``. A mesh
    render's mask-0 pixels have no depth, so for mesh objects it is the box rule; a sequence
    object's mask-0 pixels keep what they measured, so nothing behind an occluder is carved."""
    preview_mesh: bool = True
    """Also write ``mesh.ply`` (marching cubes at ``preview_grid``³, coloured)."""
    preview_grid: int = 64
    """Grid points per axis of the preview mesh (64³ as RO-MAP's protocol)."""
    progress: bool = False
    """Show a progress bar of the fitting steps."""
    batch: int = 0
    """Objects fitted together in one batched optimiser (0 = auto: 8 on a GPU, 1 on the CPU,
    where batching gains nothing — docs/model.md). Not in the content key: a batch computes
    what one-by-one fits compute, up to float rounding."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.batch < 0 or self.preview_grid < 2:
            raise ValueError(
                f"batch must be >= 0 and preview_grid >= 2, got {self.batch}, {self.preview_grid}"
            )
        check_bounds("fit", self, batch=(0, 4096), preview_grid=(2, 1024))


class FitDiverged(RuntimeError):
    """An object's fit whose losses or parameters became NaN or infinite: its fit fails (exit
    1 naming it), no model is written, nothing is indexed for it."""


class FitStage(Stage):
    """Per-object fitting of the neural object model from its rendered views."""

    name = "fit"
    version = 1
    config_cls = FitStageConfig
    upstream = ("render",)
    main_output = "model.safetensors"
    key_ignores = ("progress", "batch")
    batch_field = "batch"

    @classmethod
    def add_cli_args(cls, parser) -> None:
        g = parser.add_argument_group("fit")
        g.add_argument(
            "--steps",
            type=int,
            default=None,
            metavar="N",
            help="optimisation steps (default: the workflow's; the paper's 500)",
        )
        g.add_argument(
            "--rays",
            type=int,
            default=None,
            metavar="N",
            help="rays per step (default: the workflow's; the paper's 9600)",
        )
        add_fit_backend(g, of="workflow")
        add_device(g, of="workflow")
        g.add_argument(
            "--fit-batch",
            dest="fit_batch",
            type=int,
            default=None,
            metavar="N",
            help="objects fitted together (0 = auto: 8 on a GPU, 1 on the CPU; default: the "
            "workflow's)",
        )

    @classmethod
    def cli_overrides(cls, args) -> dict:
        keys = {
            "steps": "steps",
            "rays": "rays",
            "backend": "fit_backend",
            "device": "device",
            "batch": "fit_batch",
        }
        return {k: getattr(args, a, None) for k, a in keys.items()}

    @staticmethod
    def run_config(cfg: FitStageConfig, execution) -> FitStageConfig:
        """The config a fit runs with, as keyed (issue 27): on the CPU the torch / kernel thread
        count changes the fitted tensors (their reductions), so ``threads: 0`` is resolved
        here, from the workflow alone — ``execution.threads_per_worker``, else the cores
        divided by ``execution.workers`` (one per core when 0: one thread each) — never from
        the number of objects of a run. A cached fit made with another count is stale. On a
        GPU (``device`` cuda, or auto with an NVIDIA device) it is left as it is."""
        import dataclasses
        import os

        gpu = cfg.device.startswith("cuda") or (
            cfg.device == "auto" and os.path.exists("/dev/nvidiactl")
        )
        if cfg.threads > 0 or gpu:
            return cfg
        cores = os.cpu_count() or 1
        n = execution.threads_per_worker or max(1, cores // (execution.workers or cores))
        return dataclasses.replace(cfg, threads=n)

    @staticmethod
    def resolve_batch(cfg: FitStageConfig) -> int:
        """``batch``, or for 0: 8 when the fit runs on a GPU, else 1. ``device: auto`` counts
        as a GPU when an NVIDIA device node exists (the driver need not import torch)."""
        if cfg.batch > 0:
            return cfg.batch
        import os

        gpu = cfg.device.startswith("cuda") or (
            cfg.device == "auto" and os.path.exists("/dev/nvidiactl")
        )
        return 8 if gpu else 1

    def run(self, ctx: StageContext) -> dict:
        """Fit one object (:func:`online.model.fitting.fit_object`)."""
        return self.run_batch([ctx])[0]

    def run_batch(self, ctxs: list[StageContext]) -> list[dict]:
        """Fit the objects of ``ctxs`` together (:func:`online.model.fitting.fit_objects`: stacked
        models, one optimiser); each context gets its own outputs."""
        from online.model.fitting import Diverged, fit_objects

        cfg: FitStageConfig = ctxs[0].config
        views = [_read(ctx) for ctx in ctxs]
        fit_cfg = FitConfig.__new__(FitConfig)  # cfg's FitConfig fields, checked when cfg was
        fit_cfg.__dict__.update({k: getattr(cfg, k) for k in FitConfig.__dataclass_fields__})
        try:
            results = fit_objects(views, cfg.model, fit_cfg, progress=cfg.progress)
        except Diverged as exc:  # a failure of that object (exit 1), not bad input: no output
            raise FitDiverged(str(exc)) from exc
        except ValueError as exc:
            raise InputError(ctxs[0].inputs["render"] / "views.h5", str(exc)) from exc
        return [_write(ctx, res, cfg) for ctx, res in zip(ctxs, results)]


def _read(ctx: StageContext):
    """The object's rendered views, checked."""

    path = ctx.inputs["render"] / "views.h5"
    if not path.is_file():
        raise InputError(path, "views file not found (run the render stage first)")
    views = read_views(path, uint8_color=True)  # the ray pool keeps bytes: 4× less memory
    if not views.mask.any():
        raise InputError(path, "no view shows the object (all masks are empty)")
    return views


def _write(ctx: StageContext, res, cfg: FitStageConfig) -> dict:
    """Write one fitted object's outputs into ``ctx.out_dir``. Returns its summary."""

    save_model(
        ctx.out_dir / "model.safetensors",
        res.model,
        {"object_id": ctx.obj.id, "class_name": ctx.obj.class_name, "views": res.store_meta()},
    )
    report = dict(res.report, object_id=ctx.obj.id)
    summary = {
        "seconds": round(report["seconds_per_object"], 2),
        "final_loss": report["final_loss"]["total"] if report["final_loss"] else None,
        "heldout_depth_mae_cm": report["heldout"].get("depth_mae_cm"),
        "backend": report["backend"],
    }
    if cfg.preview_mesh:
        from online.model.extract import extract_mesh

        mesh = extract_mesh(res.model, grid=cfg.preview_grid)
        summary["preview_faces"] = int(len(mesh.faces))
        if len(mesh.faces):
            mesh.export(ctx.out_dir / "mesh.ply", file_type="ply")
    write_text(ctx.out_dir / "fit_report.json", json.dumps(report, indent=1))
    return summary
