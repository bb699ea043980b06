"""The sequence ``priorlib evaluate``'s seen protocols cull with: which one (``--sequence``, else
the map's report.json's), read as the map read it (its camera, its frames; a TUM folder or a
bag with the run's recording options at MAP/trajectory.txt's poses), and its frames' depth."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from online.cliformat import intrinsics_arg
from online.errors import InputError
from online.progress import progress
from online.sequences import open_sequence as _open
from online.sequences.layouts import reopen_as_mapped


def sequence_path(args, report: dict) -> Path | None:
    if args.sequence is not None:
        return args.sequence
    seq = report.get("sequence")
    if seq is not None and not isinstance(seq, str):
        raise InputError(args.map / "report.json", f"'sequence' must be a path, got {seq!r}")
    if seq and Path(seq).exists():  # a folder, or a bag file
        return Path(seq)
    if seq:
        import warnings

        warnings.warn(
            f"{args.map / 'report.json'}: its sequence {seq} is gone; give --sequence "
            "for the seen protocols",
            stacklevel=2,
        )
    return None


def _is_reports(args, report: dict, path: Path) -> bool:
    """Whether ``path`` is the sequence the map ran on (then its camera and frames apply)."""
    seq = report.get("sequence")
    return isinstance(seq, str) and Path(seq).resolve() == Path(path).resolve()


def _report_camera(args, report: dict) -> dict | None:
    """The camera report.json records (``{"K", "width", "height"}``), checked; None if none."""
    cam = report.get("camera")
    if cam is None:
        return None
    path = args.map / "report.json"
    try:
        K = np.asarray(cam["K"], np.float64).reshape(3, 3)
        W, H = int(cam["width"]), int(cam["height"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(path, f"'camera' needs a 3×3 K, width and height ({exc})") from exc
    if not (np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0 and W > 0 and H > 0):
        raise InputError(path, f"'camera' is not a camera: {cam}")
    return {"K": K, "width": W, "height": H}


def open_sequence(args, path: Path, report: dict):
    """The sequence to cull with and the frame indices to use, and what was used (a record).

    A vMAP Replica sequence or a ScanNet export (raw depth: culling tests measured depth). Its
    camera is ``--intrinsics``, else the one the map ran with (report.json, when ``path`` is the
    report's sequence), else the sequence's own; its images must fit that camera (exit 2). Its
    frames are those the map used (report.json's ``frame_numbers``), else all of them; every
    ``--stride``-th of them is culled with.
    """

    own = _is_reports(args, report, path)
    cam = _report_camera(args, report) if own else None
    K = None
    if args.intrinsics is not None:
        K = intrinsics_arg(args.intrinsics)
    elif cam is not None:
        K = cam["K"]
    source = "--intrinsics" if args.intrinsics is not None else "report.json"
    again = _recording_run(args, report) if own else None
    if again is not None:  # a TUM folder's or a bag's map: its run's options and poses
        layout, record, traj = again
        try:
            seq = reopen_as_mapped(path, layout, K, record, traj, report["frame_numbers"])
        except (TypeError, ValueError) as exc:
            if isinstance(exc, InputError):
                raise
            raise InputError(args.map / "report.json", f"'recording': {exc}") from exc
        if K is not None:
            seq.K_source = source
    else:
        seq = _open(path, K=K, filter_depth=False, K_source=source)  # raw depth
    used = seq.camera()  # InputError when the images do not fit the camera
    if cam is not None and (used["width"], used["height"]) != (cam["width"], cam["height"]):
        raise InputError(
            seq.depth_path(0),
            f"images are {used['width']}×{used['height']}, "
            f"but the map ran on {cam['width']}×{cam['height']} images "
            f"({args.map / 'report.json'})",
        )
    numbers = report.get("frame_numbers") if own else None
    if numbers is None:
        idx = list(range(len(seq)))
    else:
        idx = _frame_indices(args.map / "report.json", seq, numbers)
    idx = idx[:: max(1, args.stride)]
    record = {
        "sequence": str(path),
        "camera": used,
        "frames": len(idx),
        "frames_from": "report.json" if numbers is not None else "all",
    }
    return seq, idx, record


def _recording_run(args, report: dict):
    """(layout, recording options, MAP/trajectory.txt) of a map of a recording layout (a TUM
    folder, a bag: report.json's ``poses.layout`` and ``recording``), None for another map."""
    from online.sequences import LAYOUTS

    layout = (report.get("poses") or {}).get("layout")
    record = report.get("recording")
    traj = args.map / "trajectory.txt"
    lay = LAYOUTS.get(layout) if isinstance(layout, str) else None
    if lay is None or not lay.takes_options or not isinstance(record, dict):
        return None
    if not traj.is_file() or not isinstance(report.get("frame_numbers"), list):
        raise InputError(
            args.map, "a recording's map needs its trajectory.txt and frame_numbers to cull"
        )
    return layout, record, traj


def _frame_indices(report: Path, seq, numbers) -> list[int]:
    """Frame indices of the file numbers the map used; InputError when one is not there."""
    if not isinstance(numbers, list) or not all(
        isinstance(n, int) and not isinstance(n, bool) for n in numbers
    ):
        raise InputError(report, "'frame_numbers' must be a list of frame file numbers")
    idx = [seq.index_of(n) for n in numbers]
    missing = [n for n, i in zip(numbers, idx) if i is None]
    if missing:
        raise InputError(
            report,
            f"the map used frame(s) {missing[:5]} that the sequence "
            f"{seq.root} does not have: not the sequence it ran on",
        )
    return idx


def frames(seq, idx: list[int], quiet: bool = False):
    """(depth, K, T_world_cam) of the frames ``idx``, with a progress bar."""

    for i in progress(idx, desc="culling", unit="frame", leave=False, disable=quiet):
        yield seq.depth_frame(i)
