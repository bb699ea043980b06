"""The work directory of a build: its layout, owned here and spelled nowhere else.

::

    WORKDIR/
      .lock                        one build at a time (:mod:`pipeline.engine.lock`)
      source.json                  the source the directory was built from
      workflow.yaml                the workflow of the last build (reused by later commands)
      last_run.json                the events of the last run
      ingest/manifest.json         the objects found in the source, kept or dropped
      ingest/<id>.npz              each kept object's raw arrays
      objects/<id>/<stage>/        one object's stage output, ``done.json`` last
      <global stage>/done.json     a global stage's record (``index/``)
      reports/clean_report.json    every instance, kept or dropped, and why
      library.h5                   the library, when no other path is given

Stage outputs appear only complete: each is written under a ``.tmp-*`` name and renamed into
place (:func:`online.atomic.atomic_dir`); :meth:`WorkDir.sweep` removes leftovers of killed
builds.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from online.atomic import sweep_tmp

DONE = "done.json"
"""The record a stage output folder is complete with (key, inputs, digest, status)."""


@dataclass(frozen=True)
class WorkDir:
    """Paths of one work directory (module docstring). Nothing is created by asking."""

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @classmethod
    def for_library(cls, library: str | Path) -> WorkDir:
        """The default work directory of a library file: ``LIB.h5.work`` beside it."""
        lib = Path(library)
        return cls(lib.with_name(lib.name + ".work"))

    # --- files of the build -----------------------------------------------------------------
    @property
    def lock(self) -> Path:
        return self.root / ".lock"

    @property
    def source(self) -> Path:
        return self.root / "source.json"

    @property
    def workflow(self) -> Path:
        return self.root / "workflow.yaml"

    @property
    def last_run(self) -> Path:
        return self.root / "last_run.json"

    @property
    def clean_report(self) -> Path:
        return self.root / "reports" / "clean_report.json"

    @property
    def default_library(self) -> Path:
        return self.root / "library.h5"

    # --- ingest ----------------------------------------------------------------------------
    @property
    def ingest(self) -> Path:
        return self.root / "ingest"

    @property
    def manifest(self) -> Path:
        return self.ingest / "manifest.json"

    def raw(self, obj_id: str) -> Path:
        """An ingested object's raw arrays."""
        return self.ingest / f"{obj_id}.npz"

    # --- stage outputs ---------------------------------------------------------------------
    @property
    def objects(self) -> Path:
        return self.root / "objects"

    def object(self, obj_id: str) -> Path:
        """The folder of one object's stage outputs."""
        return self.objects / obj_id

    def stage(self, obj_id: str, stage: str) -> Path:
        """Final output folder of one object's stage."""
        return self.objects / obj_id / stage

    def done(self, obj_id: str, stage: str) -> Path:
        """The ``done.json`` of one object's stage."""
        return self.stage(obj_id, stage) / DONE

    def global_stage(self, name: str) -> Path:
        """The folder of a global stage's record (``index``)."""
        return self.root / name

    def fitted_model(self, obj_id: str) -> Path:
        """The fit stage's model of an object (what ``priorlib mesh WORKDIR ID`` reads)."""
        return self.stage(obj_id, "fit") / "model.safetensors"

    # --- whole directory -------------------------------------------------------------------
    def is_built(self) -> bool:
        """Whether an ingest ran here (``ingest/manifest.json``)."""
        return self.manifest.is_file()

    def not_one(self) -> str:
        """Why this is not a work directory, for an InputError: a library file names the work
        directory beside it (``LIB.h5.work``), which the commands on a work directory want."""
        beside = WorkDir.for_library(self.root)
        if self.root.is_file() and beside.is_built():
            return f"a library file, not its work directory: use {beside.root}"
        if self.root.is_file():
            return (
                f"a file, not a work directory (a library's is LIB.h5.work beside it; "
                f"{beside.root} is not one)"
            )
        return "not a priorlib work directory (run 'priorlib clean SRC -o WORKDIR' first)"

    def is_ours(self) -> bool:
        """Whether anything of a priorlib work directory is here (so writing is safe)."""
        return any(
            p.exists() for p in (self.source, self.lock, self.workflow, self.ingest, self.objects)
        )

    def sweep(self) -> None:
        """Remove leftovers of killed builds (call while holding the lock)."""
        sweep_tmp(self.objects)
        sweep_tmp(self.ingest)
