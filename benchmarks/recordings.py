"""Reading a ROS bag frame by frame: seconds per frame pair and the process's memory over the bag.

A generated bag (``--frames`` frames at ``--size``, rgb8 colour + 16UC1 aligned depth +
camera info + PoseStamped, the RealSense wrapper's names), written message by message with
rosbags' own writers as a ROS 1 ``.bag`` and a ROS 2 mcap bag; then each is opened with
:func:`online.sequences.open_sequence` (the index pass) and every frame read in order. Reports
the open seconds, the median and 95th percentile milliseconds of ``seq[i]`` and the RSS after
opening and every 50 frames (flat: a bag is streamed, never held). Targets (issue 23): the RSS
grows by at most 200 MB over a 2000-frame 640×480 bag and a frame pair reads in at most 10 ms
(median). Each bag is deleted once measured (a 2000-frame bag is 2.9 GB).

    python benchmarks/recordings.py [--frames 2000] [--size 640 480] [--kinds ros1 mcap]

Prints a table and writes ``benchmarks/results/recordings.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TARGETS = {"rss_growth_mb": 200.0, "read_ms_median": 10.0}
"""Issue 23's bounds: RSS growth over the bag (MB), median milliseconds of one ``seq[i]``."""


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def write(path: Path, kind: str, n: int, W: int, H: int) -> None:
    """The bag, one message at a time (nothing accumulated)."""
    from rosbags.typesys import Stores, get_typestore

    ros1 = kind == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    T = ts.types
    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    if ros1:
        from rosbags.rosbag1 import Writer

        w = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    K = np.array([[500.0, 0, W / 2 - 0.5], [0, 500.0, H / 2 - 0.5], [0, 0, 1]])
    rng = np.random.default_rng(0)

    def header(ns):
        st = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        Hd = T["std_msgs/msg/Header"]
        return Hd(seq=0, stamp=st, frame_id="cam") if ros1 else Hd(stamp=st, frame_id="cam")

    def image(ns, arr, enc):
        data = np.ascontiguousarray(arr).view(np.uint8).reshape(-1)
        return T["sensor_msgs/msg/Image"](
            header=header(ns), height=H, width=W, encoding=enc, is_bigendian=0,
            step=data.size // H, data=data,
        )  # fmt: skip

    roi = T["sensor_msgs/msg/RegionOfInterest"](
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    kw = {"D": np.zeros(5), "K": K.reshape(-1), "R": np.eye(3).reshape(-1), "P": np.zeros(12)}
    if not ros1:
        kw = {k.lower(): v for k, v in kw.items()}
    with w:
        c_rgb = w.add_connection("/camera/color/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        c_dep = w.add_connection(
            "/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image", typestore=ts
        )
        c_inf = w.add_connection(
            "/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts
        )
        c_pos = w.add_connection("/slam/pose", "geometry_msgs/msg/PoseStamped", typestore=ts)
        for i in range(n):
            ns = 1_700_000_000 * 10**9 + i * 33_333_333
            rgb = rng.integers(0, 256, (H, W, 3), np.uint8)
            dep = rng.integers(300, 5000, (H, W)).astype("<u2")
            info = T["sensor_msgs/msg/CameraInfo"](
                header=header(ns), height=H, width=W, distortion_model="plumb_bob",
                binning_x=0, binning_y=0, roi=roi, **kw,
            )  # fmt: skip
            pose = T["geometry_msgs/msg/PoseStamped"](
                header=header(ns),
                pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=0.01 * i, y=0.0, z=0.0),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                ),
            )
            w.write(c_rgb, ns, ser(image(ns, rgb, "rgb8"), "sensor_msgs/msg/Image"))
            w.write(c_inf, ns, ser(info, "sensor_msgs/msg/CameraInfo"))
            w.write(c_pos, ns, ser(pose, "geometry_msgs/msg/PoseStamped"))
            w.write(
                c_dep,
                ns + 4_000_000,
                ser(image(ns + 4_000_000, dep, "16UC1"), "sensor_msgs/msg/Image"),
            )


def measure(path: Path) -> dict:
    from online.sequences import open_sequence

    rss0 = rss_mb()
    t0 = time.perf_counter()
    seq = open_sequence(path, say=False)
    t_open = time.perf_counter() - t0
    rss = [round(rss_mb(), 1)]
    ms = []
    for i in range(len(seq)):
        t0 = time.perf_counter()
        f = seq[i]
        ms.append((time.perf_counter() - t0) * 1000)
        del f
        if (i + 1) % 50 == 0:
            rss.append(round(rss_mb(), 1))
    return {
        "frames": len(seq),
        "open_seconds": round(t_open, 3),
        "read_ms_median": round(float(np.median(ms)), 2),
        "read_ms_p95": round(float(np.percentile(ms, 95)), 2),
        "rss_mb_before_open": round(rss0, 1),
        "rss_mb_every_50_frames": rss,
        "rss_growth_mb": round(max(rss) - rss[0], 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--size", type=int, nargs=2, default=(640, 480), metavar=("W", "H"))
    ap.add_argument("--kinds", nargs="+", default=["ros1", "mcap"], choices=["ros1", "mcap"])
    ap.add_argument("-o", type=Path, default=ROOT / "benchmarks" / "results" / "recordings.json")
    args = ap.parse_args()
    W, H = args.size
    out = {
        "what": "bag read: open (index) seconds, seq[i] ms, RSS over the bag",
        "frames": args.frames,
        "size": [W, H],
        "machine": platform.platform(),
        "load": [round(x, 2) for x in os.getloadavg()],
        "targets": TARGETS,
        "runs": {},
    }
    with tempfile.TemporaryDirectory() as tmp:
        for kind in args.kinds:
            path = Path(tmp) / ("rec.bag" if kind == "ros1" else "rec2")
            t0 = time.perf_counter()
            write(path, kind, args.frames, W, H)
            size = sum(p.stat().st_size for p in ([path] if path.is_file() else path.iterdir()))
            r = measure(path)
            r["write_seconds"] = round(time.perf_counter() - t0, 2)
            r["bag_mb"] = round(size / 2**20, 1)
            r["meets_targets"] = (
                r["rss_growth_mb"] <= TARGETS["rss_growth_mb"]
                and r["read_ms_median"] <= TARGETS["read_ms_median"]
            )
            shutil.rmtree(path) if path.is_dir() else path.unlink()
            out["runs"][kind] = r
            print(
                f"{kind:5s} {r['frames']} frames, {r['bag_mb']} MB: open {r['open_seconds']} s, "
                f"read {r['read_ms_median']} ms (p95 {r['read_ms_p95']}), RSS "
                f"{r['rss_mb_every_50_frames'][:: max(1, len(r['rss_mb_every_50_frames']) // 8)]} MB, "
                f"growth {r['rss_growth_mb']} MB; targets met: {r['meets_targets']}"
            )
    args.o.parent.mkdir(parents=True, exist_ok=True)
    args.o.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.o}")


if __name__ == "__main__":
    main()
