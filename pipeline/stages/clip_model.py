"""OpenCLIP image encoders for the embed stage and the ONNX export.

Where the weights come from, in this order:

1. ``--clip-weights PATH``: a local checkpoint file (``open_clip_model.safetensors`` or ``.bin``);
2. open_clip's cache (the Hugging Face hub cache, or ``~/.cache/clip`` for URL weights),
   looked up without touching the network;
3. open_clip's own download, on a connected machine (unless ``download=False`` or
   ``HF_HUB_OFFLINE=1``).

With none of them, :class:`NoWeightsError` (an :class:`InputError`, exit 2) says how to get
weights. Random weights are never used, except by the test model ``"test-tiny"``
(:func:`build_test_model`), which is refused unless running under pytest or with
``PRIORLIB_ALLOW_TEST_MODEL=1`` in the environment (set it before starting Dask workers).
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from online.crop import Preprocess
from online.errors import InputError, require
from online.shapes import check_shape
from pipeline.engine.dag import file_digest

TEST_MODEL = "test-tiny"
"""Model name of the small randomly initialised test encoder."""
ALLOW_TEST_ENV = "PRIORLIB_ALLOW_TEST_MODEL"
"""Environment variable that allows :data:`TEST_MODEL` outside pytest (``1``)."""
DEFAULT_MODEL = "ViT-bigG-14"
"""The paper's model."""
DEFAULT_TAGS = {
    "ViT-bigG-14": "laion2b_s39b_b160k",
    "ViT-B-32": "laion2b_s34b_b79k",
    "ViT-B-16": "laion2b_s34b_b88k",
    "ViT-L-14": "laion2b_s32b_b82k",
    "MobileCLIP-S1": "datacompdr",
    "MobileCLIP-S2": "datacompdr",
}
"""Pretrained tag used when none is given (otherwise open_clip's first listed tag)."""


class NoWeightsError(InputError):
    """No weights for the requested OpenCLIP model could be found or downloaded; ``short``:
    which weights are missing, in a few words (what an optional embed stage records)."""

    def __init__(self, path, problem: str, short: str = ""):
        super().__init__(path, problem)
        self.short = short or problem


def test_model_allowed() -> bool:
    """True under pytest or with ``PRIORLIB_ALLOW_TEST_MODEL=1``."""
    return "pytest" in sys.modules or os.environ.get(ALLOW_TEST_ENV) == "1"


@dataclass
class ClipImageModel:
    """A CLIP image tower ready to embed encoder inputs (see :mod:`online.crop`)."""

    module: Any
    """torch module: (B, 3, S, S) float32 → (B, D) L2-normalised."""
    name: str
    """open_clip model name (or ``test-tiny``)."""
    pretrained: str
    """Pretrained tag (``random`` for the test model)."""
    dim: int
    """Embedding dimension D."""
    preprocess: Preprocess
    """The model's own input preprocessing."""
    source: str
    """Where the weights came from: a path, ``cache:PATH``, ``download:PATH`` or ``random``."""
    device: str = "cpu"
    """torch device the module lives on."""
    weights_sha256: str = ""
    """SHA-256 of the checkpoint file the weights were loaded from ("" for the test model)."""

    @property
    def weights_origin(self) -> str:
        """``file`` (``--clip-weights``), ``cache`` (open_clip's cache), ``download`` or
        ``random`` (the test model)."""
        if self.source == "random":
            return "random"
        for k in ("cache", "download"):
            if self.source.startswith(k):
                return k
        return "file"

    def embed(self, inputs: np.ndarray, batch_size: int = 8) -> np.ndarray:
        """(B, 3, S, S) float32 → (B, D) float32 unit embeddings."""
        import torch

        s = self.preprocess.size
        check_shape(inputs, ("B", 3, s, s), "inputs")
        out = []
        with torch.inference_mode():
            for i in range(0, len(inputs), batch_size):
                x = torch.from_numpy(np.ascontiguousarray(inputs[i : i + batch_size])).to(
                    self.device
                )
                out.append(self.module(x).float().cpu().numpy())
        if not out:
            return np.zeros((0, self.dim), np.float32)
        return np.concatenate(out).astype(np.float32)


