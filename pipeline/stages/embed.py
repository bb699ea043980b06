"""Embed stage: OpenCLIP embeddings of every render of an object (paper §3.2, retrieval).

Each view is cut out exactly as an online query is (:func:`online.crop.prepare_batch`: masked
crop on a neutral background, the model's own size and normalisation) and embedded with the
image tower; embeddings are L2-normalised.

Outputs in ``objects/<id>/embed/``:

* ``embeddings.npy`` — (V, D) float32, row v = view v of ``views.h5``; views whose mask has
  fewer than ``crop.min_pixels`` pixels get a zero row (``valid`` false in ``embed.json``);
* ``embed.json`` — model name, pretrained tag, dim, preprocessing, crop settings, ``valid``,
  where the weights came from; or, when embedding was optional and no weights could be had,
  ``{"embeddings": false, "reason": ...}`` and no ``embeddings.npy``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from online.atomic import read_json, write_text
from online.configs import check_bounds
from online.crop import CropConfig, prepare_batch
from online.errors import InputError
from online.progress import progress
from online.shapes import shape_matches
from online.views import read_views
from pipeline.engine.stage import Stage, StageContext
from pipeline.stages.clip_model import NoWeightsError, load_clip

EMBED_META = "embed.json"
"""Name of the stage's metadata file (always written)."""


@dataclass
class EmbedConfig:
    """Settings of the embed stage."""

    clip_model: str = "ViT-bigG-14"
    """OpenCLIP model name (paper: ViT-bigG-14; CPU choices: ViT-B-32, MobileCLIP-S1/S2)."""
    clip_pretrained: str = ""
    """Pretrained tag; empty = the model's default (ViT-bigG-14: laion2b_s39b_b160k)."""
    clip_weights: str | None = None
    """Local checkpoint file; when unset, open_clip's cache, then its download."""
    download: bool = True
    """Let open_clip download missing weights (on a connected machine)."""
    cache_dir: str | None = None
    """open_clip cache folder (default: the Hugging Face hub cache, ``~/.cache/clip``)."""
    optional: bool = False
    """With no weights to be had, write "no embeddings" instead of failing (demo workflows)."""
    crop: CropConfig = field(default_factory=CropConfig)
    """Masked-crop settings (the online query uses the same, read from the library)."""
    batch_size: int = 8
    """Views per encoder batch."""
    device: str = "auto"
    """torch device: ``auto`` (CUDA when present), ``cpu`` or ``cuda``."""

    def __post_init__(self) -> None:
        check_bounds("embed", self, batch_size=(1, 1024))


def _device(name: str) -> str:
    if name != "auto":
        return name
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def read_embed_output(folder: str | Path) -> tuple[np.ndarray | None, dict]:
    """An embed output folder → ``(embeddings (V, D) or None, meta)``."""
    folder = Path(folder)
    meta_path = folder / EMBED_META
    if not meta_path.is_file():
        raise InputError(meta_path, "missing: the embed stage has not run for this object")
    meta = read_json(meta_path, what="embed stage metadata")
    if not meta.get("embeddings", False):
        return None, meta
    path = folder / "embeddings.npy"
    try:
        emb = np.load(path)
    except (OSError, ValueError) as exc:
        raise InputError(path, f"not a readable embeddings file: {exc}") from exc
    if not shape_matches(emb.shape, (len(meta["valid"]), int(meta["dim"]))):
        raise InputError(
            path, f"embeddings are {emb.shape}, meta says ({len(meta['valid'])}, {meta['dim']})"
        )
    return emb, meta


class EmbedStage(Stage):
    """Per object: ``render/views.h5`` → ``embed/embeddings.npy`` (V, D) unit vectors."""

    name = "embed"
    version = 1
    config_cls = EmbedConfig
    upstream = ("render",)
    main_output = "embeddings.npy"

    @classmethod
    def add_cli_args(cls, parser) -> None:
        g = parser.add_argument_group("embed")
        g.add_argument(
            "--clip-model",
            metavar="NAME",
            help="OpenCLIP model (default: the workflow's, else ViT-bigG-14)",
        )
        g.add_argument(
            "--clip-pretrained", metavar="TAG", help="pretrained tag (default: the model's)"
        )
        g.add_argument("--clip-weights", metavar="PATH", help="local OpenCLIP checkpoint file")

    @classmethod
    def cli_overrides(cls, args) -> dict:
        model = getattr(args, "clip_model", None)
        tag = getattr(args, "clip_pretrained", None)
        if model is not None and tag is None:
            tag = ""  # a new model means its own default tag, not the workflow's
        return {
            "clip_model": model,
            "clip_pretrained": tag,
            "clip_weights": getattr(args, "clip_weights", None),
        }

    def run(self, ctx: StageContext) -> dict:

        cfg: EmbedConfig = ctx.config
        views_path = Path(ctx.inputs["render"]) / "views.h5"
        try:
            model = load_clip(
                cfg.clip_model,
                cfg.clip_pretrained,
                cfg.clip_weights,
                download=cfg.download,
                cache_dir=cfg.cache_dir,
                device=_device(cfg.device),
            )
        except NoWeightsError as exc:
            if not cfg.optional:
                raise
            meta = {"embeddings": False, "clip_model": cfg.clip_model, "reason": exc.short}
            write_text(ctx.out_dir / EMBED_META, json.dumps(meta, indent=1))
            return {"embeddings": False, "reason": "no CLIP weights (embedding optional)"}
        emb, valid = embed_views_file(views_path, model, cfg)
        np.save(ctx.out_dir / "embeddings.npy", emb)
        meta = {
            "embeddings": True,
            "clip_model": model.name,
            "clip_pretrained": model.pretrained,
            "dim": model.dim,
            "preprocess": json.loads(model.preprocess.to_json()),
            "crop": asdict(cfg.crop),
            "valid": [bool(v) for v in valid],
            "weights_source": model.source,
            "weights_origin": model.weights_origin,
            "weights_sha256": model.weights_sha256,
        }
        write_text(ctx.out_dir / EMBED_META, json.dumps(meta, indent=1))
        return {
            "embeddings": True,
            "clip_model": model.name,
            "dim": model.dim,
            "views": int(len(valid)),
            "empty_views": int((~valid).sum()),
        }


def embed_views_file(views_path: Path, model, cfg: EmbedConfig) -> tuple[np.ndarray, np.ndarray]:
    """Embed every view of a views file → ``(embeddings (V, D) float32, valid (V,) bool)``."""
    import h5py

    try:
        with h5py.File(views_path, "r") as f:
            n = int(f["color"].shape[0])
    except (OSError, KeyError, ValueError) as exc:
        raise InputError(views_path, f"not a readable views file: {exc}") from exc
    emb = np.zeros((n, model.dim), np.float32)
    valid = np.zeros(n, bool)
    step = max(1, cfg.batch_size)
    for i in progress(
        range(0, n, step),
        desc=f"embed {views_path.parent.parent.name}",
        unit="batch",
        leave=False,
        disable=None,
    ):
        idx = np.arange(i, min(i + step, n))
        v = read_views(views_path, idx)
        x, ok = prepare_batch(v.color, v.mask, cfg.crop, model.preprocess)
        if len(x):
            emb[idx[ok]] = model.embed(x, batch_size=step)
        valid[idx] = ok
    return emb, valid
