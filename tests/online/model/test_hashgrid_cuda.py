"""CUDA path (tiny-cuda-nn, else torch on the GPU) against the reference; needs a GPU."""

from __future__ import annotations

import pytest
import torch

pytestmark = [
    pytest.mark.cuda,
    pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU"),
]


def test_cuda_encode_matches_reference():
    from online.model.config import ModelConfig
    from online.model.field import encode
    from online.model.hashgrid import GridLayout, init_params

    lay = GridLayout.from_config(ModelConfig())
    g = torch.Generator().manual_seed(0)
    params = init_params(2, lay, 1e-2, g)
    x = torch.rand(2, 5000, 3, generator=g)
    ref = encode(x, params.clone().requires_grad_(), lay, "torch")
    pc = params.cuda().requires_grad_()
    out = encode(x.cuda(), pc, lay, "cuda")
    torch.testing.assert_close(out.cpu(), ref, rtol=1e-4, atol=1e-5)
    go = torch.randn_like(ref)
    pr = params.clone().requires_grad_()
    (g_ref,) = torch.autograd.grad(encode(x, pr, lay, "torch"), pr, go)
    (g_cuda,) = torch.autograd.grad(out, pc, go.cuda())
    torch.testing.assert_close(g_cuda.cpu(), g_ref, rtol=1e-4, atol=1e-5)


def test_fit_runs_on_gpu():
    """Analytic ellipsoid views (no Open3D or pymeshlab: the GPU image has neither)."""
    from online.model.config import FitConfig
    from online.model.fitting import fit_object
    from online.raycast import ellipsoid_views

    views = ellipsoid_views((0.3, -0.2, 0.8), (0.075, 0.05, 0.04), n_views=40, size=96)
    res = fit_object(views, fit_cfg=FitConfig(steps=100, rays=4096, device="cuda"))
    assert res.report["backend"] == "cuda"
    curve = res.report["loss_curve"]
    assert curve[-1]["total"] < 0.6 * curve[0]["total"]
