"""A fitted object model on disk: one safetensors file, loadable by ``online`` alone.

Tensors: the model's parameters for one object (no K dimension), float32:
``shape_grid`` (n_params,), ``app_grid`` (n_params,), ``occ_mlp.weights.i`` (d_i, d_{i+1}),
``occ_mlp.biases.i`` (1, d_{i+1}), same for ``color_mlp``. Metadata (safetensors' string map):
``priorlib`` = JSON ``{"schema": "priorlib.model/1", "model_config": {...}, "box_min": [3],
"box_max": [3], "views": {"K": [[3×3]...], "T_world_cam": [[4×4]...], "hw": [H, W]}, ...}``.

``load_state`` returns plain numpy arrays and a JSON-able dict, and ``model_from_state`` rebuilds
the model from just those, so the index can copy them into the HDF5 library and
``online.Library`` can rebuild models without the pipeline.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from online.atomic import atomic_path
from online.errors import InputError

__all__ = ["MODEL_SCHEMA", "save_model", "load_state", "model_from_state", "load_model"]

MODEL_SCHEMA = "priorlib.model/1"


def save_model(path: str | Path, model, meta: dict | None = None) -> None:
    """Write a single-object model (K = 1) and ``meta`` (JSON-able; e.g. ``views`` poses/K)
    to ``path`` atomically."""
    from safetensors.numpy import save_file

    from online.configs import to_dict

    if model.K != 1:
        raise ValueError(f"save_model stores one object, got a stack of K={model.K}")
    tensors = {
        k: np.ascontiguousarray(v, dtype=np.float32) for k, v in model.object_state(0).items()
    }
    info = dict(meta or {})
    info.update(
        schema=MODEL_SCHEMA,
        model_config=to_dict(model.cfg),
        box_min=model.box_min.tolist(),
        box_max=model.box_max.tolist(),
    )
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata={"priorlib": json.dumps(info)})


def load_state(path: str | Path) -> tuple[dict[str, np.ndarray], dict]:
    """Read a model file: (tensors as numpy arrays, metadata dict). Raises InputError."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "model file not found")
    try:
        with safe_open(str(path), framework="numpy") as f:
            raw = (f.metadata() or {}).get("priorlib")
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as exc:  # safetensors raises its own error types
        raise InputError(path, f"not a readable safetensors model ({exc})") from exc
    if raw is None:
        raise InputError(path, "safetensors file has no priorlib metadata")
    try:
        meta = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise InputError(path, f"corrupt model metadata ({exc})") from exc
    if meta.get("schema") != MODEL_SCHEMA:
        raise InputError(path, f"not a priorlib model (schema {meta.get('schema')!r})")
    return tensors, meta


def model_from_state(
    tensors: dict[str, np.ndarray], meta: dict, backend: str = "auto", device="cpu"
):
    """Rebuild a single-object :class:`online.model.field.ObjectModel` from
    :func:`load_state`'s arrays and metadata (or the same copied into a library)."""
    import torch

    from online.configs import from_dict
    from online.model.config import ModelConfig
    from online.model.field import ObjectModel

    for key in ("model_config", "box_min", "box_max"):
        if key not in meta:
            raise ValueError(f"model metadata lacks {key!r}")
    cfg = from_dict(ModelConfig, meta["model_config"])
    model = ObjectModel(cfg, np.asarray(meta["box_min"]), np.asarray(meta["box_max"]), backend)
    model.load_object_state(tensors)
    return model.to(torch.device(device)).eval()


def load_model(path: str | Path, backend: str = "auto", device="cpu"):
    """:func:`load_state` + :func:`model_from_state`. Returns (model, meta)."""
    tensors, meta = load_state(path)
    try:
        return model_from_state(tensors, meta, backend, device), meta
    except ValueError as exc:
        raise InputError(path, f"model does not match its config ({exc})") from exc
