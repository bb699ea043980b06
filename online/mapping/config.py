"""The settings of one mapping run: :class:`MapperConfig` (the neural mapper, nested: keyframes,
background, pausing, learning-rate decay, the model and its fit; a group's switch is
``enabled``, not ``on``, which YAML 1.1 reads as ``true``) and :class:`RunConfig` (what
``priorlib-map`` reads, meshes and writes). Every config checks itself in ``__post_init__``
(a ValueError naming the field), every field is documented; :mod:`online.mapping.mapper`'s
docstring gives the rules they set.

From YAML (``--config``): :func:`load_config` — strict keys, ``extends: OTHER.yaml`` (a path
relative to the file) for a profile that says only what differs, and the flat keys of earlier
releases (``keyframe_every``, ``pause_steps``, ``background_kind`` ...) read as their nested
places. From the command line: dotted overrides, ``--set pause.steps=100``
(:func:`apply_overrides`), on top of the file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from online.model.background_mlp import VmapBackgroundConfig
from online.model.config import FitConfig, ModelConfig
from online.model.optim import LrDecay
from online.sequences.recording import RecordingOptions

__all__ = [
    "BackgroundConfig",
    "KeyframeConfig",
    "MapperConfig",
    "MeshConfig",
    "PauseConfig",
    "PriorsConfig",
    "RerunConfig",
    "RunConfig",
]


def _at_least(owner: str, **values) -> None:
    """ValueError unless each value (name → (value, minimum)) is a number ≥ its minimum."""
    for name, (v, lo) in values.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= lo:
            raise ValueError(f"{owner}{name} must be >= {lo:g}, got {v!r}")


@dataclass
class KeyframeConfig:
    """Which observations are kept as an object's keyframes and how many each step draws."""

    every: int = 25
    """Every n-th frame is a keyframe for the objects it shows (vMAP: 25)."""
    count: Literal["frame", "object"] = "frame"
    """What ``every`` counts. ``frame``: frame f of the stream is a keyframe for the
    objects it shows when f % n = 0 (and an object's first observation is one). ``object``
    (vMAP): an object's k-th observation (k = 0, 1, ...) is a keyframe when k % n = 0, so an
    object seen in frames 7, 9, 40, ... keyframes its 1st, 26th, 51st ... view."""
    max: int = 20
    """Keyframes kept per object (vMAP: 20)."""
    prune: Literal["oldest", "random"] = "oldest"
    """Which keyframe goes when more than ``max`` are kept. ``oldest``: the oldest
    but the first; ``random`` (vMAP): one drawn uniformly among all but the two newest (the
    first too), with the track's seeded generator."""
    per_step: int = 6
    """Views each object draws its rays from per step: the current one + random keyframes."""

    def __post_init__(self) -> None:
        _at_least("keyframes.", every=(self.every, 1), max=(self.max, 1))
        _at_least("keyframes.", per_step=(self.per_step, 1))


@dataclass
class BackgroundConfig:
    """The background: the pixels of ``MapperConfig.ignore_ids``, mapped by one more track."""

    enabled: bool = False
    """Map the background (``priorlib-map --background``), a track of id ``BACKGROUND``."""
    kind: Literal["hashgrid", "vmap_mlp"] = "hashgrid"
    """Its model. ``hashgrid``: ``model``, fitted like an object (its rays, sampling, losses,
    ``steps_per_frame``); object pixels are neither surface nor empty space for it.
    ``vmap_mlp`` (vMAP's, the paper's): o(p) = sigmoid(10 · MLP(γ(p / s))) with γ vMAP's sines
    of 21 axes at 2^0 … 2^5 (:mod:`online.model.background_mlp`), vMAP's rays, bins and loss,
    ``mlp.iters_per_frame`` AdamW iterations per frame; object pixels are empty for it up to
    their depth + 5 cm (vMAP's other pixels)."""
    box: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    """(min xyz, max xyz) world box of the background model (vMAP: a bound per scene); pixels
    beyond it are not used by the hash-grid background (vMAP's uses every pixel and is meshed
    in this box). None: from its first observation, restarted when outgrown (vMAP's: the
    bounds of every background point seen)."""
    keyframe_every: int = 50
    """Keyframe interval of the background (vMAP: 50)."""
    model: ModelConfig = field(default_factory=lambda: ModelConfig(log2_table_size=16, hidden=64))
    """Its architecture with ``kind: hashgrid``: the object model with 2^16 entries per level
    (a room)."""
    mlp: VmapBackgroundConfig = field(default_factory=VmapBackgroundConfig)
    """vMAP's background model and fit (``kind: vmap_mlp``; vMAP's Replica values, ScanNet:
    ``scale`` 10)."""

    def __post_init__(self) -> None:
        _at_least("background.", keyframe_every=(self.keyframe_every, 1))
        if self.box is not None:
            lo, hi = (tuple(float(v) for v in b) for b in self.box)
            if not (
                len(lo) == len(hi) == 3
                and all(map(math.isfinite, lo + hi))
                and all(a < b for a, b in zip(lo, hi))
            ):
                raise ValueError(
                    f"background.box: need X0 Y0 Z0 < X1 Y1 Z1, finite, got {list(self.box)}"
                )


