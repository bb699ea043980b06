"""Which reader reads a sequence folder: the layouts, registered by their reader modules, and
:func:`open_sequence`, the one place a sequence is opened (``priorlib-map``, ``priorlib build``,
``priorlib evaluate``).

A layout is a name, a test that recognises its folders and a function that opens one. A new
layout is a reader module in this package that calls :func:`register` at import (and one import
line in ``online/sequences/__init__.py``); ``--layout NAME`` and ``auto`` detection then work in
every command.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from online.errors import InputError

__all__ = ["LAYOUTS", "Layout", "detect_layout", "open_sequence", "register"]


@dataclass(frozen=True)
class Layout:
    """One sequence layout."""

    name: str
    """Its ``--layout`` name."""
    detect: Callable[[Path], bool]
    """Whether a folder is in this layout (``auto``)."""
    open: Callable[..., object]
    """``open(path, K=None, filter_depth=None)`` → a
    :class:`~online.sequences.base.SequenceReader`; ``filter_depth`` None: the layout's default."""
    refuse: Callable[[Path], InputError] | None = None
    """For a layout that cannot be mapped as it is (no instance masks): the error to raise."""
    priority: int = 0
    """Detection order, highest first (the fallback layout lowest)."""
    takes_options: bool = False
    """Whether ``open`` takes ``options=`` (a
    :class:`~online.sequences.recording.RecordingOptions`: masks, topics, pairing; the
    recording layouts)."""


LAYOUTS: dict[str, Layout] = {}
"""Name → layout, in registration order."""

DEFAULT = "replica"
"""The layout of a folder no test recognises (its reader names what is missing)."""


def register(layout: Layout) -> Layout:
    """Add a layout (called by its reader module at import)."""
    LAYOUTS[layout.name] = layout
    return layout


def detect_layout(path: Path) -> str | None:
    """The name of the layout whose test recognises ``path``, or None."""
    for lay in sorted(LAYOUTS.values(), key=lambda x: -x.priority):
        if lay.detect(Path(path)):
            return lay.name
    return None


def open_sequence(
    path: Path,
    layout: str = "auto",
    K=None,
    filter_depth: bool | None = None,
    K_source: str = "--intrinsics",
    options=None,
    say: bool = True,
):
    """The reader of ``path`` in ``layout`` (``auto``: the detected one, else Replica's).

    ``K`` (3, 3) replaces the sequence's own camera (``K_source`` says where it came from, for
    messages); ``filter_depth`` the layout's default depth filter (ScanNet's: on). A layout
    without instance masks (NICE-SLAM's) raises its refusal. ``options``
    (:class:`~online.sequences.recording.RecordingOptions`): masks, topics and pairing for
    the recording layouts (an InputError for another layout), and ``poses``, a trajectory
    file replacing any layout's poses (:func:`~online.sequences.recording.with_pose_file`).
    With ``say``, the reader's notes (frames left out, no masks) go to stderr, once."""
    import sys

    from online.sequences.recording import RecordingOptions, with_pose_file

    path = Path(path)
    options = RecordingOptions() if options is None else options
    name = detect_layout(path) or DEFAULT if layout == "auto" else layout
    if name not in LAYOUTS:
        raise InputError(path, f"unknown layout {name!r} (known: {sorted(LAYOUTS)})")
    lay = LAYOUTS[name]
    if lay.refuse is not None:
        raise lay.refuse(path)
    if lay.takes_options:
        seq = lay.open(path, K=K, filter_depth=filter_depth, options=options)
    else:
        if options.recording_only():
            takers = sorted(n for n, v in LAYOUTS.items() if v.takes_options)
            raise InputError(
                path,
                f"{', '.join(options.recording_only())}: for the {' and '.join(takers)} "
                f"layouts, not {name}",
            )
        seq = lay.open(path, K=K, filter_depth=filter_depth)
    if K is not None:
        seq.K_source = K_source
    if options.poses is not None:
        seq = with_pose_file(seq, options.poses)
    if options.odometry:
        from online.sequences.odometry import with_odometry

        seq = with_odometry(seq)
    if say:
        for note in seq.notes:
            print(f"{path}: note: {note}", file=sys.stderr)
    return seq


def reopen_as_mapped(path: Path, layout: str, K, record: dict, trajectory: Path, numbers):
    """The recording ``path`` as a mapping run read it: its run's options (``record``, from
    :meth:`~online.sequences.recording.RecordingOptions.as_record`; masks left out: depth is what is read again) and its
    frames ``numbers`` at the poses of the run's ``trajectory`` (row k: frame ``numbers[k]``,
    no interpolation, so stamps rounded in the file do not matter). InputError naming the
    trajectory when its rows and the frames differ."""
    from dataclasses import fields

    from online.sequences.recording import (
        RecordingOptions,
        Reposed,
        read_tum_trajectory,
    )

    keys = {f.name for f in fields(RecordingOptions)} - {"masks", "odometry", "poses"}
    opt = RecordingOptions(**{k: v for k, v in record.items() if k in keys}, poses=Path(trajectory))
    seq = LAYOUTS[layout].open(Path(path), K=K, filter_depth=False, options=opt)
    _, T = read_tum_trajectory(trajectory)
    keep = [seq.index_of(n) for n in numbers]
    if len(T) != len(numbers) or None in keep:
        raise InputError(
            trajectory,
            f"{len(T)} poses for the {len(numbers)} frames report.json lists, or frames "
            f"{path} does not have: not the recording the map ran on",
        )
    return Reposed(seq, keep, T, {"source": "file", "path": str(Path(trajectory).resolve())})
