"""One object id form (``obj_0004``); the instance number accepted on every input."""

from __future__ import annotations

import argparse

import pytest

from online.ids import canonical_id, instance_arg, instance_number, object_name


def test_forms_by_hand():
    assert object_name(4) == "obj_0004" and object_name(12345) == "obj_12345"
    for text in ("4", "obj_4", "obj_0004", " 4 ", 4):
        assert instance_number(text) == 4 and canonical_id(text) == "obj_0004"
    assert instance_number("bunny") is None and canonical_id("bunny") == "bunny"
    assert instance_number("obj_4a") is None and instance_number(-1) is None
    with pytest.raises(ValueError):
        object_name(-3)
    with pytest.raises(argparse.ArgumentTypeError, match="4 or obj_0004"):
        instance_arg("vase")


def test_every_command_accepts_both_forms():
    from online.mapping.cli import build_parser as map_parser
    from pipeline.cli import build_parser

    cli = build_parser()
    args = cli.parse_args(
        ["fit", "work", "--object", "4", "--object", "obj_0005", "--object", "bunny"]
    )
    assert args.objects == ["obj_0004", "obj_0005", "bunny"]
    assert (
        cli.parse_args(["mesh", "lib.h5", "--object", "7", "-o", "m.glb"]).object_id == "obj_0007"
    )
    args = cli.parse_args(["evaluate", "map", "--scene", "s", "--object", "3", "obj_0004"])
    assert args.objects == [3, 4]  # the ground truth is keyed by instance number
    assert map_parser().parse_args(["seq", "-o", "o", "--ignore", "obj_0009", "2"]).ignore == [9, 2]
