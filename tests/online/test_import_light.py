"""`online` stays light: importing it (all of it) loads no renderer, mesh tool or open_clip."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("bpy", "mitsuba", "pymeshlab", "open_clip")

CODE = """
import importlib, json, pkgutil, sys
import online
mods = ["online"]
for m in pkgutil.walk_packages(online.__path__, "online."):
    importlib.import_module(m.name)
    mods.append(m.name)
print(json.dumps({"imported": mods, "heavy": [h for h in %r if h in sys.modules],
                  "pipeline": [m for m in sys.modules if m == "pipeline" or m.startswith("pipeline.")]}))
"""


def test_import_online_loads_no_heavy_package():
    p = subprocess.run(
        [sys.executable, "-c", CODE % (HEAVY,)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout.strip().splitlines()[-1])
    for m in ("online.library", "online.retrieval", "online.encoder", "online.crop"):
        assert m in doc["imported"]
    assert doc["heavy"] == [], f"importing online loaded {doc['heavy']}"
    assert doc["pipeline"] == [], f"online must not import pipeline: {doc['pipeline']}"


def test_library_and_retrieval_need_no_torch():
    code = (
        "import sys, online.library, online.retrieval, online.encoder, online.crop; "
        "print('torch' in sys.modules)"
    )
    p = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60
    )
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "False"
