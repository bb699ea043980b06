"""Where the stages and the extra CLI commands live (imported lazily by name).

Order matters: per-object stages run in this order for each object, then the global index.
"""

from __future__ import annotations

import importlib

PER_OBJECT_STAGES: dict[str, str] = {
    "clean": "pipeline.clean:CleanStage",
    "render": "pipeline.render.stage:RenderStage",
    "fit": "pipeline.fit:FitStage",
    "embed": "pipeline.embed:EmbedStage",
}
"""Stage name → ``module:Class`` of a :class:`pipeline.stage.Stage` subclass."""

GLOBAL_STAGES: dict[str, str] = {
    "index": "pipeline.index:IndexStage",
}
"""Stages over all objects at once (run in the driver after the per-object stages)."""

EXTRA_COMMANDS: list[str] = [
    "pipeline.inspectcmd:register",
    "pipeline.meshcmd:register",
    "pipeline.export_clip:register",
    "pipeline.evalcmd:register",
    "pipeline.comparecmd:register",
    "pipeline.htmlreport:register",
]
"""``module:function`` that each add a subcommand: ``register(subparsers) -> None``; the
function sets ``func=`` on its parser, called as ``func(args) -> int``."""


def load(spec: str):
    """Import ``"module:attr"``."""
    mod, _, attr = spec.partition(":")
    return getattr(importlib.import_module(mod), attr)


def stage(name: str):
    """An instance of the stage named ``name``."""
    spec = PER_OBJECT_STAGES.get(name) or GLOBAL_STAGES.get(name)
    if spec is None:
        raise KeyError(
            f"unknown stage {name!r}; known: {list(PER_OBJECT_STAGES) + list(GLOBAL_STAGES)}"
        )
    return load(spec)()
