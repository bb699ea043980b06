"""The query image encoder: an ONNX export of the CLIP image tower, run with onnxruntime.

No torch and no open_clip here: ``priorlib export-clip`` (:mod:`pipeline.commands.export_clip`) writes
the ``.onnx`` file (with external data for large models) and records in its metadata what this
module needs: the model name, the embedding dim and the preprocessing (:class:`online.crop.Preprocess`).
The graph maps ``image`` (B, 3, S, S) float32 (normalised, see :mod:`online.crop`) to
``embedding`` (B, D) float32, L2-normalised inside the graph.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from online.crop import CropConfig, Preprocess, prepare_batch
from online.errors import InputError, require
from online.shapes import check_shape

META_PREFIX = "priorlib."
"""Prefix of priorlib's keys in the ONNX model's ``metadata_props``."""
META_KEYS = ("clip_model", "clip_pretrained", "embedding_dim", "preprocess")
"""Keys (after the prefix) written by the exporter and required here."""

__all__ = ["OnnxImageEncoder", "META_PREFIX", "META_KEYS"]


class OnnxImageEncoder:
    """Embed encoder inputs with onnxruntime.

    Args:
        path: the ``.onnx`` file written by ``priorlib export-clip``.
        threads: intra-op threads (0: onnxruntime's default).
        providers: onnxruntime execution providers (default: CUDA if available, then CPU).
    """

    def __init__(self, path: str | Path, threads: int = 2, providers: list[str] | None = None):

        ort = require("onnxruntime", "clip", "the ONNX query encoder")
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(
                self.path, "no such ONNX encoder file (make one with priorlib export-clip)"
            )
        opts = ort.SessionOptions()
        if threads:
            opts.intra_op_num_threads = threads
            opts.inter_op_num_threads = 1
        avail = ort.get_available_providers()
        if providers is None:
            providers = [p for p in ("CUDAExecutionProvider", "CPUExecutionProvider") if p in avail]
        try:
            self.session = ort.InferenceSession(str(self.path), opts, providers=providers)
        except Exception as exc:
            raise InputError(self.path, f"not a loadable ONNX model: {exc}") from exc
        meta = self.session.get_modelmeta().custom_metadata_map
        missing = [k for k in META_KEYS if META_PREFIX + k not in meta]
        if missing:
            raise InputError(
                self.path, f"ONNX model lacks priorlib metadata {missing} (not from export-clip?)"
            )
        self.model_name = meta[META_PREFIX + "clip_model"]
        self.pretrained = meta[META_PREFIX + "clip_pretrained"]
        self.dim = int(meta[META_PREFIX + "embedding_dim"])
        self.preprocess = Preprocess.from_json(meta[META_PREFIX + "preprocess"])
        inp = self.session.get_inputs()[0]
        self._input = inp.name
        b = inp.shape[0]
        self._fixed_batch = b if isinstance(b, int) else None

    def embed(self, inputs: np.ndarray) -> np.ndarray:
        """(B, 3, S, S) float32 encoder inputs → (B, D) float32 unit embeddings."""
        s = self.preprocess.size
        check_shape(inputs, ("B", 3, s, s), "inputs")
        inputs = np.ascontiguousarray(inputs, dtype=np.float32)
        if inputs.shape[0] == 0:
            return np.zeros((0, self.dim), np.float32)
        if self._fixed_batch is None:
            out = self.session.run(None, {self._input: inputs})[0]
        else:
            out = np.concatenate(
                [
                    self._run_fixed(inputs[i : i + self._fixed_batch])
                    for i in range(0, len(inputs), self._fixed_batch)
                ]
            )
        out = out.astype(np.float32)
        return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)

    def _run_fixed(self, chunk: np.ndarray) -> np.ndarray:
        n = chunk.shape[0]
        if n < self._fixed_batch:
            pad = np.zeros((self._fixed_batch - n, *chunk.shape[1:]), np.float32)
            chunk = np.concatenate([chunk, pad])
        return self.session.run(None, {self._input: chunk})[0][:n]

    def embed_views(
        self, colors: np.ndarray, masks: np.ndarray, crop: CropConfig | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Masked crops of views → ``(embeddings (M, D), valid (N,))`` (see :func:`prepare_batch`)."""
        x, valid = prepare_batch(colors, masks, crop or CropConfig(), self.preprocess)
        return self.embed(x), valid

    def __repr__(self) -> str:
        return f"OnnxImageEncoder({self.model_name!r}, dim {self.dim}, {self.path.name})"
