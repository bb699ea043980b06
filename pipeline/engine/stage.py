"""What a per-object stage is, for the DAG runner (:mod:`pipeline.engine.dag`).

A stage is a class with a ``name``, a code ``version`` (bump it whenever a change of code changes
its outputs: every cached output of that stage then becomes stale), a dataclass ``config_cls``,
the names of the ``upstream`` stages whose outputs it reads, and ``run(ctx)``.

``run`` writes its files into ``ctx.out_dir`` — a temporary folder that the runner renames into
``WORKDIR/objects/<id>/<stage>/`` once ``run`` returns, together with ``done.json`` (the content
key, a digest of the outputs, the summary ``run`` returned) and ``config.yaml`` (the resolved
config). ``run`` must be a pure function of its upstream outputs and its config: that is what
makes the content key valid. It raises :class:`online.errors.InputError` on bad input, or
:class:`Dropped` to say the object is not a library object (the clean stage uses this).

Heavy imports (bpy, mitsuba, open_clip, pymeshlab ...) belong inside ``run``, never at module top:
``priorlib --help`` and ``priorlib status`` must stay fast and work without the extras.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar


class Dropped(Exception):
    """Raised by a stage's ``run`` to drop the object from the library, with a reason."""

    def __init__(self, reason: str, detail: dict | None = None):
        super().__init__(reason)
        self.reason = reason
        self.detail = detail or {}


@dataclass
class ObjectInfo:
    """One object (instance) of the source, as found by ingest."""

    id: str
    """Object id, unique in the build (Replica: ``"obj_0042"`` for instance 42; folder: file stem)."""
    class_name: str = "unknown"
    """Semantic class name (Replica ``class_name``; folder sources: ``"unknown"`` or a sidecar)."""
    source: str = ""
    """Where the object came from (file path, and instance id for a scene)."""
    instance_id: int | None = None
    """Replica instance id (``objects[].id``), None for mesh folders."""
    extra: dict = field(default_factory=dict)
    """Anything else ingest knows (class id, ...)."""


@dataclass
class StageContext:
    """Everything a stage's ``run`` may use."""

    obj: ObjectInfo
    """The object being processed."""
    out_dir: Path
    """Temporary folder to write the outputs into (renamed into place by the runner)."""
    inputs: dict[str, Path]
    """Upstream stage name → that stage's final output folder for this object."""
    config: Any
    """This stage's dataclass config."""
    workdir: Path
    """The build's work directory (read-only for stages; write only into ``out_dir``)."""
    configs: dict[str, Any] = field(default_factory=dict)
    """All stage configs of the workflow, read-only (e.g. render reads nothing of fit)."""


class Stage:
    """Base class of per-object stages; subclasses set the class attributes and ``run``."""

    name: ClassVar[str]
    """Stage name, as used on the command line and in ``objects/<id>/<name>/``."""
    version: ClassVar[int] = 1
    """Code version; part of the content key."""
    config_cls: ClassVar[type]
    """Dataclass config of this stage."""
    upstream: ClassVar[tuple[str, ...]] = ()
    """Stages whose outputs (for the same object) this stage reads."""
    main_output: ClassVar[str | None] = None
    """File name of the main output, listed by ``priorlib status --json``."""
    key_ignores: ClassVar[tuple[str, ...]] = ()
    """Config fields that do not change the outputs (threads, progress): not in the content key."""

    def run(self, ctx: StageContext) -> dict:  # pragma: no cover - interface
        """Do the work, write into ``ctx.out_dir``; return a JSON-able summary."""
        raise NotImplementedError


@dataclass
class IndexEntry:
    """One kept object, as handed to a global stage (the index): its info and stage outputs."""

    obj: ObjectInfo
    """The object."""
    dirs: dict[str, Path]
    """Per-object stage name → final output folder (``objects/<id>/<stage>/``)."""
    records: dict[str, dict]
    """Per-object stage name → its ``done.json`` (has ``key``, ``digest``, ``summary``)."""


class GlobalStage:
    """Base class of stages over all kept objects at once (the index stage).

    The runner calls ``run(entries, config, out_path, build_meta)`` in the driver process once
    every per-object stage is done; it is skipped when its content key (its version, config and
    the digests of all inputs) is unchanged and ``out_path`` is still the file it wrote (its
    size and stat recorded in ``done.json``, else its SHA-256: a truncated, replaced or foreign
    file is rebuilt). ``run`` writes ``out_path``
    atomically (temporary name, then rename) and returns a JSON-able summary.
    """

    name: ClassVar[str]
    """Stage name."""
    version: ClassVar[int] = 1
    """Code version; part of the content key."""
    config_cls: ClassVar[type]
    """Dataclass config of this stage."""
    upstream: ClassVar[tuple[str, ...]] = ()
    """Per-object stages whose outputs it reads."""

    def run(self, entries: list[IndexEntry], config: Any, out_path: Path, build_meta: dict) -> dict:
        """Write ``out_path`` from the entries; return a summary."""
        raise NotImplementedError  # pragma: no cover - interface
