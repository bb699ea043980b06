"""Open a ``priorlib report`` page in headless Chromium and check its interactive 3D views: the
``<model-viewer>`` element is defined (the inlined script ran), every element upgraded, loaded
its GLB and draws something (its :js:`toDataURL()` snapshot has pixels other than the first
one's), and nothing was logged as an error. WebGL runs on Chromium's software rasteriser
(SwiftShader), so no GPU is needed.

Also the docs' screenshot: ``python -m tests.viewercheck demo_out/report.html --screenshot
docs/images/report.png`` (after ``make demo``) prints the checks and saves the top of the page
once its 3D views have drawn.
"""

from __future__ import annotations

import argparse
import html
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from tests.browsercheck import HEAD_SCRIPT, _flags, chromium

CHECK_SCRIPT = """<script>
async function __mvcheck() {
  const out = {defined: false, viewers: []};
  const wait = (p, ms) => Promise.race([p, new Promise(r => setTimeout(r, ms))]);
  try {
    await wait(customElements.whenDefined('model-viewer'), 15000);
    const MV = customElements.get('model-viewer');
    out.defined = !!MV;
    for (const mv of document.querySelectorAll('model-viewer')) {
      const r = {alt: mv.getAttribute('alt'), upgraded: !!MV && mv instanceof MV, loaded: false};
      if (r.upgraded && !mv.loaded)
        await wait(new Promise(res => mv.addEventListener('load', res, {once: true})), 15000);
      r.loaded = !!mv.loaded;
      await new Promise(res => requestAnimationFrame(() => requestAnimationFrame(res)));
      const cv = mv.shadowRoot && mv.shadowRoot.querySelector('canvas');
      r.canvas = cv ? [cv.width, cv.height] : null;
      r.drawn = 0;
      if (r.loaded) {
        const im = new Image();
        await new Promise(res => { im.onload = res; im.onerror = res; im.src = mv.toDataURL(); });
        const c = document.createElement('canvas');
        c.width = im.naturalWidth; c.height = im.naturalHeight;
        if (c.width) {
          const g = c.getContext('2d');
          g.drawImage(im, 0, 0);
          const px = g.getImageData(0, 0, c.width, c.height).data;
          let n = 0;
          for (let i = 0; i < px.length; i += 4)
            if (px[i + 3] > 0 && (px[i] !== px[0] || px[i + 1] !== px[1] || px[i + 2] !== px[2])) n++;
          r.drawn = n / (c.width * c.height);  // share of pixels the mesh covers
        }
      }
      out.viewers.push(r);
    }
  } catch (e) { window.__errors.push('check: ' + e); }
  out.errors = window.__errors;
  const pre = document.createElement('pre');
  pre.id = 'priorlib-check';
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
}
window.addEventListener('load', () => { __mvcheck(); });
</script>"""

FLAGS = ["--enable-unsafe-swiftshader", "--use-angle=swiftshader"]
"""WebGL on the CPU: headless Chromium without a GPU needs these for model-viewer to draw."""

BUDGET_MS = 120000
"""Virtual time for the page (it only advances while the page is idle: not a wall-clock wait)."""


def check_viewers(
    page: Path,
    screenshot: Path | None = None,
    width: int = 1280,
    height: int = 1600,
    timeout: float = 300,
) -> dict:
    """``{"defined", "viewers": [{"alt", "upgraded", "loaded", "canvas", "drawn"}], "errors",
    "console"}`` (the module docstring's checks); saves a PNG of the page to ``screenshot``."""
    exe = chromium()
    if exe is None:
        raise RuntimeError("chromium is not installed (scripts/system_deps.sh installs it)")
    text = page.read_text().replace("<head>", "<head>" + HEAD_SCRIPT + CHECK_SCRIPT, 1)
    with tempfile.TemporaryDirectory() as tmp:
        probe = Path(tmp) / "page.html"
        probe.write_text(text)
        env = {**os.environ, "HOME": tmp}  # a throw-away profile
        flags = [*_flags(), *FLAGS, f"--user-data-dir={tmp}/profile"]
        budget = f"--virtual-time-budget={BUDGET_MS}"
        proc = subprocess.run(
            [exe, *flags, budget, "--dump-dom", probe.as_uri()],
            capture_output=True,
            text=True,
            timeout=timeout,
            env=env,
        )
        m = re.search(r'<pre id="priorlib-check">(.*?)</pre>', proc.stdout, re.S)
        if m is None:
            raise RuntimeError(
                f"the check script did not finish (chromium exit {proc.returncode}):"
                f"\n{proc.stderr[-2000:]}"
            )
        doc = json.loads(html.unescape(m.group(1)))
        doc["console"] = [  # the page's console; WebGL's "GPU stall" notes are not errors
            ln
            for ln in proc.stderr.splitlines()
            if "CONSOLE" in ln and "error" in ln.lower() and "GL Driver Message" not in ln
        ]
        if screenshot is not None:
            shot = Path(tmp) / "shot.png"
            subprocess.run(
                [exe, *flags, budget, f"--window-size={width},{height}", f"--screenshot={shot}"]
                + [page.resolve().as_uri()],
                capture_output=True,
                text=True,
                timeout=timeout,
                env=env,
                check=True,
            )
            screenshot.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(shot, screenshot)
    return doc


def problems(doc: dict, min_drawn: float = 0.01) -> list[str]:
    """What is wrong with :func:`check_viewers`'s result, one line each (empty: all good)."""
    out = [] if doc["defined"] else ["<model-viewer> is not defined: its script did not run"]
    if not doc["viewers"]:
        out.append("no <model-viewer> on the page")
    for v in doc["viewers"]:
        if not (v["upgraded"] and v["loaded"] and v["drawn"] >= min_drawn):
            out.append(f"{v['alt']}: upgraded {v['upgraded']}, loaded {v['loaded']}, "
                       f"drawn {v['drawn']:.3f}")
    return out + doc["errors"] + doc["console"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.viewercheck", description=__doc__)
    ap.add_argument("page", type=Path, help="a priorlib report HTML file")
    ap.add_argument("--screenshot", type=Path, metavar="PNG", help="save the page's top here")
    ap.add_argument("--height", type=int, default=1600, help="screenshot height (default 1600)")
    a = ap.parse_args(argv)
    if not a.page.is_file():
        print(f"{a.page}: no such file", file=sys.stderr)
        return 2
    doc = check_viewers(a.page, a.screenshot, height=a.height)
    bad = problems(doc)
    print(f"{a.page}: {len(doc['viewers'])} 3D views, " + ("all drawn" if not bad else "problems:"))
    for line in bad:
        print(f"  {line}")
    if a.screenshot:
        print(f"{a.screenshot}: screenshot")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
