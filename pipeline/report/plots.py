"""Small inline-SVG plots and base64 images for the HTML report (no plotting library).

A line plot maps data to the plot box linearly: ``px = x0 + (x - xmin) / (xmax - xmin) · w``,
``py = y0 + h - (y - ymin) / (ymax - ymin) · h`` (on ``log10 y`` with ``log_y``). Every plot is
one ``<svg>`` element with its own axes, tick labels and legend, so the page needs no script.
"""

from __future__ import annotations

import base64
import html
import io
import math
import zlib

import numpy as np

PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#17becf")
"""Series colours, in order."""


def png_data_uri(image: np.ndarray) -> str:
    """``data:image/png;base64,...`` of an (H, W, 3|4) uint8 image."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image)).save(buf, format="PNG", optimize=True)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def file_data_uri(path) -> str:
    """A PNG file as a data URI (its bytes as they are)."""
    return "data:image/png;base64," + base64.b64encode(open(path, "rb").read()).decode("ascii")


def img(uri: str, alt: str, cls: str = "") -> str:
    """An ``<img>`` tag of a data URI."""
    c = f' class="{cls}"' if cls else ""
    return f'<img{c} src="{uri}" alt="{html.escape(alt)}">'


def _ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    """About ``n`` round tick values spanning [lo, hi]."""
    if not hi > lo:
        return [lo]
    raw = (hi - lo) / n
    mag = 10 ** math.floor(math.log10(raw))
    step = min((s * mag for s in (1, 2, 5, 10) if s * mag >= raw), default=10 * mag)
    start = math.ceil(lo / step) * step
    return [start + i * step for i in range(int((hi - start) / step + 1e-9) + 1)]


def _fmt(v: float) -> str:
    return f"{v:.3g}"


def line_plot(
    series: dict[str, tuple[list, list]],
    xlabel: str,
    ylabel: str,
    log_y: bool = False,
    width: int = 420,
    height: int = 220,
) -> str:
    """An SVG line plot of ``{name: (xs, ys)}``; non-finite (or, with ``log_y``, non-positive)
    points are left out. Returns the ``<svg>`` markup ('' when no point is left)."""
    clean = {}
    for name, (xs, ys) in series.items():
        pts = [
            (float(x), float(y))
            for x, y in zip(xs, ys)
            if math.isfinite(x) and math.isfinite(y) and (y > 0 or not log_y)
        ]
        if pts:
            clean[name] = [(x, math.log10(y) if log_y else y) for x, y in pts]
    if not clean:
        return ""
    allx = [x for p in clean.values() for x, _ in p]
    ally = [y for p in clean.values() for _, y in p]
    xmin, xmax = min(allx), max(allx)
    ymin, ymax = min(ally), max(ally)
    if xmax == xmin:
        xmax = xmin + 1
    if ymax == ymin:
        ymin, ymax = ymin - 0.5, ymax + 0.5
    if not log_y and ymin > 0 and ymin < 0.5 * ymax:
        ymin = 0.0
    x0, y0, w, h = 56, 10, width - 70, height - 48

    def px(x):
        return x0 + (x - xmin) / (xmax - xmin) * w

    def py(y):
        return y0 + h - (y - ymin) / (ymax - ymin) * h

    out = [
        f'<svg class="plot" xmlns="http://www.w3.org/2000/svg" width="{width}" '
        f'height="{height}" viewBox="0 0 {width} {height}" role="img">',
        f'<rect x="{x0}" y="{y0}" width="{w}" height="{h}" fill="#fff" stroke="#999"/>',
    ]
    for t in _ticks(xmin, xmax):
        out.append(f'<text x="{px(t):.1f}" y="{y0 + h + 14}" text-anchor="middle">{_fmt(t)}</text>')
    for t in _ticks(ymin, ymax, 4):
        label = _fmt(10**t) if log_y else _fmt(t)
        out.append(
            f'<line x1="{x0}" x2="{x0 + w}" y1="{py(t):.1f}" y2="{py(t):.1f}" '
            f'stroke="#eee"/><text x="{x0 - 4}" y="{py(t) + 4:.1f}" '
            f'text-anchor="end">{label}</text>'
        )
    out.append(
        f'<text x="{x0 + w / 2}" y="{height - 4}" text-anchor="middle">{html.escape(xlabel)}</text>'
    )
    out.append(
        f'<text x="12" y="{y0 + h / 2}" text-anchor="middle" '
        f'transform="rotate(-90 12 {y0 + h / 2})">{html.escape(ylabel)}'
        f"{' (log)' if log_y else ''}</text>"
    )
    for i, (name, pts) in enumerate(clean.items()):
        col = PALETTE[i % len(PALETTE)]
        d = " ".join(f"{px(x):.1f},{py(y):.1f}" for x, y in pts)
        out.append(f'<polyline fill="none" stroke="{col}" stroke-width="1.6" points="{d}"/>')
        if len(pts) == 1:
            out.append(
                f'<circle cx="{px(pts[0][0]):.1f}" cy="{py(pts[0][1]):.1f}" r="3" fill="{col}"/>'
            )
        if len(clean) > 1:
            ly = y0 + 12 + 13 * i
            out.append(
                f'<line x1="{x0 + w - 90}" x2="{x0 + w - 76}" y1="{ly - 4}" '
                f'y2="{ly - 4}" stroke="{col}" stroke-width="2"/><text x="{x0 + w - 72}" '
                f'y="{ly}">{html.escape(name)}</text>'
            )
    out.append("</svg>")
    return "".join(out)


def bar_chart(
    groups: list[str],
    series: dict[str, list[float]],
    ylabel: str,
    width: int = 460,
    height: int = 230,
) -> str:
    """An SVG grouped bar chart: one group per entry of ``groups``, one bar per series (its
    values in group order; non-finite values draw no bar); a bar is ``v / (1.1 · max) · h``
    high; the legend (two series a row) below it, the picture taller by 13 px a row past the
    second. Returns the ``<svg>`` markup."""
    vals = [v for vs in series.values() for v in vs if math.isfinite(v)]
    ymax = 1.1 * max(vals + [0.0]) or 1.0  # 10 % headroom above the tallest bar
    x0, y0, w, h = 56, 10, width - 70, height - 62
    n_s = max(len(series), 1)
    gw = w / max(len(groups), 1)
    bw = gw * 0.8 / n_s
    full = height + 13 * max(0, -(-len(series) // 2) - 2)  # room for every legend row
    out = [
        f'<svg class="plot" xmlns="http://www.w3.org/2000/svg" width="{width}" '
        f'height="{full}" viewBox="0 0 {width} {full}" role="img">',
        f'<rect x="{x0}" y="{y0}" width="{w}" height="{h}" fill="#fff" stroke="#999"/>',
    ]
    for t in _ticks(0.0, ymax, 4):
        y = y0 + h - t / ymax * h
        out.append(
            f'<line x1="{x0}" x2="{x0 + w}" y1="{y:.1f}" y2="{y:.1f}" stroke="#eee"/>'
            f'<text x="{x0 - 4}" y="{y + 4:.1f}" text-anchor="end">{_fmt(t)}</text>'
        )
    for g, name in enumerate(groups):
        out.append(
            f'<text x="{x0 + gw * (g + 0.5):.1f}" y="{y0 + h + 14}" '
            f'text-anchor="middle">{html.escape(name)}</text>'
        )
        for s, (_, vs) in enumerate(series.items()):
            v = vs[g]
            if not math.isfinite(v):
                continue
            bh = v / ymax * h
            x = x0 + gw * g + gw * 0.1 + s * bw
            out.append(
                f'<rect x="{x:.1f}" y="{y0 + h - bh:.1f}" width="{bw:.1f}" '
                f'height="{bh:.1f}" fill="{PALETTE[s % len(PALETTE)]}">'
                f"<title>{_fmt(v)}</title></rect>"
            )
    for s, name in enumerate(series):
        lx = x0 + (s % 2) * (w / 2)
        ly = y0 + h + 32 + 13 * (s // 2)
        out.append(
            f'<rect x="{lx}" y="{ly - 9}" width="10" height="10" '
            f'fill="{PALETTE[s % len(PALETTE)]}"/><text x="{lx + 14}" y="{ly}">'
            f"{html.escape(name)}</text>"
        )
    out.append(
        f'<text x="12" y="{y0 + h / 2}" text-anchor="middle" '
        f'transform="rotate(-90 12 {y0 + h / 2})">{html.escape(ylabel)}</text></svg>'
    )
    return "".join(out)


def color_bar(
    stops: list[tuple[float, float, float]],
    ticks: list[tuple[float, str]],
    label: str,
    width: int = 300,
    height: int = 46,
) -> str:
    """An SVG horizontal colour bar: the (r, g, b) ``stops`` in [0, 1] spread evenly from left
    to right (linear between them, as the heat maps interpolate), ``ticks`` (position in [0, 1],
    text) under it, ``label`` above. Returns the ``<svg>`` markup."""
    x0, w, y0, h = 10, width - 20, 16, 12
    gid = f"cb{zlib.crc32(repr((label, stops)).encode()):08x}"  # same bar, same id
    grad = "".join(
        f'<stop offset="{i / max(len(stops) - 1, 1):.3f}" stop-color="rgb('
        f'{round(r * 255)},{round(g * 255)},{round(b * 255)})"/>'
        for i, (r, g, b) in enumerate(stops)
    )
    out = [
        f'<svg class="plot colorbar" xmlns="http://www.w3.org/2000/svg" width="{width}" '
        f'height="{height}" viewBox="0 0 {width} {height}" role="img">',
        f'<defs><linearGradient id="{gid}">{grad}</linearGradient></defs>',
    ]
    out.append(f'<text x="{x0}" y="11">{html.escape(label)}</text>')
    out.append(
        f'<rect x="{x0}" y="{y0}" width="{w}" height="{h}" fill="url(#{gid})" stroke="#999"/>'
    )
    for t, text in ticks:
        x = x0 + t * w
        anchor = "start" if t <= 0 else "end" if t >= 1 else "middle"
        out.append(
            f'<line x1="{x:.1f}" x2="{x:.1f}" y1="{y0 + h}" y2="{y0 + h + 4}" stroke="#333"/>'
            f'<text x="{x:.1f}" y="{y0 + h + 15}" text-anchor="{anchor}">{html.escape(text)}</text>'
        )
    out.append("</svg>")
    return "".join(out)
