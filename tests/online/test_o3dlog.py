"""online.o3dlog: Open3D's own warnings (its C++ logger, colour codes, file descriptor 1) land on
the ``open3d`` logger without colour codes, not on stdout; other output still reaches stdout."""

from __future__ import annotations

import logging
import os

import numpy as np

from online.o3dlog import forward, logged, open3d_to_log


def test_open3d_warning_goes_to_the_log_not_stdout(tmp_path, capfd, caplog):
    import open3d as o3d

    missing = tmp_path / "missing.ply"
    with caplog.at_level(logging.WARNING, logger="open3d"), open3d_to_log():
        mesh = o3d.io.read_triangle_mesh(str(missing))
        os.write(1, b"a result line\n")  # not Open3D's: passed on to stdout
    assert len(mesh.vertices) == 0
    out = capfd.readouterr().out
    assert "Open3D" not in out and "\x1b[" not in out
    assert out == "a result line\n"
    msgs = [r.getMessage() for r in caplog.records if r.name == "open3d"]
    assert msgs and any(str(missing) in m or "Read" in m for m in msgs), msgs
    assert all("\x1b" not in m for m in msgs)
    assert all(r.levelno == logging.WARNING for r in caplog.records if r.name == "open3d")


def test_nested_and_decorated_share_one_capture(capfd, caplog):
    import open3d as o3d

    @logged
    def read(path):
        return o3d.io.read_point_cloud(path)

    with caplog.at_level(logging.WARNING, logger="open3d"), open3d_to_log():
        read("/nonexistent/a.ply")
        read("/nonexistent/b.ply")
    assert "Open3D" not in capfd.readouterr().out
    text = " ".join(r.getMessage() for r in caplog.records if r.name == "open3d")
    assert "a.ply" in text and "b.ply" in text


def test_forward_levels_and_colour_codes(caplog):
    class Out:
        text = ""

        def write(self, s):
            self.text += s

        def flush(self):
            pass

    out = Out()
    with caplog.at_level(logging.DEBUG, logger="open3d"):
        forward(
            "\x1b[1;33m[Open3D WARNING] too few correspondences\x1b[0;m\n"
            "[Open3D INFO] 12 points\nplain\n",
            out,
        )
    got = [(r.levelno, r.getMessage()) for r in caplog.records if r.name == "open3d"]
    assert got == [(logging.WARNING, "too few correspondences"), (logging.INFO, "12 points")]
    assert out.text == "plain\n"


def test_registration_still_registers_under_the_capture():
    from online.register import register

    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.1, 0.1, (2000, 3))
    res = register(pts, pts + [0.01, 0.0, 0.0])
    assert res.T_target_source.shape == (4, 4) and 0.0 <= res.fitness <= 1.0


def test_benign_fallback_notes_are_debug(caplog):
    """RANSAC's "too few correspondences after mutual filter, fall back" says what Open3D did
    instead, not that anything failed: DEBUG, so a user's stderr stays quiet; others stay."""
    with caplog.at_level(logging.DEBUG, logger="open3d"):
        forward(
            "[Open3D WARNING] Too few correspondences (6) after mutual filter, fall back to "
            "original correspondences.\n[Open3D WARNING] Read PLY failed\n"
        )
    levels = {r.getMessage()[:9]: r.levelno for r in caplog.records if r.name == "open3d"}
    assert levels == {"Too few c": logging.DEBUG, "Read PLY ": logging.WARNING}