def _image_tower(model):
    """Wrap ``model.encode_image(x, normalize=True)`` as a module; drop the text tower."""
    import torch

    for attr in ("transformer", "token_embedding", "ln_final", "text", "text_projection"):
        if hasattr(model, attr):
            try:
                setattr(model, attr, None)
            except (TypeError, AttributeError):  # pragma: no cover - unusual model classes
                pass

    class ImageTower(torch.nn.Module):
        def __init__(self, clip):
            super().__init__()
            self.clip = clip

        def forward(self, image):
            return self.clip.encode_image(image, normalize=True)

    return ImageTower(model).eval()


def build_test_model(seed: int = 0, image_size: int = 64, dim: int = 32) -> ClipImageModel:
    """A small randomly initialised OpenCLIP ViT (≈150k parameters), built in code, for tests.

    Refused unless :func:`test_model_allowed`: random weights must never embed a real library.
    """
    if not test_model_allowed():
        raise InputError(
            None,
            f"clip model {TEST_MODEL!r} has random weights and is for tests only "
            f"(set {ALLOW_TEST_ENV}=1 to allow it anyway)",
        )
    import torch
    from open_clip.model import CLIP

    state = torch.random.get_rng_state()
    torch.manual_seed(seed)
    try:
        model = CLIP(
            embed_dim=dim,
            vision_cfg=dict(
                image_size=image_size, patch_size=16, width=64, layers=2, head_width=32
            ),
            text_cfg=dict(context_length=8, vocab_size=64, width=32, heads=2, layers=1),
        )
    finally:
        torch.random.set_rng_state(state)
    pre = Preprocess(size=image_size, interpolation="bicubic")
    return ClipImageModel(_image_tower(model), TEST_MODEL, "random", dim, pre, "random")


def default_pretrained(name: str, required: bool = True) -> str:
    """The pretrained tag used for ``name`` when none is given ("" if none and not required)."""
    if name in DEFAULT_TAGS:
        return DEFAULT_TAGS[name]
    import open_clip

    tags = open_clip.list_pretrained_tags_by_model(name)
    if not tags:
        if not required:
            return ""
        raise InputError(
            None,
            f"open_clip lists no pretrained weights for model {name!r}: pass a checkpoint "
            "with --clip-weights PATH",
        )
    return tags[0]


def _missing(name: str, tag: str) -> str:
    """The short "no weights" reason an optional embed stage records."""
    return f"no weights for OpenCLIP {name}/{tag}"


def _how_to(name: str, tag: str, cfg: dict | None) -> str:
    where = ""
    if cfg and cfg.get("hf_hub"):
        where = f" (https://huggingface.co/{cfg['hf_hub'].rstrip('/')})"
    elif cfg and cfg.get("url"):
        where = f" ({cfg['url']})"
    smaller = SMALL_MODEL if name != SMALL_MODEL else ""  # never the model already in use
    return (
        f"{_missing(name, tag)}: pass a local checkpoint with --clip-weights PATH "
        f"(open_clip_model.safetensors{where}), or fill open_clip's cache on a connected machine "
        f"(python -c \"import open_clip; open_clip.create_model('{name}', pretrained='{tag}')\")"
        + (f", or pick a smaller model with --clip-model {smaller}" if smaller else "")
        + "; a workflow may set embed.optional: true to build a library without embeddings"
    )


SMALL_MODEL = "ViT-B-32"
"""The smaller OpenCLIP model a "no weights" hint suggests (unless it is the one in use)."""


