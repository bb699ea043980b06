"""Open an HTML page in headless Chromium (the Debian package ``chromium``) and report what a
person would see: console errors, images that do not decode, a screenshot.

A copy of the page gets a check script: first in ``<head>`` it records ``console.error`` calls,
uncaught errors and failed resource loads; after ``load`` it decodes every ``<img>`` (drawn into a canvas, its pixels read back) and writes
the results as JSON into ``<pre id="priorlib-check">``, which ``--dump-dom`` returns. Chromium's
own console log (``--enable-logging=stderr``) is checked for errors too. The page itself is not
changed.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

HEAD_SCRIPT = """<script>
window.__errors = [];
(function () {
  const err = console.error.bind(console);
  console.error = function (...a) { window.__errors.push('console.error: ' + a.join(' ')); err(...a); };
  window.addEventListener('error', function (e) {
    const t = e.target;
    if (t && t !== window && (t.src || t.href)) window.__errors.push('load failed: ' + (t.src || t.href).slice(0, 80));
    else window.__errors.push('uncaught: ' + e.message);
  }, true);
})();
</script>"""

BODY_SCRIPT = """<script>
window.addEventListener('load', function () {
  // synchronous, so it is done before --dump-dom: drawing an image into a canvas and reading
  // its pixels back decodes it
  const res = Array.from(document.images).map(function (im) {
    const r = {alt: im.alt, w: im.naturalWidth, h: im.naturalHeight, ok: false, opaque: 0};
    if (!im.complete || im.naturalWidth === 0) return r;
    const c = document.createElement('canvas');
    c.width = im.naturalWidth; c.height = im.naturalHeight;
    const g = c.getContext('2d');
    g.drawImage(im, 0, 0);
    const px = g.getImageData(0, 0, c.width, c.height).data;
    let n = 0, differ = 0;
    for (let i = 0; i < px.length; i += 4) {
      if (px[i + 3] > 0) n++;
      if (px[i] !== px[0] || px[i + 1] !== px[1] || px[i + 2] !== px[2]) differ++;
    }
    r.opaque = n / (c.width * c.height);
    r.blank = differ === 0;  // one colour everywhere
    r.ok = n > 0;
    return r;
  });
  const pre = document.createElement('pre');
  pre.id = 'priorlib-check';
  pre.textContent = JSON.stringify({images: res, svgs: document.querySelectorAll('svg').length,
    sections: document.querySelectorAll('section').length, errors: window.__errors});
  document.body.appendChild(pre);
});
</script>"""


def chromium() -> str | None:
    """The Chromium executable, or None."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def _flags() -> list[str]:
    flags = [
        "--headless",
        "--disable-gpu",
        "--hide-scrollbars",
        "--no-first-run",
        "--disable-extensions",
        "--enable-logging=stderr",
        "--v=0",
    ]
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        flags.append("--no-sandbox")  # Chromium refuses to run as root with its sandbox
    return flags


def check_page(
    page: Path,
    screenshot: Path | None = None,
    width: int = 1280,
    height: int = 2000,
    timeout: float = 120,
) -> dict:
    """The checks of the module docstring: ``{"images": [...], "svgs", "sections", "errors":
    [...], "console": [chromium's error lines]}``; saves a PNG to ``screenshot``."""
    exe = chromium()
    if exe is None:
        raise RuntimeError("chromium is not installed (scripts/system_deps.sh --test installs it)")
    text = page.read_text()
    text = text.replace("<head>", "<head>" + HEAD_SCRIPT, 1).replace(
        "</body>", BODY_SCRIPT + "</body>", 1
    )
    with tempfile.TemporaryDirectory() as tmp:
        probe = Path(tmp) / "page.html"
        probe.write_text(text)
        env = {**os.environ, "HOME": tmp}  # a throw-away profile
        flags = [*_flags(), f"--user-data-dir={tmp}/profile"]
        proc = subprocess.run(
            [exe, *flags, "--virtual-time-budget=10000", "--dump-dom", probe.as_uri()],
            capture_output=True,
            text=True,
            timeout=timeout,
            env=env,
        )
        m = re.search(r'<pre id="priorlib-check">(.*?)</pre>', proc.stdout, re.S)
        if m is None:
            raise RuntimeError(
                f"the check script did not run (chromium exit {proc.returncode}):"
                f"\n{proc.stderr[-2000:]}"
            )
        import html

        doc = json.loads(html.unescape(m.group(1)))
        doc["console"] = [
            ln
            for ln in proc.stderr.splitlines()
            if "CONSOLE" in ln and ("ERROR" in ln or "error" in ln.lower())
        ]
        if screenshot is not None:
            screenshot.parent.mkdir(parents=True, exist_ok=True)
            shot = Path(tmp) / "shot.png"
            subprocess.run(
                [
                    exe,
                    *flags,
                    f"--window-size={width},{height}",
                    f"--screenshot={shot}",
                    page.resolve().as_uri(),
                ],
                capture_output=True,
                text=True,
                timeout=timeout,
                env=env,
                check=True,
            )
            shutil.copyfile(shot, screenshot)
    return doc