@dataclass
class PauseConfig:
    """Pausing objects out of view (:mod:`online.mapping.pausing`; the paper's future work)."""

    enabled: bool = True
    """Pause objects not observed in the current frame once they have had ``steps`` steps on
    their current keyframe set and ``min_steps`` in all; they resume when observed again. On:
    at B = 0, S = 400 with the default ``lr_decay``, ``benchmarks/mapper_scale.py`` measured
    the whole objects' accuracy and completion within 0.05 cm of a run without pausing on a
    2000-frame walk past 44 objects at 4.4× and 4.2× fewer CPU seconds (two mapper seeds;
    docs/mapper.md). The paper steps every object every frame (its profiles set it off)."""
    steps: int = 0
    """B of the criterion: an unobserved object pauses once n ≥ B (and s ≥ S), n = steps taken
    since its keyframe set last changed (a keyframe, a box restart, a prior; steps in view
    count). 0 (default): as soon as it is not observed, once s ≥ S — with ``lr_decay`` an
    object has settled by then (B = 50 / 100 measured: no better, 3.9× / 3.5×)."""
    min_steps: int = 400
    """S of the criterion: an unobserved object pauses only once it has taken at least S steps
    in all — one that leaves view soon after it was first seen keeps going until it has
    (measured at constant learning rates: B = 100 alone cost 0.10 / 0.16 cm on the 600-frame
    walk, whose objects leave view after ~100 steps; with S = 400, 0.05 / 0.04 cm). 0: the
    budget alone."""
    window: int = 15
    """N of the optional plateau test: mean loss L₁ of the last N unobserved steps against
    the mean L₀ of the N before."""
    tol: float = 0.0
    """Also pause when L₀ − L₁ < ``tol`` · L₀ (after at least 2 N unobserved steps); 0
    (default): the budget alone (the loss is too noisy at few rays, :mod:`online.mapping.pausing`)."""

    def __post_init__(self) -> None:
        _at_least("pause.", window=(self.window, 1), tol=(self.tol, 0))
        _at_least("pause.", steps=(self.steps, 0), min_steps=(self.min_steps, 0))


