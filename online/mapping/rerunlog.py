"""A rerun recording of a mapping run (``priorlib-map ... --rerun OUT.rrd``, ``--rerun-spawn``).

:class:`RerunLog` is the :class:`~online.mapping.runlog.RunObserver` that logs, on the timeline
``frame`` (the sequence's frame numbers, as report.json names them):

* ``world/camera``: the camera, a ``Pinhole`` (K, the image size; OpenCV axes: x right, y down,
  z forward = rerun's ``RDF``) under a ``Transform3D`` of ``T_world_cam``;
* ``world/camera/image/color``, ``.../depth`` (millimetres), ``.../masks`` (the instance ids,
  uint16): the frame as it was mapped (eroded, at the run's resolution); the world is z-up;
* ``world`` (the ``AnnotationContext``): every instance id seen, named ``obj_<id>``
  (``background`` for ignored ids; with an accepted prior, its library object and class);
* ``world/objects/<name>``: each object's box as the mapper holds it (the neural model's
  box, placed by its frame; the TSDF: the bounds of the points fused), every frame;
* ``world/background/points``: the frame's background pixels (ignored ids) in the world,
  every 4th pixel of every 4th row, in their colours;
* ``world/priors/<name>``: each prior try at the frame it was applied, a box labelled with
  every candidate's fitness and accepted / rejected (green / red), ``world/priors/tries``: a
  point per try so far, ``priors/log``: one text line per try;
* ``world/meshes/<name>``: every object's mesh every ``mesh_every`` frames at twice the
  run's voxel (coarse, to stay cheap), and the final meshes as written to ``meshes/``;
* ``stats/frame_seconds``, ``stats/objects``: each frame's ``add_frame`` seconds and objects seen.

The file is written under a temporary name and moved into place at the end (inside the output
folder: with the output, atomically). Each run has its own ``RecordingStream``: runs in one
process never mix. rerun is imported here only (the ``rerun`` extra).
"""

from __future__ import annotations

import os
import sys
import uuid
from dataclasses import replace
from pathlib import Path

import numpy as np

from online.atomic import check_name_length, make_parent, tmp_sibling
from online.errors import InputError, require
from online.ids import BACKGROUND, object_name
from online.mapping.runlog import RunObserver
from online.mapping.tsdf import SCENE
from online.views import to_uint8

__all__ = ["RerunLog", "import_rerun"]

GREEN, RED, GREY = (40, 200, 60), (230, 50, 40), (150, 150, 150)


def import_rerun():
    """The rerun module, or MissingExtraError naming the extra (``priorlib[rerun]``)."""
    return require("rerun", "rerun", "--rerun (a rerun recording of the run)")


def entity_name(iid: int) -> str:
    """A track's name in entity paths: ``obj_0004``, ``background``, ``scene``."""
    return {BACKGROUND: "background", SCENE: "scene"}.get(iid) or object_name(iid)


