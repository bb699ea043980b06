"""Plots of ``benchmarks/mapper_scale.py``: per-frame time against frame index, and each
pausing run's speed-up against its quality change (PIL; no plotting package needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

PALETTE = [
    ((200, 30, 30), "red"),
    ((30, 60, 200), "blue"),
    ((40, 150, 40), "green"),
    ((230, 140, 0), "orange"),
    ((150, 0, 150), "purple"),
    ((120, 70, 20), "brown"),
    ((0, 170, 190), "cyan"),
    ((230, 60, 160), "pink"),
    ((110, 110, 110), "grey"),
]
"""Line colours of the benchmark plots, with the names their legends use."""


def plot(runs: dict, path: Path, key: str = "frame_cpu_s") -> None:
    """Per-frame seconds (``key``: CPU seconds, the measure that a shared machine's load
    disturbs least) against frame index, one line per run (log scale), and the objects in
    view / stepped below (PIL; no plotting package needed)."""
    from PIL import Image, ImageDraw

    Wp, Hp, L, R, T, B = 1000, 620, 70, 20, 30, 40
    img = Image.new("RGB", (Wp, Hp), "white")
    d = ImageDraw.Draw(img)
    top_h = 360
    n = max(len(r[key]) for r in runs.values())
    allf = np.concatenate([np.asarray(r[key]) for r in runs.values()])
    lo, hi = np.log10(max(allf.min(), 1e-4)), np.log10(allf.max())
    lo, hi = np.floor(lo), np.ceil(hi)

    def xy(i, v):
        y = (np.log10(max(v, 1e-4)) - lo) / max(hi - lo, 1e-9)
        return L + (Wp - L - R) * i / max(n - 1, 1), T + top_h * (1 - y)

    for e in range(int(lo), int(hi) + 1):
        y = xy(0, 10.0**e)[1]
        d.line([(L, y), (Wp - R, y)], fill=(225, 225, 225))
        d.text((5, y - 6), f"{10.0**e:g} s", fill="black")
    shades = [c for c in PALETTE if c[1] not in ("blue", "green")]  # those two: no-pause, tsdf
    pauses = [k for k in runs if k.startswith("pause")]
    colours = {
        "no-pause": ((30, 60, 200), "blue"),
        "tsdf": ((40, 150, 40), "green"),
        **{k: shades[i % len(shades)] for i, k in enumerate(pauses)},
    }
    for k, r in runs.items():
        d.line([xy(i, v) for i, v in enumerate(r[key])], fill=colours.get(k, ("black",))[0])
    d.text(
        (L, 8),
        f"{'CPU ' if key == 'frame_cpu_s' else ''}seconds per frame (log) vs frame "
        f"index: " + ", ".join(f"{k} ({colours.get(k, (0, 'black'))[1]})" for k in runs),
        fill="black",
    )
    y0, h = T + top_h + 40, Hp - (T + top_h + 40) - B
    mapped = [k for k in runs if k != "tsdf"]
    m = max((max(runs[k]["stepped"]) for k in mapped), default=1) or 1
    d.text(
        (L, y0 - 16),
        f"objects stepped per frame (colours as above), in view (grey); 0..{m}",
        fill="black",
    )
    lines = [("in_view", (150, 150, 150), k) for k in mapped[:1]]
    lines += [("stepped", colours.get(k, ("black",))[0], k) for k in mapped]
    for what, colour, src in lines:
        v = runs[src][what]
        d.line(
            [(L + (Wp - L - R) * i / max(n - 1, 1), y0 + h * (1 - c / m)) for i, c in enumerate(v)],
            fill=colour,
        )
    d.text((L, Hp - 20), f"frame 0 .. {n - 1}", fill="black")
    img.save(path)


def plot_tradeoff(summary: dict, path: Path) -> bool:
    """Each pausing run's speed-up (CPU seconds) against its whole-object accuracy and
    completion Δ from the run without pausing, the corner ≥ 4×, ≤ 0.05 cm shaded (PIL).
    The verdict (``summarise``'s ``meets_target``) also asks for 4× in wall time and allows
    5 % of the run without pausing where that is more than 0.05 cm (above 1 cm): a point in
    the corner can still be not met. Returns whether anything was scored (and drawn)."""
    from PIL import Image, ImageDraw

    pts = [
        (
            k,
            s["speedup_total_cpu"],
            s.get("whole_accuracy_cm_delta"),
            s.get("whole_completion_cm_delta"),
        )
        for k, s in summary.items()
    ]
    pts = [p for p in pts if p[2] is not None and p[3] is not None]
    if not pts:
        return False
    Wp, Hp, L, R, T, B = 800, 520, 70, 30, 40, 50
    img = Image.new("RGB", (Wp, Hp), "white")
    d = ImageDraw.Draw(img)
    x1 = max(5.0, max(p[1] for p in pts) * 1.1)
    y1 = max(0.1, max(max(p[2], p[3]) for p in pts) * 1.15)
    y0 = min(0.0, min(min(p[2], p[3]) for p in pts))

    def xy(x, y):
        return L + (Wp - L - R) * x / x1, T + (Hp - T - B) * (1 - (y - y0) / (y1 - y0))

    d.rectangle([xy(4, 0.05), xy(x1, y0)], fill=(220, 245, 220))
    for k in range(int(x1) + 1):
        x = xy(k, y0)[0]
        d.line([(x, T), (x, Hp - B)], fill=(225, 225, 225))
        d.text((x - 8, Hp - B + 6), f"{k}x", fill="black")  # PIL's default font: ASCII
    for k in range(int(np.ceil(y1 / 0.025)) + 1):
        y = xy(0, k * 0.025)[1]
        d.line([(L, y), (Wp - R, y)], fill=(225, 225, 225))
        d.text((5, y - 6), f"{k * 0.025:.3f}", fill="black")
    for name, x, da, dc in pts:
        for v, c in ((da, (200, 30, 30)), (dc, (30, 60, 200))):
            px, py = xy(x, v)
            d.ellipse([px - 4, py - 4, px + 4, py + 4], fill=c)
        px, py = xy(x, max(da, dc))
        d.text((px + 6, py - 14), name, fill="black")
    d.text(
        (L, 10),
        "pausing: speed-up in CPU s (x) vs whole accuracy (red) / completion (blue) change in cm "
        "(y) from the run without; >= 4x, <= 0.05 cm shaded",
        fill="black",
    )
    img.save(path)
    return True
