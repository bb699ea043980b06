"""The flag groups of ``priorlib-map`` that have a concern of their own: how a recording is
read (:mod:`online.sequences.recording`), masks that are a segmenter's or none
(:mod:`online.mapping.associate`, :mod:`online.mapping.segment`), a rerun recording of the run
(:mod:`online.mapping.rerunlog`). :mod:`online.mapping.cli` builds the parser with them."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_recording_args(p: argparse.ArgumentParser) -> None:
    """``--masks``, ``--poses``, ``--odometry``, ``--max-dt``, ``--depth-scale``, the topics,
    ``--world-frame``."""
    r = p.add_argument_group("recordings (TUM folders, ROS bags; docs/recordings.md)")
    r.add_argument(
        "--masks",
        type=Path,
        default=None,
        metavar="DIR",
        help="instance masks: one PNG per colour frame named by its stem (TUM: the colour "
        "file's; a bag: the frame number), 8/16-bit ids or RGB (R + 256 G + 65536 B), "
        "0 = none; DIR/classes.json "
        "(id → class name) sends background classes to 0",
    )
    r.add_argument(
        "--poses",
        type=Path,
        default=None,
        metavar="FILE",
        help="a trajectory replacing the sequence's own poses (any layout): TUM format "
        "(timestamp tx ty tz qx qy qz qw, interpolated at each frame's stamp; a layout "
        "without stamps: the frame number) or vMAP's traj_w_c.txt (a 4x4 per frame)",
    )
    r.add_argument(
        "--odometry",
        action="store_true",
        help="track the camera from the frames (Open3D; online/sequences/odometry.py) for a "
        "recording without poses: the world is the first camera's frame",
    )
    r.add_argument(
        "--max-dt",
        type=float,
        default=0.02,
        metavar="S",
        help="colour and depth stamps pair within S seconds (TUM's associate.py)",
    )
    r.add_argument(
        "--depth-scale",
        type=float,
        default=None,
        metavar="UNITS",
        help="16-bit depth units per metre (default: TUM 5000, ROS 16UC1 1000)",
    )
    for what in ("rgb", "depth", "info", "pose"):
        r.add_argument(
            f"--{what}-topic",
            default=None,
            metavar="TOPIC",
            help={
                "rgb": "a bag's colour topic (default: /camera/color/image_raw or the only one)",
                "depth": "a bag's depth topic, registered to colour (default: "
                "/camera/aligned_depth_to_color/image_raw or the only registered one)",
                "info": "a bag's CameraInfo topic (default: the colour topic's camera_info)",
                "pose": "a bag's PoseStamped / Odometry topic of the colour optical frame, "
                "or /tf (default: the only one, else /tf + /tf_static)",
            }[what],
        )
    r.add_argument(
        "--world-frame",
        default=None,
        metavar="NAME",
        help="a bag's poses from /tf: the tf frame they are in (default: the root of the "
        "colour optical frame's tree, e.g. map or odom)",
    )


def add_association_args(p: argparse.ArgumentParser) -> None:
    """``--associate`` and ``--segment``."""
    p.add_argument(
        "--associate",
        action="store_true",
        help="the masks are a segmenter's, numbered anew in each frame: give each object one "
        "id over the run (voxel overlap, Hungarian; tracks seen in < 3 frames dropped; "
        "docs/mapper.md)",
    )
    p.add_argument(
        "--segment",
        choices=["geometric"],
        default=None,
        help="no masks: objects are what stands apart from the large planes in each frame's "
        "depth (implies --associate; docs/mapper.md)",
    )


def add_rerun_args(p: argparse.ArgumentParser) -> None:
    """``--rerun``, ``--rerun-spawn``, ``--rerun-mesh-every``."""
    v = p.add_argument_group("a rerun recording of the run (the rerun extra; docs/mapper.md)")
    v.add_argument(
        "--rerun",
        type=Path,
        default=None,
        metavar="FILE",
        help="log the run to a rerun file: per frame colour, depth, masks, camera, boxes, "
        "prior tries, background points; meshes as they form and at the end "
        "(open it: rerun OUT.rrd)",
    )
    v.add_argument(
        "--rerun-spawn",
        action="store_true",
        help="also stream the run to a rerun viewer started for it (needs a display)",
    )
    v.add_argument(
        "--rerun-mesh-every",
        type=int,
        default=10,
        metavar="N",
        help="log every object's mesh every N frames at twice --voxel (0: only the final "
        "meshes; default 10)",
    )


def segment_config(args: argparse.Namespace):
    """``--segment``'s settings, None without it."""
    from online.mapping.associate import association_configs

    return association_configs(bool(args.segment), False)[0]


def associate_config(args: argparse.Namespace, mapper):
    """``--associate``'s settings (the mapper's ignored ids pass through), None without it
    (:func:`online.mapping.associate.association_configs`)."""
    from online.mapping.associate import association_configs

    ignore = getattr(mapper, "ignore_ids", ())
    return association_configs(bool(args.segment), args.associate, ignore)[1]