@dataclass
class MapperConfig:
    """Online mapping settings (defaults: the paper's / vMAP's, but pausing and the
    learning-rate decay: docs/reproduce.md)."""

    keyframes: KeyframeConfig = field(default_factory=KeyframeConfig)
    """Keyframe rules (vMAP's)."""
    steps_per_frame: int = 3
    """Optimisation steps per frame, all objects at once (paper: 3)."""
    batch: int = 0
    """Objects per stacked step; 0 = auto: all of them on a GPU, one at a time on the CPU
    (measured there: stacking gains nothing, ``benchmarks/mapper.py``). Results do not depend
    on it (each object has its own samplers and optimiser state)."""
    min_pixels: int = 100
    """Pixels with depth an instance needs in a frame to count as observed (paper: 100)."""
    box_growth: float = 1.5
    """A new track's model box: the observed box (with margin) scaled by this about its centre."""
    regrow_fraction: float = 0.05
    """Give a track a larger box when more than this fraction of points is outside."""
    prior_keeps_real: bool = True
    """A prior's synthesized pixels whose rays would carve free space through a surface the
    object's keyframes saw are left out (:func:`online.mapping.rays.keep_real_surfaces`); False:
    every synthesized pixel, as the paper."""
    transfer_steps: int = 100
    """Steps distilling the old model into the new box's (:mod:`online.model.transfer`) when a
    box grows, at most as many as the old model has taken (a model k steps old holds what k
    steps put in: a box outgrown in its first frames costs a few steps, not this many);
    0 restarts from scratch."""
    ignore_ids: tuple[int, ...] = (0,)
    """Instance ids that are not objects (no label, background)."""
    background: BackgroundConfig = field(default_factory=BackgroundConfig)
    """The background track (off by default)."""
    pause: PauseConfig = field(default_factory=PauseConfig)
    """Pausing objects out of view."""
    lr_decay: LrDecay = field(default_factory=lambda: LrDecay(3.0, 0.5, 800, 400))
    """The objects' learning rates (``fit.lr_grid``, ``fit.lr_mlp``) times f(s) of each
    object's own optimiser step s (:class:`online.model.optim.LrDecay`: ``start`` up to step
    ``hold``, then log-linear to ``end`` at step ``hold + steps``; s restarts with a new box).
    Not the background's, nor that of an object started from a prior (already trained: the
    paper's constant rates). Default: 3× up to step 400, 0.5× from step 1200 — an object
    settles in fewer steps and then stops drifting, so pausing it loses less
    (``benchmarks/pause_convergence.py``, ``benchmarks/mapper_scale.py``; docs/mapper.md). The
    paper's rates are constant (its profiles: start 1, end 1)."""
    seed: int = 0
    """Seed of the models' initialisation and of the ray sampling."""
    fill_cavities: bool = True
    """Fill enclosed empty space of an object's occupancy before marching cubes
    (:mod:`online.model.extract`; the background never). The paper disables all mesh
    post-processing (its profile ``workflows/paper-map.yaml`` sets false)."""
    close_at_box: bool = True
    """Pad the marching-cubes grid with one empty layer, so a surface the object's box cuts
    is capped at the box. False leaves it open (the paper's "no mesh post-processing")."""
    unseen_inside: bool = False
    """Mesh an object over its own box (observed points + 10 %); space none of its views saw
    empty is inside where they saw it behind the object more than behind anything else, else
    empty (a hash grid is never fitted there: :mod:`online.mapping.unseen`). Paper profile."""
    model: ModelConfig = field(default_factory=ModelConfig)
    """The object model (the library's)."""
    fit: FitConfig = field(default_factory=lambda: FitConfig(holdout_views=0))
    """Rays per step, sampling, losses, learning rates, backend, device (the library fit's)."""

    def __post_init__(self) -> None:
        _at_least(
            "",
            steps_per_frame=(self.steps_per_frame, 0),
            transfer_steps=(self.transfer_steps, 0),
            batch=(self.batch, 0),
            min_pixels=(self.min_pixels, 1),
            box_growth=(self.box_growth, 1),
            regrow_fraction=(self.regrow_fraction, 0),
        )


@dataclass
class MeshConfig:
    """How a run's meshes are extracted and written."""

    voxel: float | None = None
    """Marching-cubes voxel in metres (None: 0.005, the TSDF scene volume 0.01)."""
    grid: int | None = None
    """Points per axis over the object's own box + 10 % instead (RO-MAP: 64)."""
    max_side: int | None = None
    """At most this many points per axis at ``voxel`` (the vMAP protocol: 256)."""
    background_voxel: float = 0.02
    """The background mesh's voxel in metres."""
    format: Literal["ply", "glb"] = "ply"
    """Mesh file format (GLB: Y-up, as glTF)."""

    def __post_init__(self) -> None:
        if self.voxel is not None and self.grid is not None:
            raise ValueError("mesh: voxel and grid exclude each other")
        if self.voxel is not None:
            _at_least("--", voxel=(self.voxel, 1e-6))
        if self.grid is not None:
            _at_least("--", grid=(self.grid, 2))
        if self.max_side is not None:
            _at_least("--", **{"max-side": (self.max_side, 2)})
        _at_least("--", **{"background-voxel": (self.background_voxel, 1e-6)})


@dataclass
class PriorsConfig:
    """Where priors come from (``--library``) and how they are found."""

    library: Path | None = None
    """The prior library (.h5); None: every object from scratch."""
    encoder: Path | None = None
    """ONNX CLIP image encoder (``--retrieval clip``)."""
    retrieval: Literal["auto", "clip", "geometry"] | None = None
    """clip, geometry, or auto (None: clip when an encoder is given and the library has
    embeddings, else geometry)."""
    tries: int = 3
    """Keyframes tried per object."""
    asynchronous: bool = False
    """Retrieve and register in a worker thread while mapping goes on."""
    oracle: bool = False
    """Ground-truth retrieval and registration (the paper's tables)."""

    def __post_init__(self) -> None:
        _at_least("--", **{"prior-tries": (self.tries, 0)})
        if self.oracle and self.library is None:
            raise ValueError("--oracle-priors needs --library")
        if self.asynchronous and (self.library is None or self.oracle):
            raise ValueError("--async-priors goes with --library (without --oracle-priors)")
        from online.errors import InputError  # names the file the problem is about

        if self.library is None and (self.encoder is not None or self.retrieval is not None):
            raise InputError(self.encoder, "--encoder and --retrieval go with --library")
        if self.oracle and self.retrieval is not None:
            raise ValueError("--oracle-priors is ground-truth retrieval: no --retrieval")
        if self.retrieval == "clip" and self.encoder is None:
            raise InputError(
                self.library, "--retrieval clip needs --encoder (priorlib export-clip)"
            )
        if self.retrieval == "geometry" and self.encoder is not None:
            raise InputError(self.encoder, "--retrieval geometry uses no --encoder")


