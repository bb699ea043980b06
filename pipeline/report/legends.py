"""What makes the report's pictures and numbers readable: the heat maps' colour bar, labels on
the render stage's contact sheet, and reference figures to hold a metric against.

Reference figures are those of ``make demo`` on this release (the README's benchmark table:
the demo scene, 24 frames at 480 px, ``priorlib evaluate``'s seen and whole protocols), so a
run of the demo can be judged at a glance; another scene or other settings give other numbers.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.report.cells import e
from pipeline.report.plots import color_bar

ARROWS = {"accuracy_cm": "↓", "completion_cm": "↓", "cr_1cm": "↑", "cr_5cm": "↑"}
"""Which way is better, per metric (lower distances, higher completion ratios)."""

DEMO_REFERENCE = {
    "seen": [
        ("scratch", {"accuracy_cm": 0.72, "completion_cm": 0.98, "cr_1cm": 81.0}),
        ("oracle priors", {"accuracy_cm": 0.50, "completion_cm": 0.54, "cr_1cm": 88.0}),
        ("tsdf", {"accuracy_cm": 0.85, "completion_cm": 1.46, "cr_1cm": 62.0}),
    ],
    "whole": [
        ("scratch", {"accuracy_cm": 3.42, "completion_cm": 1.02}),
        ("tsdf", {"accuracy_cm": 0.82, "completion_cm": 1.46}),
    ],
}
"""``make demo``'s means per protocol and map (the README's benchmark table)."""

FIT_REFERENCE = (
    "reference: the README's fit benchmark, bunny, 500 steps: accuracy 0.16 cm, "
    "completion 0.16 cm, CR@1cm 100 % (the demo workflow fits far fewer steps)"
)
"""What a good fit's mesh-vs-source figures look like."""

HEAT_STOPS = [(0.230, 0.299, 0.754), (0.865, 0.865, 0.865), (0.706, 0.016, 0.150)]
"""The heat maps' blue → grey → red ramp (``pipeline.evaluation.objects.error_colors``)."""


def header(columns) -> list[str]:
    """Score-table headers with the better direction: ``acc cm ↓``."""
    return [f"{c} {ARROWS.get(k, '')}".rstrip() for c, k in columns]


def reference_rows(proto: str, columns) -> list[list[str]]:
    """Table rows of :data:`DEMO_REFERENCE` for ``proto`` (none for other protocols)."""
    rows = []
    for name, ref in DEMO_REFERENCE.get(proto, []):
        cells = [f"{ref[k]:.2f}" if k in ref else "–" for _, k in columns]
        rows.append([f'<span class="ref">make demo, {e(name)}</span>'] + cells)
    return [[f'<span class="ref">{c}</span>' for c in r] for r in rows]


def heat_bar(eval_dir: Path) -> str:
    """The colour bar of ``eval_dir/sheet.png`` from ``sheet.json`` (its heat maximum); without
    it (an evaluation before that file) the bar is drawn with relative ticks and says so."""
    from online.atomic import read_json

    doc = (
        read_json(eval_dir / "sheet.json", what="sheet.json")
        if (eval_dir / "sheet.json").is_file()
        else None
    )
    vmax = doc.get("heat_max_m") if isinstance(doc, dict) else None
    if isinstance(vmax, (int, float)) and vmax > 0:
        cm = vmax * 100
        ticks = [(0.0, "0 cm"), (0.5, f"{cm / 2:g} cm"), (1.0, f"≥ {cm:g} cm")]
        label = "distance to the other mesh (accuracy: reconstruction → ground truth)"
    else:
        ticks = [(0.0, "0"), (0.5, "heat max / 2"), (1.0, "≥ heat max")]
        label = "distance (no sheet.json: the heat maximum is in the sheet's title)"
    return color_bar(HEAT_STOPS, ticks, label, width=420)


PER_ROW, GAP = 4, 2
"""The contact sheet's layout (``pipeline.render.sheet.contact_sheet``'s defaults)."""


def sheet_tile(width: int, height: int, n_views: int) -> int | None:
    """The tile size of a contact sheet of ``n_views`` views that is ``width`` × ``height``
    pixels (W = 4 (3 t + 2 g) + 3 · 3 g, H = rows t + (rows − 1) g), None when none fits."""
    fixed = PER_ROW * 2 * GAP + (PER_ROW - 1) * 3 * GAP
    rows = -(-n_views // PER_ROW)
    if n_views < 1 or (width - fixed) % (3 * PER_ROW):
        return None
    t = (width - fixed) // (3 * PER_ROW)
    return t if t >= 4 and height == rows * t + (rows - 1) * GAP else None


def labelled_sheet(path: Path, n_views: int) -> np.ndarray | None:
    """The contact sheet at ``path`` with a strip over each row naming its columns (``view i
    colour``, ``depth``, ``mask``); None when its size does not match ``n_views`` views."""
    from PIL import Image, ImageDraw

    im = np.asarray(Image.open(path).convert("RGB"))
    t = sheet_tile(im.shape[1], im.shape[0], n_views)
    if t is None:
        return None
    strip, rows = 14, -(-n_views // PER_ROW)
    out = np.full((im.shape[0] + rows * strip, im.shape[1], 3), 255, np.uint8)
    for r in range(rows):
        y = r * (t + GAP)
        out[y + (r + 1) * strip : y + (r + 1) * strip + t] = im[y : y + t]
    pic = Image.fromarray(out)
    draw = ImageDraw.Draw(pic)
    cell = 3 * t + 2 * GAP + 3 * GAP
    for i in range(n_views):
        r, c = divmod(i, PER_ROW)
        y = r * (t + GAP + strip) + 2
        for k, what in enumerate((f"view {i} colour", "depth", "mask")):
            draw.text((c * cell + k * (t + GAP) + 2, y), what, fill=(40, 40, 40))
    return np.asarray(pic)
