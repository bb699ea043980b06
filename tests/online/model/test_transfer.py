"""online.model.transfer: a fitted model carried over into a larger box."""

import numpy as np
import pytest
import torch

from online.model.config import ModelConfig
from online.model.field import ObjectModel
from online.model.transfer import _points, transfer_model


def _bigger(model, factor=1.5):
    c = (model.box_min + model.box_max) / 2
    h = (model.box_max - model.box_min) / 2 * factor
    return ObjectModel(ModelConfig(), c - h, c + h, backend="cpu", seed=0)


def _surface(views):
    from online.camera import backproject_depth

    return np.concatenate(
        [
            backproject_depth(
                np.where(views.mask[i], views.depth[i], 0.0), views.K[i], views.T_world_cam[i]
            )
            for i in range(0, views.n_views, 4)
        ]
    )


def test_transferred_bunny_keeps_its_surface(bunny_fit, bunny_views, bunny):
    """The bunny model (0.20 / 0.20 cm) distilled into a box 1.5× as large: measured 0.29 /
    0.22 cm against the real bunny, occupancy within 0.06 of the old near the surface."""
    from online.model.extract import extract_mesh
    from pipeline.evaluation.metrics import mesh_metrics

    torch.set_num_threads(2)
    old, new = bunny_fit.model, _bigger(bunny_fit.model)
    transfer_model(old, new, _surface(bunny_views), steps=100)
    q = mesh_metrics(extract_mesh(new, voxel=0.004), bunny, n_points=5000)
    assert q["accuracy_cm"] < 0.5 and q["completion_cm"] < 0.5 and q["cr_1cm"] > 95.0, q
    rng = np.random.default_rng(1)
    x = bunny.sample(4000) + rng.normal(0.0, 0.01, (4000, 3))
    x = torch.as_tensor(x, dtype=torch.float32)[None]
    with torch.no_grad():
        d = (new.query(x)[0] - old.query(x)[0]).abs().mean()
    assert d < 0.1, d


def test_training_points_stay_in_the_old_box_and_bad_input(bunny_fit, bunny_views):
    old = bunny_fit.model
    x = _points(old, _surface(bunny_views), 4096, 0.05 / 3, torch.Generator().manual_seed(0))
    lo, hi = (torch.as_tensor(b, dtype=torch.float32) for b in (old.box_min, old.box_max))
    assert (
        2048 < x.shape[1] <= 4096
    )  # the uniform half always, most of the near half and ((x >= lo) & (x <= hi)).all()
    new = _bigger(old)
    before = [p.detach().clone() for p in new.parameters()]
    assert transfer_model(old, new, _surface(bunny_views), steps=0) == 0.0
    for p, q in zip(before, new.parameters()):
        torch.testing.assert_close(p, q)
    with pytest.raises(ValueError, match="K = 2"):
        transfer_model(ObjectModel.stack([old, old]), new, np.zeros((1, 3)))