@dataclass
class RerunConfig:
    """A rerun recording of the run (``--rerun``, ``--rerun-spawn``; :mod:`online.mapping.runlog`):
    per frame the images, masks, camera, boxes, prior tries and background points, and meshes."""

    path: Path | None = None
    """The ``.rrd`` file to write (None: none). Inside the output folder it is written with the
    output, atomically; elsewhere it replaces the file at the end of the run."""
    spawn: bool = False
    """Also stream to a rerun viewer started for it (needs a display)."""
    mesh_every: int = 10
    """Log every object's mesh every this many frames, at twice the run's voxel (0: only the
    final meshes, which are always logged)."""

    def __post_init__(self) -> None:
        _at_least("--rerun-", **{"mesh-every": (self.mesh_every, 0)})
        if self.path is not None and Path(self.path).suffix != ".rrd":
            raise ValueError(f"--rerun: {self.path}: the recording's name must end in .rrd")

    @property
    def enabled(self) -> bool:
        """Whether anything is recorded."""
        return self.path is not None or self.spawn


@dataclass
class RunConfig:
    """One ``priorlib-map`` run, built once by :mod:`online.mapping.cli` (or by code): what is
    read, how it is mapped, meshed and written. :func:`online.mapping.run.map_run` takes it."""

    sequence: Path
    """The sequence folder."""
    out: Path
    """The output folder (written atomically)."""
    method: Literal["neural", "tsdf", "tsdf-scene"] = "neural"
    """neural: the object models; tsdf: object-level TSDF fusion; tsdf-scene: one volume."""
    mapper: object = None
    """The method's settings: a :class:`MapperConfig` (neural) or an
    :class:`online.mapping.tsdf.TSDFConfig` (None: the method's defaults)."""
    config_path: Path | None = None
    """The YAML the settings came from (named in messages), if any."""
    layout: str = "auto"
    """Sequence layout (:func:`online.sequences.open_sequence`)."""
    K: object = None
    """(3, 3) intrinsics overriding the sequence's own, or None."""
    frames: int = 0
    """Use the first N frames (0: all)."""
    stride: int = 1
    """Use every k-th frame."""
    erode: int = 0
    """Drop object depths within this many pixels of another id (0: off)."""
    mesh: MeshConfig = field(default_factory=MeshConfig)
    """Mesh extraction and format."""
    priors: PriorsConfig = field(default_factory=PriorsConfig)
    """Prior library and retrieval."""
    seeds: int = 1
    """Map N times with seeds s, s + 1, ... into ``out/seed_<k>/``."""
    save_models: bool = False
    """Also write each object's model into ``out/models/``."""
    quiet: bool = False
    """No progress bar."""
    command: list[str] = field(default_factory=lambda: ["priorlib-map"])
    """The command line that made it (recorded in report.json)."""
    shown: Path | None = None
    """The output's path as messages name it (a seed run's final place), None: ``out``."""
    seed: int | None = None
    """The seed of this run of ``seeds`` (recorded in report.json), None: a single run."""
    recording: RecordingOptions = field(default_factory=RecordingOptions)
    """How a recording is read (``--masks``, ``--max-dt``, ``--depth-scale``, the topics) and
    ``--poses`` (a trajectory replacing the sequence's own poses)."""
    associate: object = None
    """An :class:`online.mapping.associate.AssociateConfig`: the masks are a segmenter's,
    numbered anew per frame, and get persistent ids before mapping (``--associate``); None:
    the masks' ids are the objects' over the whole run."""
    segment: object = None
    """An :class:`online.mapping.segment.SegmentConfig`: the frames' masks are made from depth
    (``--segment geometric``; needs ``associate``), None: the sequence's masks."""
    rerun: RerunConfig = field(default_factory=RerunConfig)
    """A rerun recording of the run (off by default)."""

    def __post_init__(self) -> None:
        from dataclasses import replace

        from online.mapping.tsdf import TSDFConfig

        _at_least("--", erode=(self.erode, 0), stride=(self.stride, 1), frames=(self.frames, 0))
        _at_least("--", seeds=(self.seeds, 1))
        if self.segment is not None and self.associate is None:
            raise ValueError("--segment makes per-frame masks: it needs --associate")
        if self.save_models and self.method != "neural":
            raise ValueError("--save-models saves the neural object models (--method neural)")
        if self.mesh.voxel is None and self.mesh.grid is None:
            voxel = 0.01 if self.method == "tsdf-scene" else 0.005
            self.mesh = replace(self.mesh, voxel=voxel)
        if self.mapper is None:
            self.mapper = MapperConfig() if self.method == "neural" else TSDFConfig()
        if self.method != "neural":
            for flag, v in (
                ("--grid", self.mesh.grid),
                ("--max-side", self.mesh.max_side),
                ("--library", self.priors.library),
            ):
                if v is not None:
                    raise ValueError(f"{flag} is for --method neural, not {self.method}")
            if self.method == "tsdf-scene" and self.mapper.background:
                raise ValueError("--background: the tsdf-scene volume holds the background already")
            # a TSDF's resolution is its meshes'
            self.mapper = replace(
                self.mapper, voxel=self.mesh.voxel, background_voxel=self.mesh.background_voxel
            )

    @property
    def where(self) -> Path:
        """The output as messages name it."""
        return self.shown or self.out


