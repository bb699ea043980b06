"""benchmarks/fit.py's FLOP count of the fused step, against a hand count, and its matmul rate."""

import sys

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT))


def test_step_flops_by_hand():
    """Paper settings: 9600 rays, 7200 object rays × 14 points = 100800, 2400 mask-0 × 24 =
    57600, 158400 in all. Per point: a grid pass 16 levels × 8 × (2 + 4·2) = 1280; occupancy
    head 32 → 32 → 1: 3 · 2 (32·32 + 32·1) = 6336; colour head 64 → 32 → 3: 3 · 2 (64·32 +
    32·3) = 12864. Step: 158400 (1280 + 6336) + 100800 (1280 + 12864) = 2 632 089 600."""
    from benchmarks.fit import step_flops

    f = step_flops()
    assert (f["points"], f["object_points"]) == (158400, 100800)
    assert (f["grid_per_point"], f["occ_mlp_per_point"], f["color_mlp_per_point"]) == (
        1280,
        6336,
        12864,
    )
    assert f["flops"] == 158400 * 7616 + 100800 * 14144 == 2_632_089_600


def test_matmul_rate_is_measured():
    from benchmarks.fit import matmul_rate

    mm = matmul_rate(1, 1000, reps=2)
    assert mm["mlp_shape"]["shape"] == [1000, 64, 32] and mm["square_2048"]["gflops"] > 0
    assert (
        abs(mm["mlp_shape"]["gflops"] * mm["mlp_shape"]["seconds"] - 2 * 1000 * 64 * 32 / 1e9)
        < 1e-9
    )
