"""online.atomic: outputs appear whole or not at all, and never replace what is not theirs."""

from __future__ import annotations

import pytest

from online.atomic import atomic_dir, atomic_path, write_text
from online.errors import InputError


def test_atomic_dir_replaces_its_own_output_whole(tmp_path):
    out = tmp_path / "run"
    with atomic_dir(out, "report.json") as tmp:
        (tmp / "report.json").write_text("1")
    with atomic_dir(out, "report.json") as tmp:  # its own output: replaced
        (tmp / "report.json").write_text("2")
    assert (out / "report.json").read_text() == "2"
    with pytest.raises(RuntimeError):
        with atomic_dir(out, "report.json") as tmp:
            (tmp / "report.json").write_text("3")
            raise RuntimeError("killed half way")
    assert (out / "report.json").read_text() == "2"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no temporary left


def test_refuses_paths_that_are_not_its_to_replace(tmp_path):
    """A file as the output folder, a foreign non-empty folder, a file on the way, a folder as
    an output file: InputError naming the path, and what was there is untouched."""
    f = tmp_path / "notes.txt"
    f.write_text("mine")
    with pytest.raises(InputError, match="notes.txt: exists and is a file"):
        with atomic_dir(f, "report.json"):
            pass
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("x")
    with pytest.raises(InputError, match="not an output of this command \\(no report.json\\)"):
        with atomic_dir(mine, "report.json"):
            pass
    with pytest.raises(InputError, match="notes.txt is a file, not a folder"):
        write_text(f / "sub" / "x.md", "y")
    with pytest.raises(InputError, match="is a folder: give a file name"):
        with atomic_path(mine):
            pass
    assert f.read_text() == "mine" and (mine / "thesis.tex").read_text() == "x"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine", "notes.txt"]
    empty = tmp_path / "empty"
    empty.mkdir()
    with atomic_dir(empty, "report.json") as tmp:  # an empty folder may be used
        (tmp / "report.json").write_text("1")
    assert (empty / "report.json").is_file()
