"""benchmarks/vmap_peer.py's changes to a copy of vMAP's code (issue 26 §1): each is made
exactly where vMAP's text is, the user's checkout is left as it was, and a checkout whose text
differs stops the run naming the file."""

import sys

import pytest

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT))


def _checkout(root, drop: str | None = None):
    """A folder with every text the patches look for, once, in vMAP's files (``drop``: a
    file left without its texts)."""
    from benchmarks.vmap_peer import PATCHES

    texts: dict[str, list[str]] = {}
    for name, old, _ in PATCHES:
        texts.setdefault(name, []).append(old)
    for name, olds in texts.items():
        body = "".join(o if o.endswith("\n") else o + "\n" for o in olds)
        if name == "train.py":
            body = "import os\n" + "if __name__ == '__main__':\n" + body
        (root / name).write_text("" if name == drop else body)
    return root


def test_the_copy_is_patched_and_the_checkout_untouched(tmp_path):
    from benchmarks.vmap_peer import PATCHES, patch_vmap

    src = tmp_path / "vMAP"
    src.mkdir()
    _checkout(src)
    before = {p.name: p.read_text() for p in src.iterdir()}
    patch_vmap(src, tmp_path / "copy")
    assert {p.name: p.read_text() for p in src.iterdir()} == before
    for name, _, new in PATCHES:
        assert new in (tmp_path / "copy" / name).read_text()
    train = (tmp_path / "copy" / "train.py").read_text()
    # the helpers come before the script's body, after its imports
    assert train.index("class _NoWindow") < train.index("if __name__")
    assert train.index("import os") < train.index("class _NoWindow")


def test_a_changed_checkout_is_refused_naming_the_file(tmp_path):
    from benchmarks.vmap_peer import patch_vmap

    src = tmp_path / "vMAP"
    src.mkdir()
    _checkout(src, drop="trainer.py")
    with pytest.raises(SystemExit, match="trainer.py: expected"):
        patch_vmap(src, tmp_path / "copy")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(SystemExit, match="not a vMAP checkout"):
        patch_vmap(empty, tmp_path / "copy2")
