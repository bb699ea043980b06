"""Issue 27, findings 7-10: implausible or corrupt library data is refused in one line naming
the library and the object (boxes, NaN or flipped model data, datasets claiming huge shapes),
``priorlib mesh`` caps its grid, and a disk that fills while the library is written is one line.
Libraries are real files written by the index stage from the tests' own stage outputs."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from online.errors import InputError
from online.library import Library

h5py = pytest.importorskip("h5py")


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    from pipeline.stages.index import IndexConfig, IndexStage
    from tests.libhelpers import make_objects

    root = tmp_path_factory.mktemp("hostile")
    entries = make_objects(root, names={"cow", "bone"}, n_views=4, res=48)
    path = root / "library.h5"
    IndexStage().run(entries, IndexConfig(), path, {})
    return path


def _copy(lib, tmp_path, name="lib.h5"):
    out = tmp_path / name
    shutil.copy(lib, out)
    return out


def _one_line(res, *words):
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    for w in words:
        assert w in lines[0], lines[0]


def test_the_index_records_a_digest_the_reader_checks(lib):
    with Library(lib) as L:
        assert len(str(L._f["objects/obj_0000"].attrs["model_sha256"])) == 64
        L.load_model("obj_0000")  # intact: loads


def test_an_implausible_box_is_refused(lib, tmp_path, cli):
    p = _copy(lib, tmp_path)
    with h5py.File(p, "r+") as f:
        f["objects/obj_0001/box"][...] = [[-1e6] * 3, [1e6] * 3]
    with Library(p) as L, pytest.raises(InputError, match="obj_0001.*implausible"):
        L.info("obj_0001")
    res = cli("inspect", p)
    assert res.returncode == 2
    _one_line(res, str(p), "obj_0001", "implausible")


def test_a_flipped_block_inside_a_grid_is_detected(lib, tmp_path, cli):
    p = _copy(lib, tmp_path)
    with h5py.File(p, "r") as f:
        d = f["objects/obj_0000/model/shape_grid"]
        off = d.id.get_offset() + d.nbytes // 2
    raw = bytearray(p.read_bytes())
    raw[off : off + 16] = bytes(b ^ 0x01 for b in raw[off : off + 16])  # plausible values
    p.write_bytes(bytes(raw))
    with Library(p) as L:
        L.info("obj_0000")  # the record reads fine ...
        with pytest.raises(InputError, match="obj_0000.*digest"):
            L.load_model("obj_0000")  # ... the model does not
        L.load_model("obj_0001")
    res = cli("mesh", p, "--object", "obj_0000", "-o", tmp_path / "m.ply", "--grid", "16")
    assert res.returncode == 2 and not (tmp_path / "m.ply").exists()
    _one_line(res, str(p), "obj_0000", "digest")


def test_nan_model_values_are_refused(lib, tmp_path):
    p = _copy(lib, tmp_path)
    with h5py.File(p, "r+") as f:
        f["objects/obj_0001/model/occ_mlp.weights.0"][0, 0] = np.nan
        del f["objects/obj_0001"].attrs["model_sha256"]  # an older library: no digest
    with Library(p) as L, pytest.raises(InputError, match="obj_0001.*NaN"):
        L.load_model("obj_0001")


def _huge(f, name, shape, dtype):
    """Replace dataset ``name`` by one that claims ``shape`` in a few bytes (chunked, unwritten)."""
    del f[name]
    f.create_dataset(name, shape=shape, dtype=dtype, chunks=(1,) * len(shape), compression="gzip")


@pytest.mark.parametrize(
    "name, shape, dtype, what",
    [
        ("objects/obj_0000/views/K", (2**28, 3, 3), "f8", "views/K claims shape"),
        ("objects/obj_0000/views/T_world_cam", (5, 4, 4), "f8", "V is 4 elsewhere"),
        ("objects/obj_0000/thumbnail", (200000, 200000, 3), "u1", "thumbnail claims shape"),
        ("index/object_ids", (2**30,), h5py.string_dtype(), "/index/object_ids"),
    ],
)
def test_datasets_claiming_huge_shapes_are_refused_before_reading(
    lib, tmp_path, cli, name, shape, dtype, what
):
    p = _copy(lib, tmp_path)
    with h5py.File(p, "r+") as f:
        _huge(f, name, shape, dtype)
    assert p.stat().st_size < 2 * lib.stat().st_size
    with pytest.raises(InputError, match=what.replace("/", ".")):
        with Library(p) as L:
            L.info("obj_0000")
            L.thumbnail("obj_0000")
    res = (
        cli("inspect", p)
        if "thumbnail" not in name
        else cli("report", p, "-o", tmp_path / "r.html")
    )
    assert res.returncode == 2
    _one_line(res, str(p), what)


def test_mesh_refuses_a_grid_it_cannot_hold(tmp_path, cli):
    """A plausible 40 m object at the default 5 mm voxel would need 8000³ points."""
    import trimesh

    from tests.libhelpers import render, ring_poses, write_fit

    big = trimesh.creation.box((40.0, 30.0, 20.0))
    small = trimesh.creation.icosphere(1, radius=0.1)
    small.visual.vertex_colors = np.tile([200, 100, 50, 255], (len(small.vertices), 1))
    views = render(small, ring_poses((0.0, 0.0, 0.0), 0.6, 2), 16)
    write_fit(tmp_path / "work" / "objects" / "hall" / "fit", big, views)
    res = cli("mesh", tmp_path / "work", "--object", "hall", "-o", tmp_path / "hall.ply")
    assert res.returncode == 2 and not (tmp_path / "hall.ply").exists()
    _one_line(res, "object 'hall'", "× ", "grid", "at most 512³")


@pytest.mark.slow
def test_a_disk_that_fills_while_the_library_is_written_is_one_line(tmp_path, cli):
    """A real ENOSPC: an 18 MiB tmpfs (past the 16 MiB check) and a ~20 MB library."""
    from tests.pipeline.test_disk import _tmpfs
    from tests.reliability.builds import ENV, FAST, mesh_folder, workflow

    src = mesh_folder(tmp_path)
    big = FAST.replace("preview_mesh: false", "preview_mesh: false, model: {log2_table_size: 16}")
    wf, work = workflow(tmp_path, big), tmp_path / "work"
    cli("clean", src, "-o", work, "--workflow", wf, "--quiet", check=True, env=ENV)
    cli("embed", work, "--quiet", check=True, env=ENV)
    with _tmpfs(tmp_path / "full", "size=18m") as full:
        res = cli("index", work, "-o", full / "lib.h5", "--quiet", env=ENV)
        assert res.returncode == 1
        _one_line(res, f"{full}/lib.h5: cannot be written: No space left on device")
        assert list(full.iterdir()) == []  # the temporary file removed
