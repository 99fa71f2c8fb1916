"""``export`` and ``strip``: a model for deployment (ONNX, runtime bundle, inference-only .lp)."""

from __future__ import annotations

import argparse
from typing import Any

from lyapunov_policy.cli._conventions import summarize
from lyapunov_policy.cli._outputs import check_outputs
from lyapunov_policy.cli._types import bounded_int as _bounded_int

#: Newest ONNX opset the option accepts (the exporter itself needs 13 or newer).
MAX_OPSET = 30


def _cmd_export(args: argparse.Namespace) -> int:
    from lyapunov_policy.deploy.export import export
    from lyapunov_policy.deploy.onnx_graph import DEFAULT_OPSET

    check_outputs([("--output", args.output, "file")], [args.model])
    opset = DEFAULT_OPSET if args.opset is None else args.opset
    r = export(args.model, args.output, args.format, args.dtype, opset)
    print(
        f"export: {r.kind} model -> {r.format} ({r.exported_kind}, {r.dtype}), "
        f"{r.size} bytes; saved {r.path}"
    )
    if r.note:
        print(f"export: note: {r.note}")
    summarize(
        args,
        {
            "kind": r.kind,
            "format": r.format,
            "exported_kind": r.exported_kind,
            "dtype": r.dtype,
            "size_bytes": r.size,
            "output": str(r.path),
            "note": r.note,
        },
    )
    return 0


def _cmd_strip(args: argparse.Namespace) -> int:
    from lyapunov_policy.deploy.export import strip

    check_outputs([("--output", args.output, "file")], [args.model])
    r = strip(args.model, args.output)
    print(
        f"strip: {r.kind} model, {r.source_size} -> {r.size} bytes without the training "
        f"state; saved {r.path}"
    )
    summarize(
        args,
        {
            "kind": r.kind,
            "source_bytes": r.source_size,
            "size_bytes": r.size,
            "output": str(r.path),
        },
    )
    return 0


def register(sub: Any) -> None:
    # Choices spelled out (deploy.export.FORMATS, DTYPES): building the parser imports no stage.
    p = sub.add_parser(
        "export",
        help="export a policy: ONNX graph or runtime bundle (.npz, .safetensors)",
        description="Write a model (.lp) for deployment. onnx: the nominal policy as a graph "
        "with input `state` (B, d) and outputs `velocity` (B, d), `value` (B,) and `gradient` "
        "(B, d), speed law included; a modulated model exports its nominal policy (the "
        "modulation is not in the graph). npz / safetensors: a runtime bundle (weights, "
        "config and, for a modulated model, the scene and modulation settings; no training "
        "state) for lyapunov_policy.deploy.runtime.load. Exit status 2 on bad input.",
    )
    p.add_argument("model", help="policy file (.lp)")
    p.add_argument("-o", "--output", required=True, help="file to write (.onnx, .npz, ...)")
    p.add_argument(
        "--format",
        choices=("onnx", "npz", "safetensors"),
        help="default: from the output's suffix (.onnx, .npz, ...)",
    )
    p.add_argument(
        "--dtype", choices=("float32", "float64"), default="float64", help="default: float64"
    )
    p.add_argument(
        "--opset",
        type=_bounded_int(13, MAX_OPSET),
        help="onnx: opset version, 13 or newer (default 17)",
    )
    p.set_defaults(func=_cmd_export)

    s = sub.add_parser(
        "strip",
        help="write a policy file without its training state (inference only)",
        description="Copy a model (.lp) without what only training needs (Adam moments, "
        "augmented-Lagrangian multipliers, the last iterate): the copy gives identical "
        "outputs but cannot be resumed. Exit status 2 on bad input.",
    )
    s.add_argument("model", help="policy file (.lp)")
    s.add_argument("-o", "--output", required=True, help="policy file to write (.lp)")
    s.set_defaults(func=_cmd_strip)
