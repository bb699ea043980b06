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
import base64
import json
import os
import select
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tests.browsercheck import HEAD_SCRIPT, _flags, chromium

CHECK_JS = """(async function () {
  const out = {defined: false, viewers: []};
  const wait = (p, ms) => Promise.race([p, new Promise(r => setTimeout(r, ms))]);
  if (document.readyState !== 'complete')
    await new Promise(r => window.addEventListener('load', r, {once: true}));
  await wait(customElements.whenDefined('model-viewer'), 15000);
  const MV = customElements.get('model-viewer');
  out.defined = !!MV;
  for (const mv of document.querySelectorAll('model-viewer')) {
    const r = {alt: mv.getAttribute('alt'), upgraded: !!MV && mv instanceof MV, loaded: false};
    mv.scrollIntoView();  // model-viewer loads its model when the element comes into view
    if (r.upgraded && !mv.loaded)
      await wait(new Promise(res => mv.addEventListener('load', res, {once: true})), 20000);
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
  out.errors = window.__errors;
  window.scrollTo(0, 0);
  await new Promise(res => requestAnimationFrame(() => requestAnimationFrame(res)));
  return JSON.stringify(out);
})()"""
"""Evaluated in the page once it loaded (awaited): the checks, as JSON."""


class _Pipe:
    """Chrome DevTools Protocol over ``--remote-debugging-pipe`` (fds 3 and 4, messages ended
    by NUL): no websocket library needed."""

    def __init__(self, exe: str, flags: list[str], env: dict, timeout: float):
        self.to_r, self.to_w = os.pipe()
        self.from_r, self.from_w = os.pipe()
        # the child reads commands on fd 3 and writes answers on fd 4
        self.proc = subprocess.Popen(
            [exe, *flags, "--remote-debugging-pipe", "about:blank"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            env=env,
            pass_fds=(3, 4),
            preexec_fn=lambda: (os.dup2(self.to_r, 3), os.dup2(self.from_w, 4)) and None,
        )
        os.close(self.to_r)
        os.close(self.from_w)
        self.buf, self.n, self.deadline = b"", 0, time.monotonic() + timeout
        self.reader = open(self.from_r, "rb", buffering=0)

    def call(self, method: str, session: str | None = None, **params) -> dict:
        self.n += 1
        msg = {"id": self.n, "method": method, "params": params}
        if session:
            msg["sessionId"] = session
        os.write(self.to_w, json.dumps(msg).encode() + b"\0")
        while True:
            while b"\0" not in self.buf:
                if time.monotonic() > self.deadline:
                    raise TimeoutError(f"chromium did not answer {method} in time")
                r, _, _ = select.select([self.reader], [], [], 1.0)
                if r:
                    chunk = self.reader.read(1 << 20)
                    if not chunk:
                        raise RuntimeError(f"chromium exited during {method}")
                    self.buf += chunk
            raw, self.buf = self.buf.split(b"\0", 1)
            doc = json.loads(raw)
            if doc.get("id") == self.n:
                if "error" in doc:
                    raise RuntimeError(f"{method}: {doc['error']}")
                return doc["result"]

    def close(self) -> str:
        """Ends chromium; returns its stderr (the console log)."""
        try:
            self.call("Browser.close")
        except (RuntimeError, TimeoutError, OSError):
            pass
        try:
            _, err = self.proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
        os.close(self.to_w)
        self.reader.close()
        return err.decode(errors="replace")


FLAGS = ["--enable-unsafe-swiftshader", "--use-angle=swiftshader"]
"""WebGL on the CPU: headless Chromium without a GPU needs these for model-viewer to draw."""


def _evaluate(cdp: _Pipe, session: str, url: str, timeout: float) -> dict:
    """:data:`CHECK_JS`'s result, evaluated once the page at ``url`` is the one loaded (the new
    tab starts on about:blank; evaluating during the navigation loses the context)."""
    for _ in range(200):
        try:
            href = cdp.call(
                "Runtime.evaluate", session, expression="location.href", returnByValue=True
            )
            if href.get("result", {}).get("value") == url:
                return cdp.call(
                    "Runtime.evaluate",
                    session,
                    expression=CHECK_JS,
                    awaitPromise=True,
                    returnByValue=True,
                    timeout=int(timeout * 1000),
                )
        except RuntimeError as exc:
            if "context was destroyed" not in str(exc):
                raise
        time.sleep(0.25)
    raise RuntimeError(f"chromium never showed {url}")


def check_viewers(
    page: Path,
    screenshot: Path | None = None,
    width: int = 1280,
    height: int = 1600,
    timeout: float = 300,
    at: int | None = None,
) -> dict:
    """``{"defined", "viewers": [{"alt", "upgraded", "loaded", "canvas", "drawn"}], "errors",
    "console"}`` (the module docstring's checks); saves a PNG of the page's top ``width`` ×
    ``height`` to ``screenshot``, taken after the checks (the views have drawn); with ``at``
    the page scrolled so that its ``at``-th ``<model-viewer>``'s section is on top."""
    exe = chromium()
    if exe is None:
        raise RuntimeError("chromium is not installed (scripts/system_deps.sh installs it)")
    text = page.read_text().replace("<head>", "<head>" + HEAD_SCRIPT, 1)
    with tempfile.TemporaryDirectory() as tmp:
        probe = Path(tmp) / "page.html"
        probe.write_text(text)
        env = {**os.environ, "HOME": tmp}  # a throw-away profile
        flags = [
            *_flags(),
            *FLAGS,
            f"--user-data-dir={tmp}/profile",
            f"--window-size={width},{height}",
        ]
        cdp = _Pipe(exe, flags, env, timeout)
        try:
            target = cdp.call("Target.createTarget", url=probe.as_uri())["targetId"]
            s = cdp.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
            cdp.call(
                "Emulation.setDeviceMetricsOverride",
                s,
                width=width,
                height=height,
                deviceScaleFactor=1,
                mobile=False,
            )
            res = _evaluate(cdp, s, probe.as_uri(), timeout)
            if "exceptionDetails" in res:
                raise RuntimeError(f"the check script failed: {res['exceptionDetails']}")
            doc = json.loads(res["result"]["value"])
            if screenshot is not None:
                if at is not None:
                    js = (
                        f"(() => {{const v = document.querySelectorAll('model-viewer')[{int(at)}];"
                        "(v.closest('section, .card, div') || v).scrollIntoView({block: 'start'});"
                        "return true;})()"
                    )
                    cdp.call("Runtime.evaluate", s, expression=js)
                    time.sleep(1.0)
                png = cdp.call("Page.captureScreenshot", s, format="png")["data"]
                screenshot.parent.mkdir(parents=True, exist_ok=True)
                screenshot.write_bytes(base64.b64decode(png))
        finally:
            log = cdp.close()
    doc["console"] = [  # the page's console; WebGL's "GPU stall" notes are not errors
        ln
        for ln in log.splitlines()
        if "CONSOLE" in ln and "error" in ln.lower() and "GL Driver Message" not in ln
    ]
    return doc


def problems(doc: dict, min_drawn: float = 0.01) -> list[str]:
    """What is wrong with :func:`check_viewers`'s result, one line each (empty: all good)."""
    out = [] if doc["defined"] else ["<model-viewer> is not defined: its script did not run"]
    if not doc["viewers"]:
        out.append("no <model-viewer> on the page")
    for v in doc["viewers"]:
        if not (v["upgraded"] and v["loaded"] and v["drawn"] >= min_drawn):
            out.append(
                f"{v['alt']}: upgraded {v['upgraded']}, loaded {v['loaded']}, "
                f"drawn {v['drawn']:.3f}"
            )
    return out + doc["errors"] + doc["console"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.viewercheck", description=__doc__)
    ap.add_argument("page", type=Path, help="a priorlib report HTML file")
    ap.add_argument("--screenshot", type=Path, metavar="PNG", help="save the page's top here")
    ap.add_argument("--height", type=int, default=1600, help="screenshot height (default 1600)")
    ap.add_argument(
        "--at", type=int, default=None, metavar="N", help="screenshot from the N-th 3D view's part"
    )
    a = ap.parse_args(argv)
    if not a.page.is_file():
        print(f"{a.page}: no such file", file=sys.stderr)
        return 2
    doc = check_viewers(a.page, a.screenshot, height=a.height, at=a.at)
    bad = problems(doc)
    print(f"{a.page}: {len(doc['viewers'])} 3D views, " + ("all drawn" if not bad else "problems:"))
    for line in bad:
        print(f"  {line}")
    if a.screenshot:
        print(f"{a.screenshot}: screenshot")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
