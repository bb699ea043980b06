"""online.sequence: vMAP's Replica sequence layout, written and read back."""

from __future__ import annotations

import numpy as np
import pytest

from online.errors import InputError
from online.sequence import REPLICA_K, VmapReplicaSequence, write_vmap_replica


def _frames(n=3, H=12, W=16, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        color = rng.random((H, W, 3)).astype(np.float32)
        depth = rng.uniform(0.3, 9.0, (H, W)).astype(np.float32)  # some beyond 8 m
        inst = rng.integers(0, 4, (H, W))
        T = np.eye(4)
        T[:3, 3] = [i, 2.0 * i, -1.0]
        out.append((color, depth, inst, REPLICA_K, T))
    return out


def test_round_trip(tmp_path):
    frames = _frames()
    classes = [np.where(f[2] == 3, 40, 7) for f in frames]  # instance 3 is a wall (class 40)
    write_vmap_replica(tmp_path / "seq", frames, classes)
    seq = VmapReplicaSequence(tmp_path / "seq")
    assert len(seq) == 3
    for (color, depth, inst, _, T), f in zip(frames, seq):
        np.testing.assert_allclose(f.color, np.round(color * 255) / 255, atol=1e-6)
        want = np.where(depth > 8.0, 0.0, np.round(depth * 1000) / 1000)  # mm, > 8 m invalid
        np.testing.assert_allclose(f.depth, want, atol=1e-6)
        assert np.array_equal(f.instances, np.where(inst == 3, 0, inst))  # background → 0
        np.testing.assert_allclose(f.T_world_cam, T)
        np.testing.assert_allclose(f.K, REPLICA_K)
    with pytest.raises(IndexError):
        seq[3]


def test_bad_sequences_name_the_file(tmp_path):
    with pytest.raises(InputError, match="traj_w_c.txt: not found"):
        VmapReplicaSequence(tmp_path)
    write_vmap_replica(tmp_path / "seq", _frames(2))
    (tmp_path / "seq" / "depth" / "depth_1.png").write_bytes(b"not a png")
    seq = VmapReplicaSequence(tmp_path / "seq")
    with pytest.raises(InputError, match="depth_1.png: not a readable image"):
        seq[1]
    (tmp_path / "seq" / "traj_w_c.txt").write_text("1 2 3\n")
    with pytest.raises(InputError, match="16 finite numbers"):
        VmapReplicaSequence(tmp_path / "seq")
