"""A run's object labels when the frames' masks are not persistent instance ids: ``--segment
geometric`` (:mod:`online.mapping.segment`) and ``--associate`` (:mod:`online.mapping.associate`).

:class:`Labelling` sits between the sequence and the mapper in :func:`online.mapping.run.map_frames`:
it labels each frame, keeps each track's mask strip (:mod:`online.mapping.maskstrip`), merges
the maps of tracks the association folds into one (:meth:`Labelling.merge`: the mapper's
``merge`` and the run log's entries), says which tracks are confirmed (priors are tried for
those only) and, at the end, takes the dropped tracks out of the log and writes report.json's
``association`` record.
"""

from __future__ import annotations

import sys

from online.ids import object_name

__all__ = ["Labelling"]


class Labelling:
    """Segmenter, associator and mask strips of a run (module docstring); ``segment`` /
    ``associate``: their configs, or None; ``strips``: whether to keep the mask strips."""

    def __init__(self, segment=None, associate=None, ignore=(), strips: bool = True):
        self.segment = self.assoc = self.strips = None
        if segment is not None:
            from online.mapping.segment import GeometricSegmenter

            self.segment = GeometricSegmenter(segment)
        if associate is not None:
            from online.mapping.associate import Associator
            from online.mapping.maskstrip import MaskStrips

            self.assoc = Associator(associate)
            self.strips = MaskStrips(ignore=ignore) if strips else None

    def __call__(self, number: int, frame):
        """Frame ``number`` (its file number) labelled: segmented, then associated."""
        frame = frame if self.segment is None else self.segment(frame)
        if self.assoc is not None:
            frame = self.assoc(frame)
            if self.strips is not None:
                self.strips.add(number, frame)
        return frame

    def merge(self, mapper, log: dict) -> list[tuple[int, int]]:
        """Merge the tracks folded by the last frame's association: the folded one's map into
        the kept one's (``mapper.merge``), its frames, keyframes and prior tries into the kept
        one's log entry, its strip into the kept one's. Returns the (kept, folded) pairs."""
        if self.assoc is None:
            return []
        pairs = self.assoc.take_merges()
        for keep, gone in pairs:
            mapper.merge(keep, gone)
            if self.strips is not None:
                self.strips.merge(keep, gone)
            g = log.pop(gone, None)
            if g is None:
                continue
            k = log.setdefault(keep, {"frames": [], "keyframes": [], "restarts": 0, "prior": []})
            for key in ("frames", "keyframes"):
                k[key] = sorted(set(k[key]) | set(g[key]))
            k["restarts"] += g["restarts"]
            k["prior"] = sorted(k["prior"] + g["prior"], key=lambda e: e["frame"])
            k.setdefault("merged", []).append(object_name(gone))
        return pairs

    def confirmed(self, iid: int) -> bool:
        """Whether priors may be tried for track ``iid``: always without ``--associate``, else
        once the association has seen it in ``min_frames`` frames."""
        return self.assoc is None or self.assoc.confirmed(iid)

    def just_confirmed(self, iid: int) -> bool:
        """Whether track ``iid`` was confirmed by the frame just labelled (its first try is due
        then, keyframe or not)."""
        if self.assoc is None or not self.assoc.confirmed(iid):
            return False
        tr = self.assoc.tracks[iid]
        seen = sorted(set(tr.frames))
        return len(seen) == self.assoc.cfg.min_frames and seen[-1] == self.assoc.n_frames - 1

    def finish(self, log: dict, association: dict | None, numbers) -> None:
        """After the last frame: the dropped tracks out of ``log``, one line each and the
        counts on stderr, ``association`` (if given) filled with the record
        (:meth:`Associator.summary`, ``numbers``: the frames' file numbers) and, under
        ``_strips``, the strips (taken out before report.json: they are PNGs)."""
        if self.assoc is None:
            return
        for iid in self.assoc.dropped():
            log.pop(iid, None)
        s = self.assoc.summary()
        for t, why in s["dropped"].items():
            said = why if why.startswith("merged") else f"left out: {why}"
            print(f"priorlib-map: note: track {object_name(int(t))} {said}", file=sys.stderr)
        print(
            f"priorlib-map: --associate: {s['masks']} masks in {s['frames']} frames "
            f"({s['masks_too_small']} too small) -> {s['tracks']} tracks, {len(s['kept'])} kept",
            file=sys.stderr,
        )
        if association is not None:
            association.update(self.assoc.summary(frame_numbers=numbers))
            association["_strips"] = self.strips


def strip_files(strips, log: dict, association: dict) -> dict[str, bytes]:
    """``association/obj_<id>.png``: each mapped object's mask strip (:mod:`maskstrip`), named
    in ``association["strips"]`` with the frames it shows; {} without ``--associate``."""
    if strips is None:
        return {}
    files, named = {}, {}
    for iid in sorted(k for k in log if isinstance(k, int)):
        png = strips.png(iid)
        if png is not None:
            rel = f"association/{object_name(iid)}.png"
            files[rel] = png
            named[object_name(iid)] = {"file": rel, "frames": strips.frames(iid)}
    association["strips"] = named
    return files
