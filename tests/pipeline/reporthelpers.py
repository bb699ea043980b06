"""What the report tests build once: a two-object synthetic scene, a real small library of it
(a fast workflow, the random-weight test encoder) and a 6-frame sequence of the scene."""

from __future__ import annotations

from pathlib import Path

import yaml

from tests.conftest import run_cli

TEST_MODEL = {"PRIORLIB_ALLOW_TEST_MODEL": "1"}
"""The environment that lets a build use the random-weight ``test-tiny`` encoder."""


def scene_library_sequence(root: Path, steps: int) -> tuple[Path, Path, Path]:
    """``root/scene`` (2 objects, seed 3), ``root/lib.h5`` (6 views at 64 px, ``steps`` fit
    steps) and ``root/seq`` (6 frames at 160 px): (scene, library, sequence)."""
    from pipeline.scenes.synthetic import SceneSpec, write_scene

    scene, lib, seq = root / "scene", root / "lib.h5", root / "seq"
    write_scene(scene, SceneSpec(n_objects=2, resolution=8, seed=3))
    wf = root / "wf.yaml"
    wf.write_text(
        yaml.safe_dump(
            {
                "render": {"views": 6, "resolution": 64},
                "fit": {"steps": steps, "rays": 512},
                "embed": {"clip_model": "test-tiny"},
                "execution": {"workers": 1},
            }
        )
    )
    run_cli("build", scene, "-o", lib, "--workflow", wf, "--quiet", check=True, timeout=1800,
            env=TEST_MODEL)  # fmt: skip
    run_cli("make-sequence", scene, "-o", seq, "--frames", 6, "--width", 160, check=True)
    return scene, lib, seq
