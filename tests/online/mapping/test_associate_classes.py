"""Per-frame classes from a segmenter's ``<stem>.json`` (online/sequences/recording.py MaskDir,
online/mapping/associate.py): background classes leave the mask, and a mask never joins a
track of another class. Hand-made: a 40 × 40 patch at 2 m in front of a camera at the origin,
the same patch in three frames."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from online.errors import InputError
from online.mapping.associate import AssociateConfig, Associator
from online.sequences import Frame
from online.sequences.recording import MaskDir


def _frame(seg_id: int, cls: str | None) -> Frame:
    depth = np.zeros((60, 60), np.float32)
    depth[10:50, 10:50] = 2.0
    inst = np.zeros((60, 60), np.int64)
    inst[10:50, 10:50] = seg_id
    K = np.array([[50.0, 0, 29.5], [0, 50.0, 29.5], [0, 0, 1]])
    classes = None if cls is None else {seg_id: cls}
    return Frame(np.zeros((60, 60, 3), np.float32), depth, inst, K, np.eye(4), classes)


def test_a_mask_never_joins_a_track_of_another_class():
    a = Associator(AssociateConfig(planes=False, refine=0, min_frames=1))
    ids = [int(a(_frame(s, c)).instances[30, 30]) for s, c in ((5, "chair"), (9, "table"))]
    assert ids[0] != ids[1]  # the same surface, another class: another object
    third = a(_frame(2, "chair"))
    assert int(third.instances[30, 30]) == ids[0] and third.classes == {ids[0]: "chair"}
    assert a.summary()["classes"] == {"obj_0001": "chair", "obj_0002": "table"}
    b = Associator(AssociateConfig(planes=False, refine=0, min_frames=1))
    ids = [int(b(_frame(s, None)).instances[30, 30]) for s in (5, 9)]
    assert ids[0] == ids[1]  # no classes: the surface alone decides


def test_per_frame_json_sends_background_classes_to_the_background(tmp_path):
    m = np.zeros((4, 6), np.uint16)
    m[0, :3], m[1, :3], m[3, 5] = 1, 2, 7
    Image.fromarray(m).save(tmp_path / "000010.png")
    doc = {"1": {"class": "chair", "score": 0.9}, "2": {"class": "Floor", "score": 0.8}}
    (tmp_path / "000010.json").write_text(json.dumps(doc))
    Image.fromarray(m).save(tmp_path / "000011.png")
    (tmp_path / "000011.json").write_text(json.dumps([{"id": 7, "name": "wall"}]))
    d = MaskDir(tmp_path)
    a = d.read(10, (4, 6))
    assert (a[0, :3] == 1).all() and (a[1] == 0).all() and a[3, 5] == 7  # floor → 0
    assert d.frame_classes(10) == {1: "chair", 2: "floor"}
    b = d.read(11, (4, 6))
    assert b[3, 5] == 0 and b[1, 0] == 2  # wall → 0, id 2 is nothing special in this frame
    (tmp_path / "000011.json").write_text('{"7": {"score": 1}}')
    with pytest.raises(InputError, match="000011.json"):
        d.read(11, (4, 6))
