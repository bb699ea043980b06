"""The per-object render stage: ``clean/mesh.ply`` → ``views.h5`` + ``contact_sheet.png``."""

from __future__ import annotations

import time

import numpy as np

from online.cliformat import old_spelling
from online.progress import progress
from online.views import write_views
from pipeline.engine.stage import Stage, StageContext
from pipeline.render import render_object
from pipeline.render.mesh import load_mesh
from pipeline.render.render_config import BACKENDS, RenderConfig
from pipeline.render.sheet import write_contact_sheet


class RenderStage(Stage):
    """Render ``cfg.views`` one-sided views of the cleaned mesh with ``cfg.backend``."""

    name = "render"
    version = 1
    config_cls = RenderConfig
    upstream = ("clean",)
    main_output = "views.h5"
    key_ignores = ("threads",)

    @classmethod
    def add_cli_args(cls, parser) -> None:
        """``--render-backend``, ``--views``, ``--resolution`` (config defaults when not given;
        ``--backend``: the old spelling of ``--render-backend``)."""
        g = parser.add_argument_group("render")
        a = g.add_argument(
            "--render-backend",
            dest="render_backend",
            choices=BACKENDS,
            default=None,
            help="renderer (default: the workflow's, else raycast)",
        )
        old_spelling(g, a, "--backend")
        g.add_argument(
            "--views",
            dest="render_views",
            type=int,
            default=None,
            metavar="N",
            help="views per object (default: the workflow's, else 40)",
        )
        g.add_argument(
            "--resolution",
            dest="render_resolution",
            type=int,
            default=None,
            metavar="PX",
            help="image width = height in pixels (default: the workflow's, else 1024)",
        )

    @classmethod
    def cli_overrides(cls, args) -> dict:
        """Config field → value from the flags of :meth:`add_cli_args` (None = not given)."""
        return {
            "backend": getattr(args, "render_backend", None),
            "views": getattr(args, "render_views", None),
            "resolution": getattr(args, "render_resolution", None),
        }

    def run(self, ctx: StageContext) -> dict:
        """Load and check the mesh (InputError before anything is written), render, write."""

        cfg: RenderConfig = ctx.config
        mesh = load_mesh(ctx.inputs["clean"] / "mesh.ply")
        t0 = time.perf_counter()
        with _progress(cfg.views, f"render {ctx.obj.id} ({cfg.backend})") as step:
            views = render_object(mesh, cfg, progress=step, uint8_color=True)
        render_s = time.perf_counter() - t0
        write_views(
            ctx.out_dir / self.main_output, views, compression=cfg.compression, threads=cfg.threads
        )
        write_contact_sheet(ctx.out_dir / "contact_sheet.png", views, tile=cfg.sheet_tile)
        cover = views.mask.reshape(views.n_views, -1).mean(axis=1)
        summary = {
            "backend": cfg.backend,
            "views": views.n_views,
            "resolution": cfg.resolution,
            "faces": int(len(mesh.faces)),
            "render_seconds": round(render_s, 3),
            "total_seconds": round(time.perf_counter() - t0, 3),
            "mask_fraction_min": float(cover.min()),
            "mask_fraction_mean": float(cover.mean()),
            "empty_views": int((cover == 0).sum()),
        }
        for k in ("rays_per_second", "variant", "device"):
            if k in views.meta:
                v = views.meta[k]
                summary[k] = float(v) if isinstance(v, (float, np.floating)) else v
        return summary


class _progress:
    """A tqdm bar over the views (silent when stderr is not a terminal)."""

    def __init__(self, total: int, desc: str):
        self.total, self.desc = total, desc

    def __enter__(self):

        self.bar = progress(
            total=self.total, desc=self.desc, unit="view", leave=False, disable=None
        )
        return lambda: self.bar.update(1)

    def __exit__(self, *exc):
        self.bar.close()
        return False
