"""online.mapping.config: nested settings that check themselves, profiles that extend others,
earlier releases' flat keys, dotted overrides, and the CLI that builds one RunConfig."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from online.configs import from_dict, to_dict
from online.mapping.cli import build_parser, method_config, run_config
from online.mapping.config import (
    BackgroundConfig,
    KeyframeConfig,
    MapperConfig,
    PauseConfig,
    apply_overrides,
    load_config,
    nest_legacy,
    read_profile,
)
from online.mapping.tsdf import TSDFConfig

WORKFLOWS = Path(__file__).parents[3] / "workflows"


def _args(*flags):
    return build_parser().parse_args(["seq", "-o", "out", *flags])


def test_each_group_checks_itself():
    for make, match in (
        (lambda: KeyframeConfig(every=0), "keyframes.every must be >= 1, got 0"),
        (lambda: KeyframeConfig(per_step=0), "keyframes.per_step"),
        (lambda: PauseConfig(window=0), "pause.window"),
        (lambda: PauseConfig(tol=-0.1), "pause.tol"),
        (lambda: BackgroundConfig(keyframe_every=0), "background.keyframe_every"),
        (lambda: BackgroundConfig(box=((0, 0, 0), (1, -1, 1))), "X0 Y0 Z0 < X1 Y1 Z1"),
        (lambda: MapperConfig(min_pixels=0), "min_pixels"),
        (lambda: MapperConfig(box_growth=0.5), "box_growth"),
    ):
        with pytest.raises(ValueError, match=match):
            make()


def test_the_scannet_profile_says_only_what_differs_and_equals_the_replica_one_but_that():
    """paper-map-scannet.yaml extends paper-map.yaml: σ = 10 cm and vMAP's ScanNet background
    scale 10, every other setting the Replica profile's."""
    replica = load_config(WORKFLOWS / "paper-map.yaml")
    scannet = load_config(WORKFLOWS / "paper-map-scannet.yaml")
    assert (scannet.fit.sigma, scannet.background.mlp.scale) == (0.1, 10.0)
    same = replace(
        scannet,
        fit=replace(scannet.fit, sigma=replica.fit.sigma),
        background=replace(
            scannet.background,
            mlp=replace(scannet.background.mlp, scale=replica.background.mlp.scale),
        ),
    )
    assert same == replica
    assert len((WORKFLOWS / "paper-map-scannet.yaml").read_text().splitlines()) < 15


def test_extends_merges_groups_key_by_key_and_refuses_a_loop(tmp_path):
    (tmp_path / "a.yaml").write_text("pause: {steps: 50, min_steps: 100}\nseed: 4\n")
    (tmp_path / "b.yaml").write_text("extends: a.yaml\npause: {steps: 7}\n")
    c = load_config(tmp_path / "b.yaml")
    assert (c.pause.steps, c.pause.min_steps, c.seed) == (7, 100, 4)
    (tmp_path / "c.yaml").write_text("extends: d.yaml\n")
    (tmp_path / "d.yaml").write_text("extends: c.yaml\n")
    with pytest.raises(ValueError, match="loops back"):
        read_profile(tmp_path / "c.yaml")


def test_a_config_yaml_of_an_earlier_release_reads_as_the_same_settings(tmp_path):
    """The flat keys runs wrote before the settings were grouped (``keyframe_every``,
    ``pause: true``, ``pause_steps``, ``background: true``, ``background_kind`` ...) land in
    their groups: an old run's config.yaml reruns with the same settings."""
    old = {
        "keyframe_every": 6,
        "keyframe_count": "object",
        "max_keyframes": 9,
        "keyframe_prune": "random",
        "keyframes_per_step": 4,
        "background": True,
        "background_kind": "vmap_mlp",
        "background_keyframe_every": 7,
        "background_box": [[0, 0, 0], [1, 1, 1]],
        "pause": False,
        "pause_steps": 10,
        "pause_min_steps": 20,
        "pause_window": 3,
        "pause_tol": 0.5,
        "seed": 2,
    }
    c = from_dict(MapperConfig, nest_legacy(old))
    assert c.keyframes == KeyframeConfig(6, "object", 9, "random", 4)
    assert (c.background.enabled, c.background.kind, c.background.keyframe_every) == (
        True,
        "vmap_mlp",
        7,
    )
    assert c.background.box == ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    assert c.pause == PauseConfig(False, 10, 20, 3, 0.5) and c.seed == 2
    # and today's config.yaml reads back as itself
    assert from_dict(MapperConfig, nest_legacy(to_dict(c))) == c


def test_flags_and_set_override_the_profile_in_that_order():
    c = method_config(
        _args(
            "--config",
            str(WORKFLOWS / "paper-map.yaml"),
            "--keyframe-every",
            "4",
            "--pause",
            "--set",
            "pause.steps=100",
            "--set",
            "keyframes.every=8",
            "--set",
            "background.box=[[0, 0, 0], [2, 2, 2]]",
        )
    )
    assert c.keyframes.every == 8 and c.keyframes.count == "object"  # --set last
    assert c.pause.enabled and c.pause.steps == 100
    assert c.background.box == ((0.0, 0.0, 0.0), (2.0, 2.0, 2.0))
    assert c.fit.rays == 9600 and c.fill_cavities is False  # the profile's
    assert apply_overrides({}, ["fit.rays=64"]) == {"fit": {"rays": 64}}


def test_set_reaches_the_tsdf_settings_and_flags_it_has_not_are_refused():
    cfg = run_config(_args("--method", "tsdf", "--set", "trunc_voxels=3", "--background"))
    assert isinstance(cfg.mapper, TSDFConfig)
    assert (cfg.mapper.trunc_voxels, cfg.mapper.background, cfg.mapper.voxel) == (3.0, True, 0.005)
    for flags in (["--rays", "64"], ["--pause"], ["--keep-cavities"], ["--grid", "64"]):
        with pytest.raises(ValueError, match="is for --method neural, not tsdf"):
            run_config(_args("--method", "tsdf", *flags))


def test_one_run_config_holds_the_whole_run():
    cfg = run_config(
        _args("--max-frames", "5", "--stride", "2", "--grid", "64", "--seeds", "3", "--erode", "1"),
        ["priorlib-map", "x"],
    )
    assert (cfg.frames, cfg.stride, cfg.seeds, cfg.erode) == (5, 2, 3, 1)
    assert (cfg.mesh.grid, cfg.mesh.voxel) == (64, None)
    assert cfg.command == ["priorlib-map", "x"] and isinstance(cfg.mapper, MapperConfig)
    assert run_config(_args()).mesh.voxel == 0.005
    assert run_config(_args("--method", "tsdf-scene")).mesh.voxel == 0.01


def test_every_method_has_the_run_s_mapper_interface():
    from online.mapping.run import METHODS, Mapper

    for name, method in METHODS.items():
        cfg = method.config_cls()
        if name != "neural":
            cfg = replace(cfg, voxel=0.005)
        assert isinstance(method.make(cfg), Mapper), name