def find_cached(name: str, tag: str, cache_dir: str | None = None) -> str | None:
    """Path of the cached checkpoint of ``name``/``tag``, or None; never downloads."""
    from open_clip.pretrained import get_pretrained_cfg

    cfg = get_pretrained_cfg(name, tag)
    if not cfg:
        return None
    hub = cfg.get("hf_hub", "")
    if hub:
        try:
            from huggingface_hub import try_to_load_from_cache
        except ImportError:  # pragma: no cover
            try_to_load_from_cache = None
        if try_to_load_from_cache is not None:
            repo, fname = os.path.split(hub)
            names = (
                [fname] if fname else ["open_clip_model.safetensors", "open_clip_pytorch_model.bin"]
            )
            if fname.endswith((".bin", ".pth")):
                names.insert(0, fname[:-4] + ".safetensors")
            for f in names:
                p = try_to_load_from_cache(repo.rstrip("/"), f, cache_dir=cache_dir)
                if isinstance(p, str) and os.path.isfile(p):
                    return p
    url = cfg.get("url", "")
    if url:
        p = Path(cache_dir or os.path.expanduser("~/.cache/clip")) / os.path.basename(url)
        if p.is_file():
            return str(p)
    return None


_CACHE: dict[tuple, ClipImageModel] = {}


def load_clip(
    name: str = DEFAULT_MODEL,
    pretrained: str = "",
    weights: str | None = None,
    download: bool = True,
    cache_dir: str | None = None,
    device: str = "cpu",
) -> ClipImageModel:
    """The image tower of OpenCLIP ``name`` with real weights (kept in memory for reuse).

    Raises:
        NoWeightsError: no local file, nothing cached, and no download possible.
        InputError: ``weights`` is not a file, or the model name is unknown.
    """
    key = (name, pretrained, weights, bool(download), cache_dir, device)
    if key in _CACHE:
        return _CACHE[key]
    if name == TEST_MODEL:
        model = build_test_model()
    else:
        model = _load_open_clip(name, pretrained, weights, download, cache_dir, device)
    _CACHE.clear()  # keep one model resident (ViT-bigG-14 is ~10 GB)
    _CACHE[key] = model
    return model


def _load_open_clip(name, pretrained, weights, download, cache_dir, device) -> ClipImageModel:
    open_clip = require("open_clip", "clip", "CLIP embedding")
    from open_clip.pretrained import get_pretrained_cfg

    if name not in open_clip.list_models():
        raise InputError(None, f"unknown OpenCLIP model {name!r} (see open_clip.list_models())")
    tag = pretrained or default_pretrained(name, required=not weights)
    cfg = (get_pretrained_cfg(name, tag) or None) if tag else None
    if weights:
        if not Path(weights).is_file():
            raise InputError(weights, "no such CLIP weights file (--clip-weights)")
        path, source = str(weights), str(weights)
        tag = tag or f"file:{Path(weights).name}"
    else:
        path = find_cached(name, tag, cache_dir)
        source = f"cache:{path}"
        if path is None:
            if not download or os.environ.get("HF_HUB_OFFLINE") == "1" or cfg is None:
                raise NoWeightsError(None, _how_to(name, tag, cfg), _missing(name, tag))
            path, source = tag, "download"
    try:
        model = open_clip.create_model(name, pretrained=path, cache_dir=cache_dir, device=device)
    except Exception as exc:
        if source == "download":
            raise NoWeightsError(
                None,
                f"{_how_to(name, tag, cfg)} (download failed: {exc})",
                f"{_missing(name, tag)} (download failed)",
            ) from exc
        raise InputError(path, f"cannot load as {name} weights: {exc}") from exc
    pre_cfg = dict(getattr(model.visual, "preprocess_cfg", None) or {})
    if cfg:
        pre_cfg.update(
            {k: cfg[k] for k in ("mean", "std", "interpolation", "resize_mode") if k in cfg}
        )
    pre = Preprocess.from_open_clip(pre_cfg)
    dim = int(model.visual.output_dim) if hasattr(model.visual, "output_dim") else None
    tower = _image_tower(model).to(device)
    if dim is None:
        dim = int(
            ClipImageModel(tower, name, tag, 0, pre, source, device)
            .embed(np.zeros((1, 3, pre.size, pre.size), np.float32))
            .shape[1]
        )
    return ClipImageModel(tower, name, tag, dim, pre, source, device, _weights_digest(path))


def _weights_digest(path: str) -> str:
    """SHA-256 of a local checkpoint file ("" when ``path`` is not a file, e.g. a tag that
    open_clip downloaded)."""
    if not path or not Path(path).is_file():
        return ""

    return file_digest(Path(path))