class RerunLog(RunObserver):
    """Logs run ``cfg`` (a :class:`~online.mapping.config.RunConfig`) to rerun (module
    docstring). Opening checks everything (the package, the path, a display for ``spawn``)
    before any frame is read."""

    def __init__(self, cfg):
        self.done, self.library, self.tmp = False, None, None
        rr = import_rerun()
        self.rr, self.cfg, rc = rr, cfg, cfg.rerun
        self.mesh_every = rc.mesh_every
        self.ignore = set(int(i) for i in cfg.mapper.ignore_ids)
        self.final = None
        if rc.path is not None:
            self.final, self.inside = self._target(Path(rc.path), Path(cfg.out))
        if rc.spawn:
            _check_display()
        self.rec = rr.RecordingStream("priorlib-map", recording_id=str(uuid.uuid4()))
        try:
            if rc.spawn:
                self.rec.spawn(connect=self.tmp is None)
                if self.tmp is not None:
                    self.rec.set_sinks(rr.FileSink(str(self.tmp)), rr.GrpcSink())
            else:
                self.rec.save(str(self.tmp))
        except Exception as exc:  # a viewer that cannot start, a file that cannot be made
            self.close()
            raise InputError(rc.path, f"--rerun: cannot record ({exc})") from exc
        self.names: dict[int, str] = {}  # instance id → label in the annotation context
        self.seen: list[int] = []  # tracks in the order first observed
        self.tries: list[tuple[np.ndarray, str, tuple]] = []
        self.k = 0  # frames logged
        self.n = 0  # the last frame's number

    def _target(self, final: Path, out: Path) -> tuple[Path, bool]:
        """The recording's final path, whether it lies inside the output folder, and its
        temporary file (beside the output folder when inside it)."""
        check_name_length(final)
        if final.is_dir():
            raise InputError(final, "--rerun: is a folder: give a file name (run.rrd)")
        inside = final.resolve().is_relative_to(out.resolve())
        base = out if inside else final
        make_parent(base)
        tmp = tmp_sibling(base)
        self.tmp = tmp.with_name(tmp.name + ".rrd")
        return final, inside

    # --- the observer's calls -----------------------------------------------------------------
    def on_start(self, camera: dict, n_frames: int) -> None:
        rr = self.rr
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.rec.log(
            "run",
            rr.TextDocument(f"priorlib-map, method {self.cfg.method}, {n_frames} frames\n"),
            static=True,
        )

    def on_frame(self, n: int, frame, rep: dict, mapper, seconds: float) -> None:
        rr, rec = self.rr, self.rec
        self.n = n
        rec.set_time("frame", sequence=n)
        depth = np.asarray(frame.depth, np.float32)
        inst = np.asarray(frame.instances)
        K, T = np.asarray(frame.K, np.float64), np.asarray(frame.T_world_cam, np.float64)
        H, W = depth.shape
        rec.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        rec.log(
            "world/camera",
            rr.Pinhole(image_from_camera=K, resolution=[W, H], camera_xyz=rr.ViewCoordinates.RDF),
        )
        rgb = to_uint8(np.asarray(frame.color))
        rec.log("world/camera/image/color", rr.Image(rgb).compress(jpeg_quality=90))
        mm = np.clip(np.round(depth * 1000.0), 0, 65535).astype(np.uint16)
        rec.log("world/camera/image/depth", rr.DepthImage(mm, meter=1000.0))
        rec.log("world/camera/image/masks", rr.SegmentationImage(_uint16(inst)))
        self._name_ids(np.unique(inst).tolist())
        for iid in rep["observed"]:
            if iid not in self.seen:
                self.seen.append(iid)
        for iid in self.seen:
            self._box(f"world/objects/{entity_name(iid)}", iid, mapper, None, entity_name(iid))
        self._background(rgb, depth, inst, K, T)
        rec.log("stats/frame_seconds", rr.Scalars(float(seconds)))
        rec.log("stats/objects", rr.Scalars(float(len(rep["observed"]))))
        self.k += 1
        if self.mesh_every and self.k % self.mesh_every == 0:
            self._meshes(mapper)

    def on_prior_try(self, n: int, iid: int, entry: dict, mapper) -> None:
        rr, rec = self.rr, self.rec
        rec.set_time("frame", sequence=n)
        name = entity_name(iid)
        accepted = bool(entry.get("accepted"))
        text = _try_text(entry)
        colour = GREEN if accepted else RED
        centre = self._box(f"world/priors/{name}", iid, mapper, colour, f"{name}: {text}")
        if centre is not None:
            self.tries.append((centre, f"{name} @{entry.get('frame')}: {text}", colour))
            pts, labels, colours = zip(*self.tries)
            rec.log(
                "world/priors/tries",
                rr.Points3D(np.stack(pts), labels=list(labels), colors=list(colours), radii=0.01),
            )
        rec.log("priors/log", rr.TextLog(f"frame {entry.get('frame')}: {name}: {text}"))
        fit = [
            c.get("fitness") for c in entry.get("candidates", []) if c.get("fitness") is not None
        ]
        if fit:
            rec.log(f"priors/{name}/fitness", rr.Scalars(float(max(fit))))
        if accepted and entry.get("match") is not None and iid in self.names:
            self.names[iid] = f"{name} ← {self._library_name(entry['match'])}"
            self._log_context()

    def on_mesh(self, iid: int, mesh) -> None:
        self.rec.set_time("frame", sequence=self.n)
        self._mesh(iid, mesh)

    def on_end(self, out_tmp: Path) -> None:
        self.rec.flush()
        self.rec.disconnect()
        self.done = True
        if self.tmp is None:
            return
        if self.inside:
            rel = self.final.resolve().relative_to(Path(self.cfg.out).resolve())
            dest, shown = Path(out_tmp) / rel, self.cfg.where / rel
            dest.parent.mkdir(parents=True, exist_ok=True)
        else:
            dest = shown = self.final
        os.replace(self.tmp, dest)
        print(f"{shown}: rerun recording of {self.k} frames (open it: rerun {shown})")

    def close(self) -> None:
        if not self.done and hasattr(self, "rec"):
            self.rec.disconnect()
        if self.tmp is not None and self.tmp.exists():
            self.tmp.unlink()
        if self.library is not None:
            self.library.close()
            self.library = None

    # --- what is logged -----------------------------------------------------------------------
    def _name_ids(self, ids: list[int]) -> None:
        """New instance ids into the annotation context (logged again when it changes)."""
        new = [i for i in ids if i not in self.names and 0 <= i <= 65535]
        for i in new:
            self.names[i] = "background" if i in self.ignore else object_name(i)
        if new:
            self._log_context()

    def _log_context(self) -> None:
        rr = self.rr
        infos = [
            rr.AnnotationInfo(id=i, label=label, color=GREY if i in self.ignore else None)
            for i, label in sorted(self.names.items())
        ]
        self.rec.log("world", rr.AnnotationContext(infos))

    def _box(self, path: str, iid: int, mapper, colour, label: str):
        """Track ``iid``'s box at ``path`` (its frame as a Transform3D); its world centre."""
        rr = self.rr
        try:
            lo, hi, T = mapper.box(iid)
        except KeyError:  # not a track (yet): nothing to draw
            return None
        cls = [iid] if 0 <= iid <= 65535 else None
        colours = [colour] if colour is not None else ([GREY] if cls is None else None)
        self.rec.log(path, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        self.rec.log(
            path,
            rr.Boxes3D(
                centers=[(lo + hi) / 2],
                half_sizes=[(hi - lo) / 2],
                labels=[label],
                class_ids=cls,
                colors=colours,
            ),
        )
        return T[:3, :3] @ ((lo + hi) / 2) + T[:3, 3]

    def _background(self, rgb, depth, inst, K, T) -> None:
        """The frame's background pixels with depth (every 4th row and column) as world points."""
        from online.camera import backproject_depth

        s = (slice(None, None, 4), slice(None, None, 4))
        d = np.where(np.isin(inst[s], list(self.ignore)), depth[s], 0.0)
        if not (d > 0).any():
            return
        Ks = np.asarray(K, np.float64).copy()
        Ks[:2] /= 4.0  # pixel (4u, 4v) of the full image is (u, v) of the strided one
        pts = backproject_depth(d, Ks, T)
        self.rec.log("world/background/points", self.rr.Points3D(pts, colors=rgb[s][d > 0]))

    def _meshes(self, mapper) -> None:
        """Every track's mesh now, at twice the run's voxel (or half its grid)."""
        mc = self.cfg.mesh
        coarse = replace(
            mc,
            voxel=None if mc.voxel is None else mc.voxel * 2,
            grid=None if mc.grid is None else max(8, mc.grid // 2),
            background_voxel=mc.background_voxel * 2,
        )
        for iid in self.seen:
            try:
                mesh = mapper.run_mesh(iid, coarse)
            except (ValueError, KeyError):  # a box too large for the voxel: the final says so
                continue
            self._mesh(iid, mesh)

    def _mesh(self, iid: int, mesh) -> None:
        if mesh is None or not len(mesh.faces):
            return
        rr = self.rr
        colors = None
        if getattr(mesh.visual, "kind", None) == "vertex":
            colors = np.asarray(mesh.visual.vertex_colors)[:, :3]
        self.rec.log(
            f"world/meshes/{entity_name(iid)}",
            rr.Mesh3D(
                vertex_positions=np.asarray(mesh.vertices, np.float32),
                triangle_indices=np.asarray(mesh.faces, np.uint32),
                vertex_normals=np.asarray(mesh.vertex_normals, np.float32),
                vertex_colors=colors,
            ),
        )

    def _library_name(self, oid: str) -> str:
        """``oid (class)`` of the run's library, or ``oid`` when it cannot be read."""
        lib = self.cfg.priors.library
        try:
            if self.library is None and lib is not None:
                from online.library import Library

                self.library = Library(lib)
            return f"{oid} ({self.library.info(oid).class_name})"
        except Exception:  # a name is only a label: never stop a run for it
            return str(oid)


def _try_text(entry: dict) -> str:
    """One try in words: every candidate's fitness and verdict."""
    cands = entry.get("candidates") or []
    if cands:
        return "; ".join(
            f"{c.get('candidate')} fitness {c.get('fitness', float('nan')):.2f} "
            f"{'accepted' if c.get('accepted') else 'rejected'}"
            for c in cands
        )
    if entry.get("oracle"):
        return f"{entry.get('match')} (oracle) {'accepted' if entry.get('accepted') else 'none'}"
    if entry.get("skipped"):
        return f"skipped: {entry['skipped']}"
    if entry.get("dropped"):
        d = entry["dropped"]
        return (
            f"prior dropped: this view explained {d.get('explained', float('nan')):.2f}, "
            f"violated {d.get('violated', float('nan')):.2f}"
        )
    match = entry.get("match")
    return f"no candidate registered{f' (best match {match})' if match else ''}"


def _uint16(ids: np.ndarray) -> np.ndarray:
    """Instance ids as uint16 (ids outside 0..65535 as 0)."""
    ids = np.asarray(ids)
    return np.where((ids >= 0) & (ids <= 65535), ids, 0).astype(np.uint16)


def _check_display() -> None:
    """InputError when no viewer window can open (Linux without DISPLAY / WAYLAND_DISPLAY)."""
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        raise InputError(
            None,
            "--rerun-spawn: no display to open a rerun viewer on (DISPLAY and WAYLAND_DISPLAY "
            "are unset): record with --rerun OUT.rrd and open it where there is one "
            "(rerun OUT.rrd)",
        )
