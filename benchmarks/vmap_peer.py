"""vMAP's own code beside ``priorlib-map`` on the same frames: both maps scored by ``priorlib
evaluate`` (the ``vmap`` protocol, which matches vMAP's eval_3D_obj.py, and ``whole``), with the
CPU seconds per frame of each.

    python benchmarks/vmap_peer.py --vmap-src PATH [--scene assets/demo_scene] [--frames 200]
        [--width 480] [--config workflows/paper-map.yaml] [--priorlib-args "--max-side 256"]
        [--vmap-background] [--vmap-python PY] [--keep NEW_DIR]
        [--out benchmarks/results/vmap_peer.json]

About 6 minutes for the demo's 200 frames on 2 cores, 12 for six objects.

``PATH`` is a checkout of https://github.com/kxhit/vMAP, fetched by you; it is never vendored nor
changed: the benchmark copies it to a temporary folder and makes six small changes there, none
to vMAP's algorithm (each must match vMAP's text exactly once, else the run stops naming it):

1. no Open3D window (train.py opens one unconditionally);
2. ``get_bound`` passes ``depth_scale=1.0`` (Open3D >= 0.17 divides float depth by it, which
   collapses every mesh bound onto the cameras);
3. ``trainer.eval_points`` joins chunks by concatenation (per-point lists need > 22 GB);
4. with ``do_bg`` 0, the background id 0 is skipped: vMAP would otherwise fit it as one more
   32-wide object. vMAP's object models do not depend on its background model (their own
   parameters, their own loss terms), so this changes no object's map, only the time. Give
   ``--vmap-background`` to run vMAP with its background MLP, as its Replica config does;
5. a timing hook: the process CPU time at the end of each frame's training;
6. ``np.float``, ``np.int`` and ``np.bool`` restored as the builtins (numpy >= 1.24 removed
   them; vis.py and utils.py use them).

vMAP's Replica settings otherwise (configs/Replica/config_replica_room0_vMAP.json): 20
iterations a frame, 120 rays per object, keyframes every 25th frame, buffer 20, window 5,
meshes at 5 mm at the last frame; devices ``cpu``; the camera of the generated sequence.
vMAP needs opencv-python, imgviz (< 1.8), bidict and matplotlib beside torch, open3d, trimesh,
scikit-image: ``--vmap-python`` is an interpreter that has them (default: this one).

CPU per frame is the process's CPU time over the frames' training, meshing excluded (vMAP: its
timing hook; priorlib: report.json's per-frame seconds times the process's CPU over wall). The
sequence is ``priorlib make-sequence`` of ``--scene``: a circle of ``--frames`` poses.

Prints a table and writes JSON (benchmarks/common.py).
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.common import mesh_pieces, write_result  # noqa: E402

_PREAMBLE = """\
import time as _pl_time


class _NoWindow:  # priorlib's vmap_peer: no Open3D window
    def __getattr__(self, name):
        return lambda *a, **k: _NoWindow()


def _pl_clock(frame_id, log_dir):  # priorlib's vmap_peer: CPU time at each frame's end
    with open(log_dir + "/pl_clock.txt", "a") as f:
        f.write(f"{frame_id} {_pl_time.perf_counter()} {_pl_time.process_time()}\\n")


update_vmap_model = False
import numpy as _pl_np  # priorlib's vmap_peer: the aliases numpy 1.24 removed (vis.py, utils.py)

_pl_np.float, _pl_np.int, _pl_np.bool = float, int, bool
"""

# (file, vMAP's text, what replaces it): each must occur exactly once
PATCHES = [
    ("train.py", "vis3d = open3d.visualization.Visualizer()", "vis3d = _NoWindow()"),
    (
        "vmap.py",
        "intrinsic=intrinsic_open3d, extrinsic=T_CW)",
        "intrinsic=intrinsic_open3d, extrinsic=T_CW, depth_scale=1.0)",
    ),
    (
        "trainer.py",
        "alpha.extend(alpha_k.detach().squeeze())",
        "alpha.append(alpha_k.detach().reshape(-1))",
    ),
    (
        "trainer.py",
        "color.extend(color_k.detach().squeeze())",
        "color.append(color_k.detach().reshape(-1, 3))",
    ),
    ("trainer.py", "alpha = torch.stack(alpha)", "alpha = torch.cat(alpha)"),
    ("trainer.py", "color = torch.stack(color)", "color = torch.cat(color)"),
    (
        "train.py",
        "obj_id = int(obj_id)\n",
        "obj_id = int(obj_id)\n                    if obj_id == 0 and not cfg.do_bg:\n"
        "                        continue\n",
    ),
    (
        "train.py",
        "        # live vis mesh\n",
        "        _pl_clock(frame_id, log_dir)\n        # live vis mesh\n",
    ),
]


def patch_vmap(src: Path, dst: Path) -> None:
    """Copy vMAP's checkout ``src`` to ``dst`` and make the changes of the module docstring."""
    if not (src / "train.py").is_file():
        sys.exit(f"{src}: not a vMAP checkout (no train.py)")
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns(".git", "logs"))
    for name, old, new in PATCHES:
        path = dst / name
        text = path.read_text()
        if text.count(old) != 1:
            sys.exit(f"{src / name}: expected {old.strip()!r} once, found {text.count(old)}")
        path.write_text(text.replace(old, new))
    train = dst / "train.py"
    text = train.read_text()
    cut = text.index("if __name__")
    train.write_text(text[:cut] + _PREAMBLE + "\n\n" + text[cut:])


