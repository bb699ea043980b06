"""Stored model: safetensors round trip, rebuild from numpy + JSON alone, bad files."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from online.errors import InputError
from online.model.store import load_model, load_state, model_from_state, save_model


def test_roundtrip_rebuilds_the_same_model(bunny_fit, tmp_path):
    path = tmp_path / "m" / "model.safetensors"
    save_model(path, bunny_fit.model, {"views": bunny_fit.store_meta(), "object_id": "bunny"})
    assert path.is_file() and not list(path.parent.glob(".tmp-*"))
    tensors, meta = load_state(path)
    assert all(isinstance(v, np.ndarray) for v in tensors.values())
    assert meta["object_id"] == "bunny" and len(meta["views"]["T_world_cam"]) == 38
    np.testing.assert_allclose(meta["box_min"], bunny_fit.model.box_min)
    # only numpy arrays and a JSON round-tripped dict are needed (as from the HDF5 library)
    meta2 = json.loads(json.dumps(meta))
    m2 = model_from_state({k: np.array(v) for k, v in tensors.items()}, meta2, backend="torch")
    p = (
        torch.rand(1, 2000, 3) * torch.tensor(m2.box_max - m2.box_min).float()
        + torch.tensor(m2.box_min).float()
    )
    o1, c1 = bunny_fit.model.query(p)
    o2, c2 = m2.query(p)
    torch.testing.assert_close(o2, o1, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(c2, c1, rtol=1e-5, atol=1e-6)


def test_bad_files_raise_input_error(tmp_path, bunny_fit):
    with pytest.raises(InputError, match="not found"):
        load_state(tmp_path / "missing.safetensors")
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a safetensors file at all")
    with pytest.raises(InputError, match="junk.safetensors: not a readable"):
        load_state(junk)
    from safetensors.numpy import save_file

    other = tmp_path / "other.safetensors"
    save_file({"x": np.zeros(3, np.float32)}, str(other))
    with pytest.raises(InputError, match="no priorlib metadata"):
        load_state(other)
    good = tmp_path / "good.safetensors"
    save_model(good, bunny_fit.model)
    tensors, meta = load_state(good)
    tensors.pop("app_grid")
    with pytest.raises(ValueError, match="missing"):
        model_from_state(tensors, meta)
    meta["model_config"]["n_levels"] = 8
    save_file(
        {"shape_grid": np.zeros(3, np.float32)}, str(other), metadata={"priorlib": json.dumps(meta)}
    )
    with pytest.raises(InputError, match="does not match"):
        load_model(other)
    # a hostile config (15 GB of grid for 100000 levels): refused before any tensor is made
    meta["model_config"]["n_levels"] = 100000
    save_file(
        {"shape_grid": np.zeros(3, np.float32)}, str(other), metadata={"priorlib": json.dumps(meta)}
    )
    with pytest.raises(InputError, match=r"other.safetensors: .*levels 100000 \(1\.\.64\)"):
        load_state(other)
    with pytest.raises(ValueError, match=r"levels 100000"):
        model_from_state({}, meta)


def test_save_refuses_stacks(tmp_path):
    from online.model.config import ModelConfig
    from online.model.field import ObjectModel

    m = ObjectModel(ModelConfig(), np.zeros((2, 3)), np.ones((2, 3)))
    with pytest.raises(ValueError, match="K=2"):
        save_model(tmp_path / "x.safetensors", m)
    assert not (tmp_path / "x.safetensors").exists()


def test_model_file_has_the_mode_of_every_other_output(tmp_path):
    """model.safetensors was written 0600 (safetensors' own writer) while every other output
    is 0666 & ~umask: now one mode for all, under any umask."""
    import os
    import stat

    from online.atomic import write_text
    from online.model.config import ModelConfig
    from online.model.field import ObjectModel

    m = ObjectModel(ModelConfig(n_levels=2, log2_table_size=6, hidden=8), np.zeros(3), np.ones(3))
    for umask in (0o022, 0o002, 0o077):
        old = os.umask(umask)
        try:
            save_model(tmp_path / f"m{umask}.safetensors", m)
            write_text(tmp_path / f"other{umask}.json", "{}")
        finally:
            os.umask(old)
        mode = stat.S_IMODE(os.stat(tmp_path / f"m{umask}.safetensors").st_mode)
        assert (
            mode == 0o666 & ~umask == stat.S_IMODE(os.stat(tmp_path / f"other{umask}.json").st_mode)
        )
    tensors, meta = load_state(tmp_path / "m18.safetensors")  # 0o022 == 18: still readable
    assert meta["model_config"]["n_levels"] == 2 and tensors["shape_grid"].ndim == 1
