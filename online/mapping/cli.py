"""``priorlib-map SEQUENCE -o OUT [--library LIB.h5 --encoder CLIP.onnx]``: map a sequence.

Reads a posed RGB-D sequence with instance masks (vMAP's Replica layout or a ScanNet export,
:mod:`online.sequences`; ScanNet depth gets the paper's outlier filter), maps every object (:class:`online.mapping.mapper.ObjectMapper`) and writes,
atomically (a temporary folder renamed into place):

* ``OUT/meshes/obj_<id>.ply`` (``obj_0004``: :mod:`online.ids`) (or ``.glb``, Y-up as glTF: :mod:`online.gltf`): each object's
  surface, world frame, coloured;
* ``OUT/report.json``: per object the frames it was seen in, keyframes, restarts, prior tries,
  steps taken and frames paused (``--pause``);
  the wall-clock seconds of mapping (reading frames included), each frame's ``add_frame`` seconds
  (``timing.frame_seconds``, with their median and 95th percentile) and of mesh extraction;
* ``OUT/config.yaml``: the mapper settings used.

``--method tsdf`` maps the same frames with the paper's baseline instead, object-level TSDF
fusion (:mod:`online.mapping.tsdf`, one Open3D volume per object at ``--voxel``), into the same output;
``--method tsdf-scene`` fuses every pixel into one scene volume (the paper's scene-level TSDF
row, Table 3: 1 cm by default) into ``OUT/meshes/scene.ply``.

Meshes: marching cubes at ``--voxel`` (5 mm; ``--max-side 256``: at most 256 points per axis,
the paper's vMAP protocol) over each model's box, or on ``--grid`` points per axis over the
object's own box with the paper's 10 % margin (RO-MAP's 64³); ``--keep-cavities`` (or
``fill_cavities: false`` in ``--config``) turns the one mesh post-processing off.

``--seeds N`` maps the sequence N times with the mapper seeds s, s + 1, ... (s: the config's
``seed``) into ``OUT/seed_<k>/`` (each a complete output as above) and lists them in
``OUT/seeds.json``; ``priorlib evaluate`` and ``priorlib compare`` then give the mean and
spread over the runs (the paper averages its scene-level results over 5 runs).

With ``--library``, each new object's first ``--prior-tries`` keyframes are matched to the
library and registered (:func:`online.register.check_prior`); an accepted prior is mapped from
then on. ``--retrieval clip`` (with ``--encoder``, the ONNX image tower the library was
embedded with: ``priorlib export-clip``): CLIP cosine ≥ the library's threshold
(:class:`online.retrieval.Retriever`), the best match registered. ``--retrieval geometry`` (no
weights): a shortlist by box extents and colours, the best few registered
(:mod:`online.geometry_retrieval`). ``auto`` (default): clip when an encoder is given and the
library has embeddings, else geometry. ``report.json``'s ``priors`` lists every registration
try (candidate, shortlist score, fitness, reprojection ratio, accepted, seconds).
With ``--async-priors`` that runs in a worker thread while mapping goes on (the paper's
suggestion; :class:`online.mapping.priors.PriorSearch`). With ``--library`` and ``--oracle-priors``
retrieval and registration are ground truth, as in the paper's tables: an object starts from
the library object built from its own instance.
Objects whose mesh comes out empty (too few optimisation steps, a mesh that cannot be
extracted) are named on stderr and listed in ``report.json``'s ``no_surface`` with the reason;
instances seen but never mapped (under ``min_pixels``, ignored) are listed after the summary
line and in ``report.json``'s ``not_mapped``, each with why.
Exit codes: 0 ok, 1 no object has a surface (or none was observed; the output is still written
and says why), 2 bad input (the message names the file and the problem).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from online.cliformat import (
    add_device,
    add_fit_backend,
    add_intrinsics,
    add_max_frames,
    add_out,
    finish_parser,
    intrinsics_arg,
    plain,
    version,
)
from online.errors import InputError, MissingExtraError
from online.ids import instance_arg
from online.mapping.cliargs import (
    add_association_args,
    add_recording_args,
    add_rerun_args,
    associate_config,
    segment_config,
)
from online.mapping.config import (
    MeshConfig,
    PriorsConfig,
    RerunConfig,
    RunConfig,
    apply_overrides,
    nest_legacy,
    read_profile,
    set_dotted,
)
from online.mapping.run import METHODS, map_run
from online.o3dlog import open3d_to_log
from online.sequences import LAYOUTS, RecordingOptions

ALIASES = {
    "rays": ("fit.rays", None),
    "device": ("fit.device", None),
    "fit_backend": ("fit.backend", None),
    "keyframe_every": ("keyframes.every", None),
    "steps_per_frame": ("steps_per_frame", None),
    "pause": ("pause.enabled", None),
    "ignore": ("ignore_ids", lambda ids: sorted({0, *ids})),
    "background": ("background.enabled", lambda on: True if on else None),
    "keep_cavities": ("fill_cavities", lambda keep: False if keep else None),
    "background_box": ("background.box", lambda b: [list(b[:3]), list(b[3:])]),
    "background_kind": ("background.kind", None),
}
"""The short flags that set a method setting: flag (its dest) → (dotted key, value from the
flag's; None: not given). Every other setting: ``--set KEY=VALUE``."""


def build_parser(prog: str = "priorlib-map") -> argparse.ArgumentParser:
    """The parser of ``priorlib-map`` (also ``priorlib map``: ``prog``)."""
    p = argparse.ArgumentParser(prog=prog, description=plain(__doc__.split("\n\n")[0]))
    p.add_argument(
        "sequence",
        type=Path,
        metavar="SEQUENCE",
        help="sequence folder (vMAP Replica layout, a ScanNet export, a TUM RGB-D folder) or "
        "a ROS bag (.bag, .mcap, a ROS 2 bag folder): docs/recordings.md",
    )
    p.add_argument(
        "--layout",
        choices=["auto", *LAYOUTS],
        default="auto",
        help="sequence layout (auto: ScanNet when intrinsic/intrinsic_depth.txt exists, "
        "TUM when rgb.txt and depth.txt do, rosbag for a .bag / .mcap / metadata.yaml, "
        "NICE-SLAM's Replica when traj.txt and results/ do: refused, it has no instance masks)",
    )
    add_recording_args(p)
    p.add_argument(
        "--ignore",
        type=instance_arg,
        nargs="*",
        default=None,
        metavar="ID",
        help="instance ids that are not objects, 4 or obj_0004 (default: 0)",
    )
    add_out(p, "the output folder to write (meshes/, report.json, config.yaml)")
    p.add_argument(
        "--method",
        choices=["neural", "tsdf", "tsdf-scene"],
        default="neural",
        help="neural: the object models (default); tsdf: the paper's baseline, "
        "object-level TSDF fusion (Open3D) at --voxel; tsdf-scene: one TSDF volume "
        "for the whole scene (Table 3's TSDF row, 1 cm)",
    )
    add_intrinsics(p, "camera intrinsics (default: Replica's 600 600 599.5 339.5)")
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="YAML",
        help="mapper settings (YAML, e.g. a run's config.yaml or workflows/paper-map.yaml); "
        "flags and --set override it",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="any setting of the method's config by its dotted key, the value as YAML, e.g. "
        "--set pause.steps=100 --set fit.lr_grid=1e-2 (repeatable; after the flags)",
    )
    p.add_argument(
        "--erode",
        type=int,
        default=0,
        metavar="PX",
        help="drop object depths within PX pixels of another id (the paper's mask "
        "erosion for real sequences; 0 = off)",
    )
    add_association_args(p)
    add_max_frames(p)
    p.add_argument("--stride", type=int, default=1, metavar="K", help="use every k-th frame")
    p.add_argument(
        "--rays",
        type=int,
        default=None,
        metavar="N",
        help="rays per object and step (default: the config's, 9600)",
    )
    p.add_argument(
        "--keyframe-every",
        type=int,
        default=None,
        metavar="N",
        help="keyframe interval in frames (default: the config's, 25)",
    )
    p.add_argument(
        "--steps-per-frame",
        type=int,
        default=None,
        metavar="N",
        help="optimisation steps per frame (default: the config's, 3)",
    )
    p.add_argument(
        "--pause",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="pause objects out of view once they have had pause.steps "
        "steps on their keyframes, until seen again (default: on, pause.enabled; "
        "--no-pause steps every object every frame, as the paper)",
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--voxel",
        type=float,
        default=None,
        metavar="M",
        help="mesh voxel size in metres (default: 0.005; tsdf-scene: 0.01)",
    )
    g.add_argument(
        "--grid",
        type=int,
        default=None,
        metavar="N",
        help="mesh grid points per axis over the object's box + 10 %% (RO-MAP: 64)",
    )
    p.add_argument(
        "--max-side",
        type=int,
        default=None,
        metavar="N",
        help="at most N mesh points per axis at --voxel (the vMAP protocol: 256)",
    )
    p.add_argument(
        "--keep-cavities",
        action="store_true",
        help="do not fill enclosed empty space before meshing (no post-processing)",
    )
    p.add_argument(
        "--seeds",
        type=int,
        default=1,
        metavar="N",
        help="map N times with seeds s, s+1, ... into OUT/seed_<k>/ (default 1)",
    )
    p.add_argument("--format", choices=["ply", "glb"], default="ply", help="mesh file format")
    p.add_argument(
        "--background",
        action="store_true",
        help="also map the background (ignored ids) into meshes/background.*",
    )
    p.add_argument(
        "--background-box",
        type=float,
        nargs=6,
        default=None,
        metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
        help="world box of the background model (a bound per scene, as vMAP's "
        "configs); default: from its first observation, grown online",
    )
    p.add_argument(
        "--background-kind",
        choices=["hashgrid", "vmap_mlp"],
        default=None,
        help="the background's model: hashgrid (default: the object model, larger "
        "tables) or vmap_mlp (vMAP's MLP with positional encoding, its rays and "
        "parameters: the paper's, set by workflows/paper-map*.yaml)",
    )
    p.add_argument(
        "--background-voxel",
        type=float,
        default=0.02,
        metavar="M",
        help="background mesh voxel size in metres",
    )
    p.add_argument("--library", type=Path, default=None, metavar="LIB", help="prior library (.h5)")
    p.add_argument(
        "--encoder",
        type=Path,
        default=None,
        metavar="ONNX",
        help="CLIP image encoder (.onnx, priorlib export-clip)",
    )
    p.add_argument(
        "--retrieval",
        choices=["auto", "clip", "geometry"],
        default=None,
        help="how --library objects are found: clip (--encoder, a library with "
        "embeddings), geometry (box extents and colours, no weights needed), auto "
        "(default: clip when both are there, else geometry)",
    )
    p.add_argument(
        "--prior-tries", type=int, default=3, metavar="N", help="keyframes tried per object"
    )
    p.add_argument(
        "--async-priors",
        action="store_true",
        help="retrieve and register in a worker thread while mapping goes on "
        "(the paper's suggestion); accepted priors start between frames",
    )
    p.add_argument(
        "--oracle-priors",
        action="store_true",
        help="ground-truth retrieval and registration (the paper's tables): each "
        "object starts from the library object of its instance id, in its stored "
        "frame (a library built from this scene); no encoder needed",
    )
    p.add_argument(
        "--save-models",
        action="store_true",
        help="also write each object's model, box, frame and keyframe poses into "
        "OUT/models/ (priorlib build OUT -o LIB.h5 makes library entries of them)",
    )
    add_rerun_args(p)
    add_device(p)
    add_fit_backend(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")

    return finish_parser(p, version())


def main(argv: list[str] | None = None, prog: str = "priorlib-map") -> int:
    args = build_parser(prog).parse_args(argv)
    command = [prog, *(sys.argv[1:] if argv is None else argv)]
    try:
        with open3d_to_log():  # Open3D's warnings to the log, not into stdout's results
            return map_run(run_config(args, command))
    except (InputError, MissingExtraError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the disk filled up, or turned read-only, during the work
        from online.outcheck import disk_error_exit

        return disk_error_exit(exc, prog)


def run_config(args: argparse.Namespace, command: list[str] | None = None) -> RunConfig:
    """The :class:`RunConfig` of parsed flags: ``--config``'s settings, the short flags
    (:data:`ALIASES`) and ``--set`` over them; InputError (exit 2) on anything out of range."""
    if args.device is not None:
        from online.model.config import check_device_name
        from online.model.fitting import resolve_device

        try:
            check_device_name(args.device)
            resolve_device(args.device)
        except ValueError as exc:
            raise InputError(None, f"--device: {exc}") from exc
    K = intrinsics_arg(args.intrinsics) if args.intrinsics else None
    try:
        mesh = MeshConfig(args.voxel, args.grid, args.max_side, args.background_voxel, args.format)
        priors = PriorsConfig(
            args.library,
            args.encoder,
            args.retrieval,
            args.prior_tries,
            args.async_priors,
            args.oracle_priors,
        )
        rerun = RerunConfig(args.rerun, args.rerun_spawn, args.rerun_mesh_every)
    except InputError:
        raise
    except ValueError as exc:
        raise InputError(None, str(exc)) from exc
    mapper = method_config(args)
    try:
        recording = RecordingOptions(
            args.masks,
            args.max_dt,
            args.depth_scale,
            args.rgb_topic,
            args.depth_topic,
            args.info_topic,
            args.pose_topic,
            args.poses,
            args.odometry,
            args.world_frame,
        )
    except ValueError as exc:
        raise InputError(None, str(exc)) from exc
    try:
        return RunConfig(
            args.sequence,
            args.out,
            args.method,
            mapper,
            args.config,
            args.layout,
            K,
            args.max_frames,
            args.stride,
            args.erode,
            mesh,
            priors,
            args.seeds,
            args.save_models,
            args.quiet,
            command or ["priorlib-map"],
            recording=recording,
            associate=associate_config(args, mapper),
            segment=segment_config(args),
            rerun=rerun,
        )
    except ValueError as exc:
        raise InputError(None, str(exc)) from exc


def method_config(args: argparse.Namespace):
    """The method's settings: ``--config`` (with its ``extends``), the short flags, then
    ``--set``; InputError naming the file (or the flag) when a key or value is wrong."""
    method = METHODS[args.method]
    try:
        data = {} if args.config is None else read_profile(args.config)
        if method.name == "neural":  # earlier releases' flat keys, in their groups
            data = nest_legacy(data)
    except (OSError, ValueError) as exc:
        raise InputError(
            args.config, f"not a mapper config ({' '.join(str(exc).split())})"
        ) from exc
    given = {}  # dotted key → the flag that set it
    for dest, (key, convert) in ALIASES.items():
        value = getattr(args, dest)
        value = value if convert is None or value is None else convert(value)
        if value is None:
            continue
        own, flag = method.key(key), "--" + dest.replace("_", "-")
        if own is None:
            raise InputError(None, f"{flag} is for --method neural, not {args.method}")
        set_dotted(data, own, value)
        given[own] = flag
    try:
        data = apply_overrides(data, args.overrides)
    except ValueError as exc:
        raise InputError(None, str(exc)) from exc
    try:
        return method.config(data)
    except (ValueError, TypeError) as exc:
        problem = " ".join(str(exc).split())
        flags = [f for k, f in given.items() if k.rpartition(".")[2] in problem]
        if flags:  # a flag's value out of range: name the flag
            raise InputError(None, f"{flags[0]}: {problem}") from exc
        raise InputError(args.config, f"bad mapper settings: {problem}") from exc


if __name__ == "__main__":
    raise SystemExit(main())
