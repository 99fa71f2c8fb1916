"""Export a model: an ONNX graph of its nominal policy, a runtime bundle, or a stripped ``.lp``.

:func:`export` writes

* ``onnx``: input ``state`` (B, d) m; outputs ``velocity`` (B, d) m/s, ``value`` (B,) and
  ``gradient`` (B, d) = ∇V (:mod:`.onnx_graph`), float32 or float64, checked with
  ``onnx.checker``. A modulated model exports its nominal policy (the obstacle modulation,
  with its closed-form distances and step bounds, is not a graph): the result's ``note`` says so,
  and the runtime bundle carries the modulation instead. Needs the ``deploy`` extra (onnx).
* ``npz`` / ``safetensors``: a runtime bundle (:mod:`.bundle`) for :mod:`.runtime`.

:func:`strip` writes a ``.lp`` file without the training state (``save(...,
inference_only=True)``). Every output is written atomically; its directory must exist and it
must not be the input file (:class:`~lyapunov_policy.errors.ExportError`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np

from lyapunov_policy._version import __version__
from lyapunov_policy.deploy.bundle import write_bundle
from lyapunov_policy.deploy.onnx_graph import (
    DEFAULT_OPSET,
    GRAPH_KINDS,
    MIN_OPSET,
    GraphBuilder,
    build_graph,
)
from lyapunov_policy.errors import ExportError
from lyapunov_policy.files import atomic_path
from lyapunov_policy.policy import Policy, load_policy

ExportFormat = Literal["onnx", "npz", "safetensors"]
FORMATS: tuple[str, ...] = get_args(ExportFormat)
DTYPES = ("float32", "float64")
_SUFFIXES = {".onnx": "onnx", ".npz": "npz", ".safetensors": "safetensors"}


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export` or :func:`strip` wrote."""

    path: Path  # the file written
    format: str  # "onnx", "npz", "safetensors" or "lp"
    dtype: str  # "float32" or "float64"
    kind: str  # the kind of the model read
    exported_kind: str  # the kind the output holds (the nominal one for an ONNX modulated model)
    size: int  # bytes written
    source_size: int  # bytes of the model file read
    note: str = ""  # what the output leaves out, if anything


def format_for(path: str | os.PathLike[str], fmt: str | None) -> str:
    """``fmt``, or the format the suffix of ``path`` names (``.onnx``, ``.npz``,
    ``.safetensors``); :class:`ExportError` when neither says."""
    if fmt is not None:
        if fmt not in FORMATS:
            raise ExportError(f"unknown export format {fmt!r} (choose from {', '.join(FORMATS)})")
        return fmt
    found = _SUFFIXES.get(Path(path).suffix.lower())
    if found is None:
        raise ExportError(
            f"{path}: cannot tell the format from the suffix {Path(path).suffix!r}; name it "
            f"(--format {'|'.join(FORMATS)})"
        )
    return found


def check_target(output: str | os.PathLike[str], source: str | os.PathLike[str]) -> Path:
    """``output`` as a path, or :class:`ExportError` if its directory does not exist, it is a
    directory, or it is the ``source`` file."""
    out = Path(output)
    if not out.parent.is_dir():
        raise ExportError(f"{out}: the output directory {out.parent} does not exist")
    if out.is_dir():
        raise ExportError(f"{out}: is a directory, not an output file")
    src = Path(source)
    if out.resolve() == src.resolve() or (out.exists() and os.path.samefile(out, src)):
        raise ExportError(f"{out}: the output is the input model file; write to another path")
    return out


def export(
    model: str | os.PathLike[str],
    output: str | os.PathLike[str],
    fmt: str | None = None,
    dtype: str = "float64",
    opset: int = DEFAULT_OPSET,
) -> ExportResult:
    """Export the model file ``model`` to ``output`` as ``fmt`` (default: from the suffix) in
    ``dtype`` ("float64" or "float32"); ``opset`` is the ONNX opset (13 or newer)."""
    out_fmt = format_for(output, fmt)
    if dtype not in DTYPES:
        raise ExportError(f"unknown dtype {dtype!r} (choose from {', '.join(DTYPES)})")
    out = check_target(output, model)
    policy = load_policy(model)
    note = ""
    exported: Policy = policy
    if out_fmt == "onnx":
        exported = policy.nominal
        if exported is not policy:
            note = (
                f"the {policy.kind} model's nominal {exported.kind} policy was exported; the "
                "obstacle modulation is not in the graph (export a runtime bundle for it)"
            )
        write_onnx(exported, out, dtype, opset)
    else:
        write_bundle(policy, out, "npz" if out_fmt == "npz" else "safetensors", dtype)
    return ExportResult(
        out,
        out_fmt,
        dtype,
        policy.kind,
        exported.kind,
        out.stat().st_size,
        Path(model).stat().st_size,
        note,
    )


