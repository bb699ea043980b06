"""A prior that later views contradict is dropped (issue 25 §1): ``ObjectMapper.drop_prior``
maps the object from its real keyframes again — a model of its own on their points' box, in the
world frame, no synthesized views — and the keyframes are the views a mapper without the prior
kept, at the same world poses."""

from __future__ import annotations

import numpy as np

from online.camera import backproject_depth
from online.mapping.config import KeyframeConfig
from online.mapping.mapper import MapperConfig, ObjectMapper
from online.model.config import FitConfig
from online.model.keyframes import PriorCandidate


def test_drop_prior_maps_from_the_real_keyframes(scene, bunny_prior):
    _, frames = scene
    prior, T = bunny_prior
    wrong = T.copy()
    wrong[:3, 3] += [0.2, 0.0, 0.0]  # 20 cm off: what a contradicted prior looks like
    cfg = MapperConfig(
        keyframes=KeyframeConfig(every=2), fit=FitConfig(rays=256, holdout_views=0, backend="cpu")
    )
    plain, m = ObjectMapper(cfg), ObjectMapper(cfg)
    for f in frames[:4]:
        plain.add_frame(f)
        m.add_frame(f)
    m.add_prior(1, PriorCandidate(prior.model, prior.K, prior.T_world_cam, prior.hw), wrong)
    assert m.has_prior(1) and not np.allclose(m.tracks[1].T_model_world, np.eye(4))
    m.drop_prior(1)
    t, ref = m.tracks[1], plain.tracks[1]
    assert not m.has_prior(1) and t.synthetic == [] and np.allclose(t.T_model_world, np.eye(4))
    assert len(t.keyframes) == len(ref.keyframes) == 2
    for (v, _), (r, _) in zip(t.keyframes, ref.keyframes):
        np.testing.assert_allclose(v.T_world_cam, r.T_world_cam, atol=1e-9)
        pts = backproject_depth(np.where(v.mask[0], v.depth[0], 0.0), v.K[0], v.T_world_cam[0])
        lo, hi = t.model.box_min, t.model.box_max
        assert ((pts >= lo) & (pts <= hi)).all()  # the box holds every point it saw
    m.add_frame(frames[4])  # and it goes on mapping
    assert t.steps > 0 and not m.has_prior(1)
