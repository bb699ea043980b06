"""The report of ``benchmarks/mapper_scale.py``: each pausing run against the run without
(:func:`summarise`, the target), the printed table, per-frame time against frame index and
each pausing run's speed-up against its quality change (PIL; no plotting package needed)."""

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


def print_table(doc: dict) -> None:
    """The runs of a result document ``doc`` side by side, then each pausing run's summary."""
    runs = doc["runs"]
    r0 = next(iter(runs.values()))
    print(
        f"\nmapper at scale: {r0['objects']} objects, {r0['frames']} frames of "
        f"{r0['width']}×{r0['width'] * 3 // 4}, {r0['rays']} rays × {r0['steps']} steps, "
        f"{r0['device']}"
    )
    print(
        f"{'run':<10}{'CPU s':>8}{'total s':>9}{'median s':>10}{'p95 s':>8}{'peak MB':>9}{'stepped':>9}"
        f"{'whole acc':>10}{'comp':>7}{'CR@1':>7}{'seen acc':>9}{'comp':>7}{'CR@1':>7}"
    )
    for k, r in runs.items():
        w, s = (r.get(k, {}).get("mean", {}) for k in ("whole", "seen"))
        print(
            f"{k:<10}{r['map_cpu_s']:>8.1f}{r['map_s']:>9.1f}{r['frame_median_s']:>10.3f}{r['frame_p95_s']:>8.3f}"
            f"{r['peak_rss_mb']:>9.0f}{np.mean(r['stepped']):>9.1f}"
            f"{w.get('accuracy_cm', np.nan):>10.3f}{w.get('completion_cm', np.nan):>7.3f}"
            f"{w.get('cr_1cm', np.nan):>7.1f}{s.get('accuracy_cm', np.nan):>9.3f}"
            f"{s.get('completion_cm', np.nan):>7.3f}{s.get('cr_1cm', np.nan):>7.1f}"
        )
    for k, s in doc.get("summary", {}).items():
        print(
            f"{k}: {s['speedup_total']:.2f}× total ({s['speedup_total_cpu']:.2f}× in CPU "
            f"seconds), {s['speedup_median_frame']:.2f}× median frame; objects stepped per "
            f"frame {s['mean_stepped']:.1f} vs {s['mean_stepped_no_pause']:.1f} (in view "
            f"{s['mean_in_view']:.1f}); whole acc Δ {s.get('whole_accuracy_cm_delta', np.nan):+.3f}"
            f" cm, comp Δ {s.get('whole_completion_cm_delta', np.nan):+.3f} cm; ≥ 4× within "
            f"0.05 cm / 5 %: {s['meets_target']}"
        )


def summarise(p: dict, n: dict) -> dict:
    """Speed-up of a pausing run ``p`` and its quality against the run without pausing ``n``
    (the target: total time ≥ 4×, whole-object accuracy and completion within 5 % or
    0.05 cm: ``meets_target``)."""
    s = {
        "speedup_total": n["map_s"] / p["map_s"],
        "speedup_total_cpu": n["map_cpu_s"] / p["map_cpu_s"],
        "speedup_median_frame": n["frame_median_s"] / p["frame_median_s"],
        "mean_stepped": float(np.mean(p["stepped"])),
        "mean_stepped_no_pause": float(np.mean(n["stepped"])),
        "mean_in_view": float(np.mean(p["in_view"])),
    }
    ok = min(s["speedup_total"], s["speedup_total_cpu"]) >= 4
    pm, nm = (r.get("whole", {}).get("mean", {}) for r in (p, n))
    for m in ("accuracy_cm", "completion_cm"):
        if m not in pm or m not in nm:  # nothing scored (no mesh, or a scoring error)
            s[f"whole_{m}_within"], ok = None, False
            continue
        a, b = pm[m], nm[m]
        s[f"whole_{m}_delta"] = a - b
        within = a - b <= max(0.05 * b, 0.05)
        s[f"whole_{m}_within"] = bool(within)
        ok &= within
    if len(p["frame_s"]) > 2:  # per-frame time against objects in view / stepped
        f = np.asarray(p["frame_cpu_s"])
        s["corr_cpu_time_in_view"] = float(np.corrcoef(f, p["in_view"])[0, 1])
        s["corr_cpu_time_stepped"] = float(np.corrcoef(f, p["stepped"])[0, 1])
    s["meets_target"] = bool(ok)
    return s
