"""The report's pointer to a map's rerun recording (``priorlib-map ... --rerun OUT/run.rrd``):
one paragraph per ``.rrd`` file in the map folder: its path, size and the command that opens
it. No ``href``: the page loads nothing from elsewhere, and a browser does not show a
recording anyway; the rerun viewer (the ``rerun`` extra) does."""

from __future__ import annotations

from pathlib import Path

from pipeline.report.cells import e


def rerun_links(map_dir: Path) -> str:
    """A ``<p>`` per ``*.rrd`` file directly in ``map_dir`` (sorted), or ``""``."""
    out = []
    for rrd in sorted(Path(map_dir).glob("*.rrd")):
        if not rrd.is_file():
            continue
        mb = rrd.stat().st_size / 1e6
        out.append(
            f'<p class="rerun">rerun recording of the run: <code>{e(rrd.resolve())}</code> '
            f"({mb:.1f} MB: frames, masks, camera, boxes, prior tries, meshes over time); "
            f"open it: <code>rerun {e(rrd)}</code></p>"
        )
    return "\n".join(out)