def vmap_config(src: Path, seq: Path, out: Path, background: bool) -> Path:
    """vMAP's own Replica config (from its checkout) for the generated sequence: devices
    ``cpu``, no live window, the sequence's camera, ``do_bg`` as asked."""
    from PIL import Image

    cfg = json.loads((src / "configs" / "Replica" / "config_replica_room0_vMAP.json").read_text())
    K = json.loads((seq / "camera.json").read_text())["K"]
    w, h = Image.open(seq / "rgb" / "rgb_0.png").size
    cfg["dataset"]["path"] = str(seq)
    cfg["trainer"].update(train_device="cpu", data_device="cpu", do_bg=int(background))
    cfg["vis"].update(vis_device="cpu", live_vis=0)
    cfg["camera"].update(w=w, h=h, fx=K[0][0], fy=K[1][1], cx=K[0][2], cy=K[1][2])
    path = out / "config_vmap.json"
    path.write_text(json.dumps(cfg, indent=1))
    return path


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_vmap(src: Path, seq: Path, tmp: Path, frames: int, python: str, background: bool) -> dict:
    """Run vMAP's train.py on ``seq``; its final object meshes as a priorlib map folder."""
    code = tmp / "vmap_code"
    patch_vmap(src, code)
    log = tmp / "vmap_log"
    log.mkdir()
    cfg = vmap_config(src, seq, tmp, background)
    cpu0, t0 = _children_cpu(), time.perf_counter()
    with open(tmp / "vmap_stdout.txt", "w") as f:
        p = subprocess.run([python, "train.py", "--config", str(cfg), "--logdir", str(log)],
                           cwd=code, stdout=f, stderr=subprocess.STDOUT)  # fmt: skip
    wall, cpu = time.perf_counter() - t0, _children_cpu() - cpu0
    if p.returncode != 0:
        tail = (tmp / "vmap_stdout.txt").read_text()[-3000:]
        sys.exit(f"vMAP's train.py failed ({p.returncode}):\n{tail}")
    clock = [list(map(float, ln.split())) for ln in (log / "pl_clock.txt").read_text().splitlines()]
    # frame i's line is written after its training, before the last frame's meshing
    train_cpu = clock[-1][2] - clock[0][2]
    train_wall = clock[-1][1] - clock[0][1]
    mapdir = tmp / "vmap_map" / "meshes"
    mapdir.mkdir(parents=True)
    import trimesh

    for f in sorted((log / "scene_mesh").glob(f"frame_{frames - 1}_obj*.obj")):
        iid = int(f.stem.split("_obj")[1])
        if iid != 0:  # 0: the background
            trimesh.load(f, process=False).export(mapdir / f"obj_{iid:04d}.ply")
    return {
        "cpu_s_per_frame": round(train_cpu / (len(clock) - 1), 3),
        "wall_s_per_frame": round(train_wall / (len(clock) - 1), 3),
        "process_cpu_s": round(cpu, 1),
        "process_wall_s": round(wall, 1),
        "mesh_pieces": mesh_pieces(mapdir),
        "map": tmp / "vmap_map",
    }


def run_priorlib(seq: Path, tmp: Path, config: Path, extra: list[str]) -> dict:
    """``priorlib-map SEQ --config CONFIG`` (objects only) and its timing."""
    out = tmp / "priorlib_map"
    cpu0, t0 = _children_cpu(), time.perf_counter()
    subprocess.run([sys.executable, "-m", "online.mapping.cli", str(seq), "-o", str(out),
                    "--config", str(config), "--quiet", *extra], check=True, cwd=ROOT)  # fmt: skip
    wall, cpu = time.perf_counter() - t0, _children_cpu() - cpu0
    timing = json.loads((out / "report.json").read_text())["timing"]
    frame_s = timing["frame_seconds"]
    share = cpu / wall  # the process's cores busy over its life, applied to the frames' wall
    return {
        "cpu_s_per_frame": round(sum(frame_s[1:]) / (len(frame_s) - 1) * share, 3),
        "wall_s_per_frame": round(sum(frame_s[1:]) / (len(frame_s) - 1), 3),
        "process_cpu_s": round(cpu, 1),
        "process_wall_s": round(wall, 1),
        "mesh_pieces": mesh_pieces(out / "meshes"),
        "map": out,
    }


