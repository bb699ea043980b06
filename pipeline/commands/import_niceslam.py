"""``priorlib import-niceslam SRC --instances-from SCENE -o SEQ``: NICE-SLAM's Replica frames
with instance masks, in vMAP's layout.

NICE-SLAM's Replica folders (:mod:`online.sequences.niceslam`: ``results/frame%06d.jpg``,
``results/depth%06d.png`` at 6553.5 per metre, ``traj.txt``) hold no instance masks. This
command ray casts the Replica scene's semantic mesh (``SCENE/habitat/mesh_semantic.ply`` +
``info_semantic.json``, one-sided as ``make-sequence``) at each frame's pose and camera: the
instance id of a pixel is its hit face's ``object_id``, its class the instance's class
(``id_to_label``). It writes vMAP's layout (:mod:`online.sequences`): the frames' own colour and
depth (depth re-encoded in millimetres), the rendered ``semantic_instance/`` and
``semantic_class/``, ``traj_w_c.txt``, ``camera.json`` and the scene's class table
(``info_semantic.json``), atomically. ``priorlib-map SEQ`` then maps it.

The frames' depth is checked against the mesh: a pixel whose measured depth and the rendered
one differ by more than ``tolerance`` (5 cm: a mask edge, a pose off) keeps its rendered id
but loses its depth (neither surface nor empty space for the mapper); a frame where fewer than
half of the pixels with depth agree is refused (wrong scene or poses), naming its depth file.
This lives in ``pipeline/`` (not ``online/``) because it reads the scene mesh with the
pipeline's PLY reader; mapping stays in ``online/``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from online.camera import camera_rays
from online.cliformat import add_intrinsics, add_max_frames, add_out, plain
from online.errors import InputError
from online.raycast import OneSidedCaster
from online.sequences import Frame, write_vmap_replica
from online.sequences.niceslam import NiceSlamReplica
from pipeline.scenes.make_sequence import _labels
from pipeline.sources.ingest import load_replica_mesh

MIN_AGREEMENT = 0.5
"""Least share of a frame's pixels with depth whose depth the mesh reproduces."""


class _ClassImages:
    """The class images of the frames rendered so far, handed to the writer one by one (each
    dropped once taken), so a 2000-frame sequence is not held in memory."""

    def __init__(self) -> None:
        self.pending: dict[int, np.ndarray] = {}

    def __getitem__(self, i: int) -> np.ndarray:
        return self.pending.pop(i)


def import_niceslam(
    src: str | Path,
    scene: str | Path,
    out: str | Path,
    frames: int = 0,
    K: np.ndarray | None = None,
    tolerance: float = 0.05,
) -> dict:
    """Convert (module docstring). frames: the first N (0 = all); K (3, 3): the camera
    (Replica's by default). Returns a summary (frames, size, objects seen, the share of pixels
    with depth that agree with the mesh)."""

    if not tolerance > 0:
        raise InputError(None, f"tolerance must be > 0 metres, got {tolerance}")
    seq = NiceSlamReplica(src, K)
    m = load_replica_mesh(Path(scene))
    V, tris, oid = m["vertices"], m["triangles"], m["object_id"]
    labels = _labels(m["info"], oid)
    caster = OneSidedCaster(V, tris)
    n = len(seq) if frames <= 0 else min(frames, len(seq))
    classes = _ClassImages()
    stats = {"agree": 0, "valid": 0, "seen": set(), "hw": None}

    def render():
        for i in range(n):
            color, depth, Ki, T = seq.rgbd(i)
            H, W = depth.shape
            o, d = camera_rays(Ki, T, W, H)
            t, prim, _ = caster.trace_world(o, d)
            hit = prim >= 0
            inst = np.zeros(H * W, np.int64)
            inst[hit] = oid[prim[hit]]
            cls = np.zeros(H * W, np.int64)
            cls[hit] = np.maximum(labels[prim[hit]], 0)
            dz = depth.reshape(-1)
            valid = dz > 0
            agree = valid & hit & (np.abs(np.where(hit, t, 0.0) - dz) <= tolerance)
            share = agree.sum() / max(1, valid.sum())
            if valid.any() and share < MIN_AGREEMENT:
                raise InputError(
                    seq.root / "results" / f"depth{i:06d}.png",
                    f"only {100 * share:.0f} % of its depths lie within "
                    f"{100 * tolerance:g} cm of {m['path']} at the frame's pose: is "
                    "this the scene of these frames?",
                )
            stats["agree"] += int(agree.sum())
            stats["valid"] += int(valid.sum())
            stats["seen"].update(np.unique(inst[agree]).tolist())
            stats["hw"] = (H, W)
            classes.pending[i] = cls.reshape(H, W)
            keep = np.where(valid & ~agree, 0.0, dz).reshape(H, W)
            yield Frame(color, keep.astype(np.float32), inst.reshape(H, W), Ki, T)

    table = [
        c
        for c in m["info"].get("classes") or []
        if isinstance(c, dict) and "id" in c and "name" in c
    ]
    write_vmap_replica(out, render(), classes, class_table=table or None)
    H, W = stats["hw"]
    return {
        "frames": n,
        "width": W,
        "height": H,
        "K": seq.K.tolist(),
        "objects_seen": sorted(int(x) for x in stats["seen"] - {0}),
        "depth_agreeing": round(stats["agree"] / max(1, stats["valid"]), 4),
    }


def register(subparsers) -> None:
    """Add the ``import-niceslam`` subcommand."""
    p = subparsers.add_parser(
        "import-niceslam",
        description=plain(__doc__.split("\n\n")[0]),
        help="NICE-SLAM's Replica frames + masks rendered from the scene -> vMAP's sequence layout",
    )
    p.add_argument(
        "src", type=Path, metavar="SRC", help="NICE-SLAM Replica folder (results/, traj.txt)"
    )
    p.add_argument(
        "--instances-from",
        dest="scene",
        type=Path,
        required=True,
        metavar="SCENE",
        help="the Replica scene of these frames (habitat/mesh_semantic.ply)",
    )
    add_out(p, "the sequence folder to write")
    add_max_frames(p)
    add_intrinsics(p, "camera (default: Replica's)")
    p.add_argument(
        "--tolerance",
        type=float,
        default=0.05,
        metavar="M",
        help="metres between measured and rendered depth for a pixel to agree",
    )
    p.set_defaults(func=_cmd)


def _cmd(args: argparse.Namespace) -> int:
    K = None
    if args.intrinsics:
        fx, fy, cx, cy = args.intrinsics
        if not (fx > 0 and fy > 0):
            raise InputError(None, f"--intrinsics: FX and FY must be > 0, got {fx}, {fy}")
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    summary = import_niceslam(args.src, args.scene, args.out, args.max_frames, K, args.tolerance)
    print(json.dumps(summary))
    return 0
