"""The test scenes of the mapping tests: two real meshes (pymeshlab's bunny and cow) standing
apart, ray cast (Open3D) from a camera circling them at 30° elevation (instance ids 1 + the mesh
index, 0 = nothing), and a floor under them."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from online.camera import intrinsics_from_fov, look_at
from online.raycast import pattern_colors
from online.raycast.meshes import scene_frames

W, H = 160, 120


def _meshes():
    import pymeshlab
    import trimesh

    d = Path(pymeshlab.__file__).parent / "tests" / "sample_meshes"
    out = []
    for name, size, at in (
        ("bunny.obj", 0.15, (0.12, 0.0, 0.0)),
        ("cow.obj", 0.18, (-0.12, 0.02, 0.0)),
    ):
        m = trimesh.load(d / name, process=False, force="mesh")
        v = (m.vertices - m.bounds.mean(0)) / m.extents.max() * size + np.asarray(at)
        out.append(trimesh.Trimesh(v, m.faces, process=False))
    return out


def _sequence(meshes, n_frames: int, radius: float = 0.55, arc: float = 2 * np.pi, cols=None):
    """Frames on an arc of a circle around the origin (:func:`online.raycast.scene_frames`:
    one-sided, mesh k → instance k + 1); colours per vertex (default: :func:`pattern_colors`)."""
    K = intrinsics_from_fov(W, H, 60.0)
    poses = []
    for i in range(n_frames):
        a = arc * i / n_frames
        eye = radius * np.array(
            [np.cos(a) * np.cos(np.pi / 6), np.sin(a) * np.cos(np.pi / 6), np.sin(np.pi / 6)]
        )
        poses.append(look_at(eye, np.zeros(3)))
    return scene_frames(meshes, K, np.stack(poses), W, H, cols)


def _left_third(inst: np.ndarray) -> np.ndarray:
    """Instance ids with object 1 cut to the left third of its pixels (the rest 0)."""
    part = inst.copy()
    ys, xs = np.nonzero(inst == 1)
    cut = xs > np.quantile(xs, 0.33)
    part[ys[cut], xs[cut]] = 0
    return part


def _floor_scene():
    """The two objects standing on a floor quad (instance 3, made background id 0): meshes,
    floor, the floor's height and 10 frames."""

    meshes = _meshes()
    floor, z0 = floor_under(meshes, 0.6)
    cols = [pattern_colors(m.vertices) for m in meshes] + [pattern_colors(floor.vertices)]
    frames = [
        replace(f, instances=np.where(f.instances == 3, 0, f.instances))
        for f in _sequence([*meshes, floor], 10, cols=cols)
    ]
    return meshes, floor, z0, frames


def floor_under(meshes, half: float):
    """A floor quad, 2 · ``half`` metres a side about the origin, at the lowest of the meshes'
    bottoms: (trimesh, its height)."""
    import trimesh

    z0 = min(float(m.bounds[0, 2]) for m in meshes)
    corners = [[-half, -half, z0], [half, -half, z0], [half, half, z0], [-half, half, z0]]
    return trimesh.Trimesh(corners, [[0, 1, 2], [0, 2, 3]], process=False), z0


def _hide(frame, iid: int):
    """The frame with object ``iid`` out of view: its pixels nothing (id 0, no depth)."""
    gone = frame.instances == iid
    return replace(
        frame, depth=np.where(gone, 0.0, frame.depth), instances=np.where(gone, 0, frame.instances)
    )


def four_meshes():
    """The bunny and the cow of :func:`_meshes`, a box and a cylinder, standing apart."""
    import trimesh

    bunny, cow = _meshes()
    box = trimesh.creation.box((0.1, 0.07, 0.08))
    box.apply_translation((0.0, 0.14, 0.0))
    cyl = trimesh.creation.cylinder(radius=0.035, height=0.12, sections=32)
    cyl.apply_translation((0.0, -0.15, 0.0))
    return [bunny, cow, box, cyl]