def score(mapdir: Path, scene: Path, seq: Path, K) -> dict:
    """``priorlib evaluate`` of ``mapdir``: per protocol, the mean and per-object figures."""
    fx, fy, cx, cy = K[0][0], K[1][1], K[0][2], K[1][2]
    subprocess.run([sys.executable, "-m", "pipeline.cli", "evaluate", str(mapdir), "--scene",
                    str(scene), "--sequence", str(seq), "--protocol", "vmap", "whole", "seen",
                    "--intrinsics", *map(str, (fx, fy, cx, cy)), "--quiet"],
                   check=True, cwd=ROOT)  # fmt: skip
    doc = json.loads((mapdir / "eval" / "metrics.json").read_text())
    keys = ("accuracy_cm", "completion_cm", "cr_1cm")
    return {
        p: {
            "mean": {k: round(doc[p]["mean"][k], 3) for k in keys},
            "objects": {o: {k: round(v[k], 3) for k in keys} for o, v in doc[p]["objects"].items()},
            "missing": doc[p].get("missing", []),
        }
        for p in ("vmap", "whole", "seen")
        if p in doc
    }


def common_means(rows: dict) -> dict:
    """Per protocol, each run's mean over the objects both runs mapped (and which those are)."""
    out = {}
    for proto in rows["vmap"]["score"]:
        objs = set.intersection(*(set(r["score"][proto]["objects"]) for r in rows.values()))
        out[proto] = {"objects": sorted(objs)}
        for name, r in rows.items():
            per = [r["score"][proto]["objects"][o] for o in objs]
            out[proto][name] = (
                {k: round(sum(p[k] for p in per) / max(len(per), 1), 3) for k in per[0]}
                if per
                else {}
            )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vmap-src", type=Path, required=True, help="a checkout of kxhit/vMAP")
    ap.add_argument(
        "--vmap-python",
        default=sys.executable,
        help="an interpreter with vMAP's requirements (default: this one)",
    )
    ap.add_argument(
        "--vmap-background",
        action="store_true",
        help="run vMAP with its background MLP (its Replica config's do_bg 1)",
    )
    ap.add_argument("--scene", type=Path, default=ROOT / "assets" / "demo_scene")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--width", type=int, default=480)
    ap.add_argument("--config", type=Path, default=ROOT / "workflows" / "paper-map.yaml")
    ap.add_argument(
        "--priorlib-args",
        default="--max-side 256",
        help="more priorlib-map flags, one string (default: vMAP's 256 mesh points)",
    )
    ap.add_argument("--keep", type=Path, default=None, help="keep the maps in this new folder")
    ap.add_argument("--out", type=Path,
                    default=ROOT / "benchmarks" / "results" / "vmap_peer.json")  # fmt: skip
    args = ap.parse_args()
    if args.keep is not None and args.keep.exists():
        sys.exit(f"{args.keep}: exists; --keep takes a new folder")
    tmp = Path(tempfile.mkdtemp(prefix="vmap_peer_"))
    try:
        seq = tmp / "sequence"
        subprocess.run([sys.executable, "-m", "pipeline.cli", "make-sequence", str(args.scene),
                        "-o", str(seq), "--frames", str(args.frames), "--width", str(args.width)],
                       check=True, cwd=ROOT)  # fmt: skip
        K = json.loads((seq / "camera.json").read_text())["K"]
        print(f"vMAP on {args.frames} frames ...", flush=True)
        rows = {"vmap": run_vmap(args.vmap_src.resolve(), seq, tmp, args.frames,
                                 args.vmap_python, args.vmap_background)}  # fmt: skip
        print("priorlib-map ...", flush=True)
        rows["priorlib"] = run_priorlib(seq, tmp, args.config.resolve(), args.priorlib_args.split())
        for r in rows.values():
            r["score"] = score(r.pop("map"), args.scene, seq, K)
        common = common_means(rows)
        v, p = common["vmap"]["vmap"], common["vmap"]["priorlib"]
        relation = {
            "more_accurate": p["accuracy_cm"] < v["accuracy_cm"],
            "completion_within_10pct": p["completion_cm"] <= 1.1 * v["completion_cm"],
            "less_cpu_per_frame": rows["priorlib"]["cpu_s_per_frame"]
            < rows["vmap"]["cpu_s_per_frame"],
        }
        doc = {
            "frames": args.frames,
            "size": [args.width, round(args.width * 680 / 1200)],
            "vmap_background": args.vmap_background,
            "runs": rows,
            "common": common,
            "paper_relation": relation,
        }
        write_result(args.out, doc, args=args, default=str)
        print(f"\n{args.frames} frames of {args.scene.name}, mean over {common['vmap']['objects']}")
        print("| run | protocol | acc cm | comp cm | CR@1cm % | CPU s / frame | mesh pieces |")
        print("|---|---|---|---|---|---|---|")
        for name, r in rows.items():
            for proto in common:
                m = common[proto][name]
                print(f"| {name} | {proto} | {m['accuracy_cm']:.2f} | {m['completion_cm']:.2f} | "
                      f"{m['cr_1cm']:.1f} | {r['cpu_s_per_frame']:.2f} | "
                      f"{sum(r['mesh_pieces'].values())} |")  # fmt: skip
        print("paper's relation:", relation)
        if args.keep is not None:
            shutil.copytree(tmp, args.keep)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
