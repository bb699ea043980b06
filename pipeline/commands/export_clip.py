"""``priorlib export-clip``: the CLIP image tower as ONNX, for the online query encoder.

The graph maps ``image`` (B, 3, S, S) float32 (dynamic batch by default) to ``embedding``
(B, D) float32, L2-normalised; its ``metadata_props`` carry ``priorlib.clip_model``,
``priorlib.clip_pretrained``, ``priorlib.embedding_dim`` and ``priorlib.preprocess`` (JSON)
for :class:`online.encoder.OnnxImageEncoder`. Models over ~2 GB (ViT-bigG-14: 7.4 GB in fp32)
keep their weights in ONNX external data, one file ``<output>.data`` next to ``<output>``.

Export uses torch's TorchScript-based exporter with the MHA fast path disabled (the fused
kernel has no ONNX form); both files are written under temporary names, the ``.onnx`` last.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import warnings
from pathlib import Path

from online.atomic import make_parent
from online.cliformat import add_out, old_spelling
from online.encoder import META_PREFIX
from online.errors import InputError, require
from pipeline.stages.clip_model import DEFAULT_MODEL, load_clip

EXTERNAL_DATA_BYTES = 1_800_000_000
"""``external_data="auto"`` switches to external data above this many parameter bytes."""


def export_onnx(
    model,
    output: str | Path,
    batch: int | None = None,
    external_data: str = "auto",
    opset: int = 17,
) -> dict:
    """Export a :class:`pipeline.stages.clip_model.ClipImageModel` to ``output`` (``.onnx``).

    Args:
        model: the loaded image model.
        output: the ``.onnx`` path; external data goes to ``<output>.data``.
        batch: fixed batch size, or None for a dynamic batch axis.
        external_data: ``auto`` (above :data:`EXTERNAL_DATA_BYTES`), ``always`` or ``never``.
        opset: ONNX opset.

    Returns:
        summary: path, bytes, whether external data is used, model name and dim.
    """
    import torch

    onnx = require("onnx", "clip", "ONNX export")
    if external_data not in ("auto", "always", "never"):
        raise ValueError(f"external_data must be auto|always|never, got {external_data!r}")
    output = Path(output)
    make_parent(output)
    s = model.preprocess.size
    module = model.module.to("cpu").eval()
    x = torch.zeros(batch or 2, 3, s, s)
    dyn = None if batch else {"image": {0: "batch"}, "embedding": {0: "batch"}}
    n_bytes = sum(p.numel() * p.element_size() for p in module.parameters())
    use_ext = external_data == "always" or (
        external_data == "auto" and n_bytes > EXTERNAL_DATA_BYTES
    )
    fast = torch.backends.mha.get_fastpath_enabled()
    tmpdir = Path(tempfile.mkdtemp(prefix=".tmp-export-", dir=output.parent))
    try:
        torch.backends.mha.set_fastpath_enabled(False)
        raw = tmpdir / "raw" / "model.onnx"
        raw.parent.mkdir()
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # the TorchScript exporter
            torch.onnx.export(
                module,
                (x,),
                str(raw),
                input_names=["image"],
                output_names=["embedding"],
                dynamic_axes=dyn,
                opset_version=opset,
                dynamo=False,
            )
        proto = onnx.load(str(raw))
        meta = {
            "clip_model": model.name,
            "clip_pretrained": model.pretrained,
            "embedding_dim": str(model.dim),
            "preprocess": model.preprocess.to_json(),
            "normalized": "1",
        }
        del proto.metadata_props[:]
        for k, v in meta.items():
            entry = proto.metadata_props.add()
            entry.key, entry.value = META_PREFIX + k, v
        data_name = output.name + ".data"
        tmp_onnx = tmpdir / output.name
        onnx.save_model(
            proto,
            str(tmp_onnx),
            save_as_external_data=use_ext,
            all_tensors_to_one_file=True,
            location=data_name,
            size_threshold=1024,
        )
        if use_ext:
            os.replace(tmpdir / data_name, output.parent / data_name)
        elif (output.parent / data_name).exists():
            (output.parent / data_name).unlink()
        os.replace(tmp_onnx, output)
    finally:
        torch.backends.mha.set_fastpath_enabled(fast)
        shutil.rmtree(tmpdir, ignore_errors=True)
    size = output.stat().st_size + ((output.parent / data_name).stat().st_size if use_ext else 0)
    return {
        "output": str(output),
        "bytes": int(size),
        "external_data": bool(use_ext),
        "clip_model": model.name,
        "dim": int(model.dim),
        "image_size": int(s),
    }


def _differs(digest: str, want: dict) -> str:
    return (
        f"checkpoint sha256 {digest[:16]}… differs from the one the library was embedded "
        f"with ({want['sha256'][:16]}…): its embeddings would not match this encoder"
    )


def _check_library_weights(args, want: dict) -> bool:
    """Check ``--clip-weights`` against the checkpoint a library was embedded with (its
    ``clip_weights`` digest): a local checkpoint must be given again, and must be the same
    file content; returns whether a download may be tried (never for local weights)."""
    origin, digest = want.get("origin", ""), want.get("sha256", "")
    if args.clip_weights:
        if digest:
            from pipeline.engine.dag import file_digest

            path = Path(args.clip_weights)
            if not path.is_file():
                raise InputError(path, "no such CLIP weights file (--clip-weights)")
            got = file_digest(path)
            if got != digest:
                raise InputError(path, _differs(got, want))
        return False
    if origin == "file":
        raise InputError(
            args.library,
            "was embedded with a local checkpoint (sha256 "
            f"{digest[:16]}…): give that file with --clip-weights PATH",
        )
    return origin != "cache"  # weights found in the cache are looked for there, not downloaded


def register(subparsers) -> None:
    """Add ``priorlib export-clip``."""
    p = subparsers.add_parser(
        "export-clip",
        help="export the CLIP image encoder to ONNX for the online query",
        description="Export an OpenCLIP image tower to ONNX (run online with onnxruntime).",
    )
    old_spelling(p, add_out(p, "the .onnx file to write", type=str), "--output")
    p.add_argument(
        "--library", metavar="LIB", help="export the model a library was built with (.h5)"
    )
    p.add_argument("--clip-model", metavar="NAME", help="OpenCLIP model (default: ViT-bigG-14)")
    p.add_argument("--clip-pretrained", metavar="TAG", help="pretrained tag (default: the model's)")
    p.add_argument("--clip-weights", metavar="PATH", help="local OpenCLIP checkpoint file")
    p.add_argument(
        "--batch", type=int, default=None, metavar="N", help="fixed batch size (default: dynamic)"
    )
    p.add_argument(
        "--external-data",
        choices=("auto", "always", "never"),
        default="auto",
        help="weights in OUT.data beside the .onnx (auto: when they are large)",
    )
    p.add_argument("--no-download", action="store_true", help="never download weights")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=main)


def main(args) -> int:

    name, tag = args.clip_model, args.clip_pretrained or ""
    download = not args.no_download and os.environ.get("HF_HUB_OFFLINE") != "1"
    want = {}
    if args.library:
        from online.library import Library

        with Library(args.library) as lib:
            lib.require_embeddings()
            a = lib.attrs
        if name and name != a["clip_model"]:
            raise InputError(args.library, f"built with {a['clip_model']!r}, not {name!r}")
        name, tag = a["clip_model"], tag or a["clip_pretrained"]
        want = a.get("clip_weights") if isinstance(a.get("clip_weights"), dict) else {}
        download = download and _check_library_weights(args, want)
    model = load_clip(name or DEFAULT_MODEL, tag, args.clip_weights, download=download)
    if want.get("sha256") and model.weights_sha256 and model.weights_sha256 != want["sha256"]:
        raise InputError(args.clip_weights or args.library, _differs(model.weights_sha256, want))
    summary = export_onnx(model, args.out, args.batch, args.external_data)
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        ext = f" + {Path(args.out).name}.data" if summary["external_data"] else ""
        print(
            f"wrote {summary['output']}{ext} ({summary['bytes'] / 1e6:.1f} MB, "
            f"{summary['clip_model']}, dim {summary['dim']}, {summary['image_size']} px)"
        )
    return 0
