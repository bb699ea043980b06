"""What a mapping run tells an observer while it runs: the loop of :mod:`online.mapping.run`
calls one :class:`RunObserver` at each frame, prior try and final mesh, and at the end.

:class:`RunObserver` does nothing (a run without a recording);
:func:`online.mapping.run.open_observer` gives the one a
:class:`~online.mapping.config.RunConfig` asks for: :class:`RerunLog
<online.mapping.rerunlog.RerunLog>` with ``--rerun OUT.rrd`` / ``--rerun-spawn`` (the ``rerun``
extra, imported only then: a missing package is :class:`~online.errors.MissingExtraError`
before any frame is read).
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["RunObserver"]


class RunObserver:
    """The calls a run makes; each does nothing here. ``n`` is the frame's number in the
    sequence (as report.json names frames)."""

    def on_start(self, camera: dict, n_frames: int) -> None:
        """Before the first frame: the sequence's camera (report.json's ``camera``) and how
        many frames will be mapped."""

    def on_frame(self, n: int, frame, rep: dict, mapper, seconds: float) -> None:
        """After ``mapper.add_frame(frame)`` (a :class:`~online.sequences.Frame`, eroded as
        mapped) returned ``rep`` (observed, keyframes, restarts) in ``seconds``."""

    def on_prior_try(self, n: int, iid: int, entry: dict, mapper) -> None:
        """A finished prior try for object ``iid`` (its report.json entry: match, fitness,
        accepted, ``candidates`` ...), at frame ``n`` (when it was applied to the map)."""

    def on_mesh(self, iid: int, mesh) -> None:
        """Track ``iid``'s final mesh (world frame, as written to ``meshes/``)."""

    def on_end(self, out_tmp: Path) -> None:
        """The run's output is complete in ``out_tmp`` (the folder about to replace the
        output): finish what was recorded."""

    def close(self) -> None:
        """Always called last, also after an error: release what is held."""
