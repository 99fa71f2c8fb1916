"""Runtime bundles: the arrays and JSON config a policy needs at run time, nothing of training.

A bundle holds :meth:`~lyapunov_policy.policy.Policy.inference_state` — the weights (goal,
network layers or the SEDS mixture), the speed profile and, for a modulated policy, the scene
(its TOML: robot, obstacles, limits, the evaluation step) and the modulation settings — plus a
small header (``format`` = ``"lyapunov-policy-bundle"``, ``format_version``, ``kind``, library
``version``, ``dtype``). Two containers:

* ``.safetensors``: the arrays, the header as the safetensors metadata (the layout of a
  ``.lp`` file, with its own format tag);
* ``.npz``: the arrays, the header as the JSON string ``__header__`` (NumPy reads it without
  pickle).

``dtype="float32"`` stores every array in float32 (half the size); the runtime still computes
in float64 from the rounded parameters, so outputs then differ from the model's at the
float32 rounding level (~1e-7 relative). The default float64 bundle loads to the same policy,
bit for bit.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any, Literal

import numpy as np

from lyapunov_policy._version import __version__
from lyapunov_policy.avoidance.modulation import ModulatedPolicy
from lyapunov_policy.errors import ModelFileError
from lyapunov_policy.files import atomic_path
from lyapunov_policy.policy import FloatArray, Policy, check_file_header, policy_from_state

BUNDLE_FORMAT = "lyapunov-policy-bundle"
BundleFormat = Literal["npz", "safetensors"]
_HEADER_KEY = "__header__"


def write_bundle(
    policy: Policy,
    path: str | os.PathLike[str],
    fmt: BundleFormat = "safetensors",
    dtype: str = "float64",
) -> Path:
    """Write the runtime bundle of ``policy`` to ``path`` (``fmt`` "npz" or "safetensors",
    arrays in ``dtype``), atomically; returns the path. A policy modulated around moving
    obstacles raises :class:`~lyapunov_policy.errors.ExportError` (the bundle holds the
    scene-file geometry only)."""
    if isinstance(policy, ModulatedPolicy):
        policy.require_static("a runtime bundle")
    tensors, config = policy.inference_state()
    return write_bundle_state(policy.kind, tensors, config, path, fmt, dtype)


def write_bundle_state(
    kind: str,
    tensors: dict[str, FloatArray],
    config: dict[str, Any],
    path: str | os.PathLike[str],
    fmt: BundleFormat = "safetensors",
    dtype: str = "float64",
) -> Path:
    """Write a bundle of policy ``kind`` from its arrays and config (:func:`write_bundle`)."""
    arrays = {k: np.ascontiguousarray(v, dtype=np.dtype(dtype)) for k, v in tensors.items()}
    header = {
        "format": BUNDLE_FORMAT,
        "format_version": "1",
        "kind": kind,
        "version": __version__,
        "dtype": str(np.dtype(dtype)),
        "config": json.dumps(config),
    }
    with atomic_path(path) as tmp:
        if fmt == "npz":
            with open(tmp, "wb") as f:  # a file object: np.savez would append ".npz" to a name
                payload: dict[str, Any] = {**arrays, _HEADER_KEY: np.array(json.dumps(header))}
                np.savez(f, **payload)
        else:
            from safetensors.numpy import save_file

            save_file(arrays, str(tmp), metadata=header)
    return Path(path)


def is_bundle(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a runtime bundle (an ``.npz`` archive, or a safetensors file with the
    bundle tag) rather than a model file; unreadable files are not bundles."""
    p = Path(path)
    if zipfile.is_zipfile(p):
        return True
    try:
        return _safetensors_metadata(p).get("format") == BUNDLE_FORMAT
    except ModelFileError:
        return False


def read_bundle(path: str | os.PathLike[str]) -> tuple[str, dict[str, FloatArray], dict[str, Any]]:
    """(kind, arrays (float64), config) of the bundle at ``path``; :class:`ModelFileError` names
    what is wrong with a corrupt or foreign file."""
    p = Path(path)
    if not p.is_file():
        raise ModelFileError(f"{p}: no such bundle file")
    if zipfile.is_zipfile(p):
        header, tensors = _read_npz(p)
    else:
        from safetensors import safe_open

        header = _safetensors_metadata(p)
        with safe_open(str(p), framework="numpy") as f:
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    check_file_header(p, header, BUNDLE_FORMAT)
    try:
        config = json.loads(header["config"])
    except (KeyError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"{p}: the bundle config is missing or corrupt ({exc})") from None
    arrays = {k: np.asarray(v, dtype=np.float64) for k, v in tensors.items()}
    return str(header.get("kind", "")), arrays, config


def load_bundle(path: str | os.PathLike[str]) -> Policy:
    """The policy stored in the bundle at ``path`` (the library's own policy class)."""
    kind, arrays, config = read_bundle(path)
    return policy_from_state(kind, arrays, config, where=str(path))


def _read_npz(p: Path) -> tuple[dict[str, str], dict[str, Any]]:
    try:
        with np.load(p, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise ModelFileError(f"{p}: not a readable bundle ({type(exc).__name__}: {exc})") from None
    raw = arrays.pop(_HEADER_KEY, None)
    if raw is None:
        raise ModelFileError(f"{p}: not a {BUNDLE_FORMAT} file (no {_HEADER_KEY} entry)")
    try:
        header = json.loads(str(raw))
    except json.JSONDecodeError as exc:
        raise ModelFileError(f"{p}: the bundle header is corrupt ({exc})") from None
    if not isinstance(header, dict):
        raise ModelFileError(f"{p}: the bundle header is not a JSON object")
    return {str(k): str(v) for k, v in header.items()}, arrays


def _safetensors_metadata(p: Path) -> dict[str, str]:
    from safetensors import safe_open

    try:
        with safe_open(str(p), framework="numpy") as f:
            return dict(f.metadata() or {})
    except Exception as exc:
        raise ModelFileError(
            f"{p}: not a readable safetensors file ({type(exc).__name__}: {exc})"
        ) from None