def segmenter(frames, seed: int, miss=0.1, blobs=0.05):
    """The frames with the masks a per-frame segmenter would give: new random ids in every
    frame, each mask missed with probability ``miss``, eroded or dilated by a pixel (even
    odds), and a 7 px blob with an id of its own on a surface in a share ``blobs`` of frames.
    Also, per frame, each given id → the true id (-1: a blob), to score an association."""
    from dataclasses import replace

    from scipy import ndimage

    rng = np.random.default_rng(seed)
    out, truth = [], []
    for f in frames:
        inst = np.zeros_like(f.instances)
        fake = {}
        for i in np.unique(f.instances):
            if i == 0 or rng.random() < miss:
                continue
            m = f.instances == i
            if rng.random() < 0.5:
                m = ndimage.binary_erosion(m)
            else:
                m = ndimage.binary_dilation(m) & ((inst == 0) & ((f.instances == 0) | m))
            new = int(rng.integers(1, 60000))
            while new in fake:
                new = int(rng.integers(1, 60000))
            inst[m & (inst == 0)] = new
            fake[new] = int(i)
        if rng.random() < blobs:  # a blob on a surface: a disc of 7 px, a fresh id
            ys, xs = np.nonzero(f.depth > 0)
            k = rng.integers(len(ys))
            yy, xx = np.mgrid[: inst.shape[0], : inst.shape[1]]
            disc = (yy - ys[k]) ** 2 + (xx - xs[k]) ** 2 <= 49
            new = 60001 + len(out)
            inst[disc & (f.depth > 0)] = new
            fake[new] = -1
        out.append(replace(f, instances=inst))
        truth.append(fake)
    return out, truth


def on_floor_scene(radius: float = 0.55, n: int = 40):
    """:func:`four_meshes` above a floor quad (rendered as id 5, made 0), ``n`` frames on a
    circle of ``radius``: (meshes, frames)."""

    from online.raycast import pattern_colors

    meshes = four_meshes()
    floor, _ = floor_under(meshes, 0.8)
    cols = [pattern_colors(m.vertices) for m in [*meshes, floor]]
    frames = [
        replace(f, instances=np.where(f.instances == 5, 0, f.instances))
        for f in _sequence([*meshes, floor], n, radius=radius, cols=cols)
    ]
    return meshes, frames


def fuse_tsdf(frames, voxel: float = 0.005):
    """An object-level TSDF (:class:`online.mapping.tsdf.ObjectTSDF`) of ``frames``."""
    from online.mapping.tsdf import ObjectTSDF, TSDFConfig

    tsdf = ObjectTSDF(TSDFConfig(voxel=voxel))
    for f in frames:
        tsdf.add_frame(f)
    return tsdf


def only_tracks(frame, kept):
    """The frame with every id but ``kept`` made 0 (what a map of the kept tracks sees)."""
    return replace(frame, instances=np.where(np.isin(frame.instances, kept), frame.instances, 0))


def merged(relabelled, aliases: dict[int, int]):
    """The associated frames with each folded track's id replaced by the track it was folded
    into (:meth:`Associator.aliases`): what a run's merges give a TSDF map
    (tests/online/mapping/test_merge.py shows the two volumes equal)."""
    out = []
    for f in relabelled:
        inst = f.instances.copy()
        for gone, keep in aliases.items():
            inst[f.instances == gone] = keep
        out.append(replace(f, instances=inst))
    return out


def track_votes(frames, relabelled, kept) -> dict[int, dict[int, int]]:
    """Per kept track, the pixels it took of each true id (``frames``: the ground truth;
    ``relabelled``: the same frames with track ids) — its owner is the majority."""
    votes: dict[int, dict[int, int]] = {}
    for f, r in zip(frames, relabelled):
        for t in kept:
            ids, n = np.unique(f.instances[r.instances == t], return_counts=True)
            for i, c in zip(ids, n):
                votes.setdefault(t, {}).setdefault(int(i), 0)
                votes[t][int(i)] += int(c)
    return votes
