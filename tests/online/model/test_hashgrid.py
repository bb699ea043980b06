"""Hash-grid encoding: layout, formulas, and the fast CPU kernel against the torch reference."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from online.model import _backend, field, hashgrid_cpu
from online.model.config import ModelConfig
from online.model.field import encode, resolve_backend
from online.model.hashgrid import GridLayout, encode_reference, init_params, level_table


def test_default_layout_is_papers_65k_and_tcnn_sizes():
    lay = GridLayout.from_config(ModelConfig())
    # about 65k per grid (the paper): 12 hashed levels of 2^11 + 4 smaller dense ones
    assert lay.n_params == 2 * int(lay.sizes.sum())
    assert 12 * 2048 * 2 < lay.n_params < 65536
    # by hand: dense levels of res 4, 6, 8, 11 → 64, 216, 512, 1331 → 1336 (ceil8) entries
    assert lay.n_params == 2 * (64 + 216 + 512 + 1336 + 12 * 2048) == 53_408
    # tcnn: scale = 2^(l log2 b) N_min − 1, res = ceil(scale) + 1, size = min(ceil8(res³), T)
    for lv in range(lay.n_levels):
        scale = np.exp2(lv * np.log2(1.4)) * 4 - 1
        res = int(np.ceil(np.float32(scale))) + 1
        assert lay.resolutions[lv] == res
        assert lay.sizes[lv] == min(int(np.ceil(res**3 / 8) * 8), 2048)
    assert lay.hashed.tolist() == [r**3 > 2048 for r in lay.resolutions.tolist()]
    assert lay.hashed[:4].sum() == 0 and lay.hashed[4:].all()
    tcnn_like = GridLayout(16, 2, 11, 16, 1.5)
    assert tcnn_like.n_params == 16 * 2 * 2048 == 65536


def test_dense_level_interpolates_linear_function_exactly():
    lay = GridLayout(1, 2, 11, 8, 1.0)  # one dense level, res 8
    assert not lay.hashed[0]
    res = int(lay.resolutions[0])
    n = int(lay.sizes[0])
    idx = np.arange(n)
    cx, cy = idx % res, (idx // res) % res
    table = np.stack([cx, 2.0 * cy], -1).astype(np.float32)  # feature = linear in corner coords
    params = torch.tensor(table.reshape(1, -1))
    x = torch.rand(1, 500, 3, generator=torch.Generator().manual_seed(1)) * 0.9
    out = encode_reference(x, params, lay)
    pos = x * float(lay.scales[0]) + 0.5
    torch.testing.assert_close(out[..., 0], pos[..., 0], rtol=0, atol=1e-4)
    torch.testing.assert_close(out[..., 1], 2 * pos[..., 1], rtol=0, atol=1e-4)


def test_hashed_index_is_tcnn_prime_hash():
    lay = GridLayout(1, 1, 4, 16, 1.0)  # 16 entries, res 16: hashed
    assert lay.hashed[0]
    # a point exactly on a grid corner picks that corner's entry alone
    scale = float(lay.scales[0])
    c = np.array([5, 9, 3])
    x = torch.tensor(((c - 0.5) / scale)[None, None], dtype=torch.float32)
    h = (5 * 1) ^ (9 * 2654435761) ^ (3 * 805459861)
    entry = (h & 0xFFFFFFFF) % 16
    params = torch.zeros(1, 16)
    params[0, entry] = 7.0
    out = encode_reference(x, params, lay)
    assert out.item() == pytest.approx(7.0, abs=1e-4)


@pytest.mark.parametrize("features", [1, 2, 4])
def test_fast_cpu_matches_reference_outputs_and_gradients(features):
    assert _backend.available(), _backend.build_error()
    lay = GridLayout(8, features, 9, 4, 1.6)
    g = torch.Generator().manual_seed(0)
    params = init_params(3, lay, 1.0, g).requires_grad_()
    x = torch.rand(3, 2000, 3, generator=g)
    x[0, :4] = torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [0.0, 1.0, 0.5], [1.0, 0.0, 0.25]])
    x[1, :2] = torch.tensor([[-0.2, 0.5, 1.3], [0.5, 2.0, -1.0]])  # clamped
    ref = encode(x, params, lay, "torch")
    fast = encode(x, params, lay, "cpu")
    torch.testing.assert_close(fast, ref)
    go = torch.randn_like(ref)
    (g_ref,) = torch.autograd.grad(ref, params, go)
    (g_fast,) = torch.autograd.grad(fast, params, go)
    torch.testing.assert_close(g_fast, g_ref, rtol=1e-5, atol=1e-5)
    assert g_fast.abs().sum() > 0


@pytest.mark.parametrize("nb", [0, 700, 2000])
def test_fast_cpu_pair_matches_two_reference_encodings(nb):
    """Both grids in one pass (shape on all points, appearance on the first nb) = two encodings."""
    lay = GridLayout(8, 2, 9, 4, 1.6)
    g = torch.Generator().manual_seed(1)
    pa = init_params(2, lay, 1.0, g).requires_grad_()
    pb = init_params(2, lay, 1.0, g).requires_grad_()
    x = torch.rand(2, 2000, 3, generator=g) * 1.2 - 0.1
    oa, ob = hashgrid_cpu.encode_pair(x, pa, pb, nb, lay)
    ra = encode(x, pa, lay, "torch")
    rb = encode(x[:, :nb].contiguous(), pb, lay, "torch")
    torch.testing.assert_close(oa, ra)
    torch.testing.assert_close(ob, rb)
    ga, gb = torch.randn_like(ra), torch.randn_like(rb)
    fast = torch.autograd.grad([oa, ob], [pa, pb], [ga, gb])
    ref = torch.autograd.grad([ra, rb], [pa, pb], [ga, gb], allow_unused=True)
    torch.testing.assert_close(fast[0], ref[0], rtol=1e-5, atol=1e-5)
    if nb:
        torch.testing.assert_close(fast[1], ref[1], rtol=1e-5, atol=1e-5)
    else:
        assert fast[1].abs().max() == 0
    with pytest.raises(ValueError, match="nb must be"):
        hashgrid_cpu.encode_pair(x, pa, pb, 2001, lay)


def test_fast_cpu_default_layout_and_levels():
    lay = GridLayout.from_config(ModelConfig())
    g = torch.Generator().manual_seed(3)
    params = init_params(1, lay, 1e-2, g).requires_grad_()
    x = torch.rand(1, 4096, 3, generator=g)
    ref, fast = encode(x, params, lay, "torch"), encode(x, params, lay, "cpu")
    torch.testing.assert_close(fast, ref)
    go = torch.randn_like(ref)
    # sums of ~4096 · 8 terms per entry in a different order (the reference's scatter-add order
    # varies between runs): float32 rounding up to ~1e-5 on entries of magnitude ~1
    torch.testing.assert_close(
        torch.autograd.grad(fast, params, go)[0],
        torch.autograd.grad(ref, params, go)[0],
        rtol=1e-5,
        atol=1e-5,
    )
    # the level view addresses the same numbers as the flat layout
    t0 = level_table(params, lay, 0)
    assert t0.shape == (1, int(lay.sizes[0]), 2)


def test_kernel_builds_into_a_fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PRIORLIB_CACHE", str(tmp_path))
    monkeypatch.setattr(_backend, "_lib", None)
    monkeypatch.setattr(_backend, "_error", None)
    assert _backend.available()
    path = _backend.library_path()
    assert path.parent == tmp_path and path.is_file()
    assert not list(tmp_path.glob(".tmp-*"))


def test_kernel_build_retries_without_march_native(tmp_path, monkeypatch):
    """A compiler that rejects -march=native still gets a (portable) kernel."""
    import shutil

    cxx = tmp_path / "cxx"
    cxx.write_text(
        f'#!/bin/sh\nfor a in "$@"; do [ "$a" = -march=native ] && exit 1; done\n'
        f'exec {shutil.which("g++")} "$@"\n'
    )
    cxx.chmod(0o755)
    monkeypatch.setenv("PRIORLIB_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("CXX", str(cxx))
    monkeypatch.setattr(_backend, "_lib", None)
    monkeypatch.setattr(_backend, "_error", None)
    assert _backend.available(), _backend.build_error()
    lay = GridLayout(4, 2, 8, 4, 1.5)
    p = init_params(1, lay, 1.0, torch.Generator().manual_seed(0))
    x = torch.rand(1, 100, 3)
    torch.testing.assert_close(encode(x, p, lay, "cpu"), encode(x, p, lay, "torch"))


def test_missing_compiler_falls_back_to_torch_with_warning(tmp_path, monkeypatch):
    monkeypatch.setenv("PRIORLIB_CACHE", str(tmp_path))
    monkeypatch.setenv("CXX", "no-such-compiler-xyz")
    monkeypatch.setattr(_backend, "_lib", None)
    monkeypatch.setattr(_backend, "_error", None)

    field._warn_once.cache_clear()
    with pytest.warns(RuntimeWarning, match="torch reference"):
        assert resolve_backend("auto", "cpu") == "torch"
    assert "no-such-compiler-xyz" in _backend.build_error()


def test_bad_inputs_raise_with_shapes():
    lay = GridLayout.from_config(ModelConfig())
    p = torch.zeros(1, lay.n_params)
    with pytest.raises(ValueError, match=r"\(K, N, 3\)"):
        encode(torch.zeros(10, 3), p, lay)
    with pytest.raises(ValueError, match="params must be"):
        encode(torch.zeros(2, 10, 3), p, lay)
    with pytest.raises(ValueError, match="unknown hash-grid backend"):
        resolve_backend("fast", "cpu")
    with pytest.raises(ValueError, match="needs a CUDA device"):
        resolve_backend("cuda", "cpu")