LEGACY_KEYS = {
    "keyframe_every": "keyframes.every",
    "keyframe_count": "keyframes.count",
    "max_keyframes": "keyframes.max",
    "keyframe_prune": "keyframes.prune",
    "keyframes_per_step": "keyframes.per_step",
    "background_box": "background.box",
    "background_keyframe_every": "background.keyframe_every",
    "background_model": "background.model",
    "background_kind": "background.kind",
    "background_mlp": "background.mlp",
    "pause_steps": "pause.steps",
    "pause_min_steps": "pause.min_steps",
    "pause_window": "pause.window",
    "pause_tol": "pause.tol",
}
"""The flat keys of earlier releases' ``config.yaml`` and their nested places (``background:
true`` and ``pause: false`` were flags too: :func:`nest_legacy`)."""


def nest_legacy(data: dict) -> dict:
    """A mapper config dict with earlier releases' flat keys moved to their nested places."""
    data = dict(data)
    for flag, key in (("background", "background.enabled"), ("pause", "pause.enabled")):
        if isinstance(data.get(flag), bool):
            set_dotted(data, key, data.pop(flag))
    for old, key in LEGACY_KEYS.items():
        if old in data:
            set_dotted(data, key, data.pop(old))
    return data


def set_dotted(data: dict, key: str, value) -> None:
    """``data[a][b][c] = value`` for ``key`` "a.b.c", making the mappings on the way."""
    *path, last = key.split(".")
    d = data
    for p in path:
        nxt = d.get(p)
        if not isinstance(nxt, dict):
            nxt = d[p] = {} if nxt is None else _not_a_mapping(key, p, nxt)
        d = nxt
    d[last] = value


def _not_a_mapping(key: str, part: str, value):
    raise ValueError(f"{key}: {part} is {value!r}, not a group of settings")


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """``KEY=VALUE`` strings (``pause.steps=100``, ``fit.rays=2048``, ``background.box=[[0, 0,
    0], [1, 1, 1]]``; the value read as YAML) set into a config dict."""
    from online.configs import load_yaml_text

    data = dict(data)
    for item in overrides:
        key, eq, text = item.partition("=")
        if not eq or not key.strip() or any(not p for p in key.strip().split(".")):
            raise ValueError(f"--set {item!r}: expected KEY=VALUE, e.g. pause.steps=100")
        set_dotted(data, key.strip(), load_yaml_text(text, f"--set {key}"))
    return data


def read_profile(path: Path, seen: tuple[Path, ...] = ()) -> dict:
    """A config file's settings as a dict: its ``extends`` (a path relative to it) read first,
    its own keys merged over them (mappings key by key). A mapper config's earlier flat keys:
    :func:`nest_legacy` (:func:`load_config` applies it)."""
    from online.configs import load_yaml_text

    path = Path(path)
    if path.resolve() in seen:
        raise ValueError(f"extends loops back to {path}")
    data = load_yaml_text(path.read_text(), str(path))
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ValueError(f"expected a mapping of settings, got {type(data).__name__}")
    base = data.pop("extends", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise ValueError(f"extends must be a file name, got {base!r}")
    return _merge(read_profile(path.parent / base, (*seen, path.resolve())), data)


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def load_config(path: Path, cls: type | None = None):
    """A config (default :class:`MapperConfig`) from a YAML profile (its ``extends``, earlier
    releases' flat keys); ValueError naming the key or value that is wrong."""
    from online.configs import from_dict

    cls = cls or MapperConfig
    data = read_profile(path)
    return from_dict(cls, nest_legacy(data) if cls is MapperConfig else data)
