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

from online.atomic import write_bytes
from online.configs import from_dict, to_dict
from online.errors import InputError
from online.model.config import ModelConfig

__all__ = [
    "MODEL_SCHEMA",
    "save_model",
    "load_state",
    "model_from_state",
    "load_model",
    "model_config_of",
    "state_shapes",
    "check_state_shapes",
]

MODEL_SCHEMA = "priorlib.model/1"

MAX_MODEL_PARAMS = 1 << 28
"""Most parameters a stored model may claim (2^28 float32 = 1 GiB; the paper's is ~135k)."""


def model_config_of(meta: dict):
    """The :class:`ModelConfig` of a model's metadata: strict keys, every field in its bounds
    (``ModelConfig`` checks them), and at most :data:`MAX_MODEL_PARAMS` parameters. ValueError
    otherwise; nothing is allocated."""

    if not isinstance(meta.get("model_config"), dict):
        raise ValueError("model metadata lacks a 'model_config' mapping")
    try:
        cfg = from_dict(ModelConfig, meta["model_config"])
    except (TypeError, KeyError) as exc:
        raise ValueError(f"bad model_config ({exc})") from exc
    n = sum(int(np.prod(s)) for s in state_shapes(cfg).values())
    if n > MAX_MODEL_PARAMS:
        raise ValueError(f"model_config asks for {n} parameters (at most {MAX_MODEL_PARAMS})")
    return cfg


def state_shapes(cfg) -> dict[str, tuple[int, ...]]:
    """Name → shape of every tensor a single-object model of ``cfg`` stores (module
    docstring): grids (Σ_l T_l · F,), MLP layer i weights (d_i, d_{i+1}) and biases (1, d_{i+1})
    with occupancy dims [L·F, hidden × occ_layers, 1] and colour dims [L·F (·2 with the shape
    features), hidden × color_layers, 3]. Computed from the config alone."""
    from online.model.hashgrid import GridLayout

    layout = GridLayout.from_config(cfg)
    nf = layout.n_output
    out: dict[str, tuple[int, ...]] = {
        "shape_grid": (layout.n_params,),
        "app_grid": (layout.n_params,),
    }
    cin = nf * (2 if cfg.color_uses_shape else 1)
    for name, dims in (
        ("occ_mlp", [nf] + [cfg.hidden] * cfg.occ_layers + [1]),
        ("color_mlp", [cin] + [cfg.hidden] * cfg.color_layers + [3]),
    ):
        for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
            out[f"{name}.weights.{i}"] = (a, b)
            out[f"{name}.biases.{i}"] = (1, b)
    return out


def check_state_shapes(shapes: dict[str, tuple[int, ...]], cfg) -> None:
    """ValueError unless the stored tensors (name → shape, read without their data) are
    exactly those of :func:`state_shapes` for ``cfg``."""
    want = state_shapes(cfg)
    missing, extra = sorted(set(want) - set(shapes)), sorted(set(shapes) - set(want))
    if missing or extra:
        raise ValueError(
            f"stored tensors do not match model_config: missing {missing[:4]}, "
            f"unexpected {extra[:4]}"
        )
    for name, shape in want.items():
        if tuple(shapes[name]) != shape:
            raise ValueError(
                f"{name}: model_config gives shape {shape}, stored {tuple(shapes[name])}"
            )


def save_model(path: str | Path, model, meta: dict | None = None) -> None:
    """Write a single-object model (K = 1) and ``meta`` (JSON-able; e.g. ``views`` poses/K)
    to ``path`` atomically."""
    from safetensors.numpy import save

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
    # bytes, then the one atomic writer of every output: the same file mode (0666 & ~umask)
    # as the others (safetensors' own save_file creates its files 0600)
    write_bytes(path, save(tensors, metadata={"priorlib": json.dumps(info)}))


def load_state(path: str | Path) -> tuple[dict[str, np.ndarray], dict]:
    """Read a model file: (tensors as numpy arrays, metadata dict). Raises InputError."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "model file not found")
    try:
        with safe_open(str(path), framework="numpy") as f:
            raw = (f.metadata() or {}).get("priorlib")
            if raw is None:
                raise InputError(path, "safetensors file has no priorlib metadata")
            meta = _meta(path, raw)
            try:  # the shapes against the config before any tensor is read
                check_state_shapes(
                    {k: tuple(f.get_slice(k).get_shape()) for k in f.keys()}, model_config_of(meta)
                )
            except ValueError as exc:
                raise InputError(path, f"model does not match its config ({exc})") from exc
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except InputError:
        raise
    except Exception as exc:  # safetensors raises its own error types
        raise InputError(path, f"not a readable safetensors model ({exc})") from exc
    return tensors, meta


def _meta(path: Path, raw: str) -> dict:
    try:
        meta = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise InputError(path, f"corrupt model metadata ({exc})") from exc
    if not isinstance(meta, dict) or meta.get("schema") != MODEL_SCHEMA:
        schema = meta.get("schema") if isinstance(meta, dict) else None
        raise InputError(path, f"not a priorlib model (schema {schema!r})")
    return meta


def model_from_state(
    tensors: dict[str, np.ndarray], meta: dict, backend: str = "auto", device="cpu"
):
    """Rebuild a single-object :class:`online.model.field.ObjectModel` from
    :func:`load_state`'s arrays and metadata (or the same copied into a library)."""
    import torch

    from online.model.field import ObjectModel

    for key in ("model_config", "box_min", "box_max"):
        if key not in meta:
            raise ValueError(f"model metadata lacks {key!r}")
    cfg = model_config_of(meta)  # bounded: nothing allocated for a hostile config
    check_state_shapes({k: np.shape(v) for k, v in tensors.items()}, cfg)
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