def write_onnx(
    policy: Policy,
    path: str | os.PathLike[str],
    dtype: str = "float64",
    opset: int = DEFAULT_OPSET,
) -> Path:
    """Write the ONNX graph of the nominal ``policy`` to ``path`` (atomically) after
    ``onnx.checker`` has accepted it."""
    onnx = _import_onnx()
    from onnx import TensorProto, helper

    newest = int(onnx.defs.onnx_opset_version())
    if not MIN_OPSET <= opset <= newest:
        raise ExportError(
            f"opset {opset} is not supported (choose {MIN_OPSET} to {newest}, the newest this "
            f"onnx {onnx.__version__} knows)"
        )
    if policy.kind not in GRAPH_KINDS:
        raise ExportError(
            f"no ONNX graph for policy kind {policy.kind!r} (exportable: {', '.join(GRAPH_KINDS)})"
        )
    if getattr(getattr(policy, "speed", None), "learned", None) is not None:
        # The graph's speed law is max_speed · min(1, r / R); the learned factor is not in it.
        raise ExportError(
            f"the {policy.kind} model has a learned speed (speed.learned), which the ONNX graph "
            "does not implement yet; export a runtime bundle (--format npz or safetensors), "
            "which evaluates it exactly"
        )
    b = GraphBuilder(np.dtype(dtype), opset)
    elem = TensorProto.DOUBLE if dtype == "float64" else TensorProto.FLOAT
    d = policy.dimension
    velocity, value, gradient = build_graph(policy, b, "state")
    graph = helper.make_graph(
        b.nodes,
        f"lyapunov_policy_{policy.kind}",
        [helper.make_tensor_value_info("state", elem, ["batch", d])],
        [
            helper.make_tensor_value_info(velocity, elem, ["batch", d]),
            helper.make_tensor_value_info(value, elem, ["batch"]),
            helper.make_tensor_value_info(gradient, elem, ["batch", d]),
        ],
        initializer=b.initializers,
    )
    opsets = [helper.make_opsetid("", opset)]
    model = helper.make_model(
        graph,
        opset_imports=opsets,
        producer_name="lyapunov-policy",
        producer_version=__version__,
        doc_string=f"{policy.kind} policy: state (B, {d}) m -> velocity (B, {d}) m/s, "
        "value (B,), gradient (B, d)",
        ir_version=helper.find_min_ir_version_for(opsets),
    )
    helper.set_model_props(
        model,
        {"kind": policy.kind, "dimension": str(d), "goal": str(policy.goal.tolist())},
    )
    try:
        onnx.checker.check_model(model, full_check=True)
    except onnx.checker.ValidationError as exc:  # pragma: no cover - a bug of the graph
        raise ExportError(f"the ONNX graph does not validate: {exc}") from None
    with atomic_path(path) as tmp:
        tmp.write_bytes(model.SerializeToString())
    return Path(path)


def strip(model: str | os.PathLike[str], output: str | os.PathLike[str]) -> ExportResult:
    """Write ``model`` to ``output`` without its training state (an inference-only ``.lp``)."""
    out = check_target(output, model)
    policy = load_policy(model)
    policy.save(out, inference_only=True)
    return ExportResult(
        out,
        "lp",
        "float64",
        policy.kind,
        policy.kind,
        out.stat().st_size,
        Path(model).stat().st_size,
    )


def _import_onnx() -> Any:
    try:
        import onnx
        import onnx.checker
    except ImportError:
        raise ExportError(
            "ONNX export needs the onnx package: pip install 'lyapunov-policy[deploy]'"
        ) from None
    return onnx
