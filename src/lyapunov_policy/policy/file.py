"""Reading a model file (``.lp``) back into a policy, and the table of policy kinds.

:func:`load_policy` reads the safetensors arrays and the JSON config (:func:`read_policy_file`,
its header checked by :func:`check_file_header`) and rebuilds the policy of the file's kind
(:func:`policy_from_state`); :data:`POLICY_KINDS` names the module that defines each kind, imported
on first use (:func:`policy_class`), and :func:`register_policy_kind` adds a kind of your own.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from lyapunov_policy._version import __version__
from lyapunov_policy.errors import ModelFileError, SettingsError
from lyapunov_policy.policy.checks import FloatArray, _kind
from lyapunov_policy.policy.contract import _REGISTRY, Policy
from lyapunov_policy.policy.format import FILE_FORMAT, FORMAT_VERSION
from lyapunov_policy.policy.scene_match import read_scene_record

# Every policy kind a model file may name, and the module that defines its class. The modules
# are imported on first use (the Lyapunov learner needs torch), never searched for.
POLICY_KINDS: dict[str, str] = {
    "attractor": "lyapunov_policy.policy.attractor",
    "lyapunov": "lyapunov_policy.learning.lyapunov",
    "seds": "lyapunov_policy.learning.seds",
    "modulated": "lyapunov_policy.avoidance.modulation",
}


def check_file_header(path: str | os.PathLike[str], meta: dict[str, str], fmt: str) -> None:
    """Raise :class:`ModelFileError` unless ``meta`` tags a file of format ``fmt`` in a
    supported format version (a missing version is 1: files written before the tag)."""
    if meta.get("format") != fmt:
        found = meta.get("format")
        what = "no format tag" if found is None else f"format {found!r}"
        raise ModelFileError(f"{path}: not a {fmt} file ({what})")
    raw = meta.get("format_version", "1")
    try:
        version = int(raw)
    except ValueError:
        version = -1
    if not 1 <= version <= FORMAT_VERSION:
        raise ModelFileError(
            f"{path}: file format version {raw!r} is not supported (this library, "
            f"{__version__}, reads versions 1 to {FORMAT_VERSION}; a newer lyapunov-policy "
            "may have written it)"
        )


def read_policy_file(
    path: str | os.PathLike[str],
) -> tuple[str, dict[str, FloatArray], dict[str, Any]]:
    """(kind, arrays, config) of a policy file, with clear errors for corrupt files."""
    from safetensors import safe_open

    p = Path(path)
    if not p.is_file():
        raise ModelFileError(f"{p}: no such policy file")
    try:
        with safe_open(str(p), framework="numpy") as f:
            meta = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as exc:
        raise ModelFileError(
            f"{p}: not a readable policy file ({type(exc).__name__}: {exc})"
        ) from None
    check_file_header(p, meta, FILE_FORMAT)
    try:
        config = json.loads(meta["config"])
    except (KeyError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"{p}: the model config is missing or corrupt ({exc})") from None
    return meta.get("kind", ""), tensors, config


def load_policy(path: str | os.PathLike[str]) -> Policy:
    """Rebuild the exact policy saved at ``path`` (any registered policy kind)."""
    kind, tensors, config = read_policy_file(path)
    return policy_from_state(kind, tensors, config, where=str(path))


def policy_from_state(
    kind: str, tensors: dict[str, FloatArray], config: dict[str, Any], where: str
) -> Policy:
    """The policy of ``kind`` rebuilt from its arrays and config (a model file's or a runtime
    bundle's, named ``where`` in the errors: :class:`ModelFileError`)."""
    try:
        cls = policy_class(kind)
    except ModelFileError as exc:
        raise ModelFileError(f"{where}: {exc}") from None
    try:
        if not isinstance(config, dict):
            raise ModelFileError(f"the model config must be a table, got {_kind(config)}")
        policy = cls.from_state(tensors, config)
        policy.trained_on = read_scene_record(config.get("trained_on"))
        return policy
    except ModelFileError as exc:
        if str(exc).startswith(where):
            raise
        raise ModelFileError(f"{where}: {exc}") from None
    except SettingsError as exc:
        raise ModelFileError(f"{where}: the {kind} model's settings are invalid: {exc}") from None
    except (KeyError, ValueError, TypeError) as exc:
        raise ModelFileError(
            f"{where}: the {kind} model does not match its config ({type(exc).__name__}: {exc})"
        ) from None


def policy_class(kind: str) -> type[Policy]:
    """The class of policy ``kind``, importing the module that defines it (see
    :data:`POLICY_KINDS`)."""
    module = POLICY_KINDS.get(kind)
    if module is None:
        raise ModelFileError(
            f"unknown policy kind {kind!r} (known: {', '.join(sorted(POLICY_KINDS))})"
        )
    if kind not in _REGISTRY:
        import importlib

        importlib.import_module(module)  # defining the class registers it
    cls = _REGISTRY.get(kind)
    if cls is None:  # pragma: no cover - a wrong table entry is a bug of the package
        raise ModelFileError(f"policy kind {kind!r}: {module} defines no such policy class")
    return cls


def register_policy_kind(kind: str, module: str) -> None:
    """Declare that policy ``kind`` is defined in ``module`` (for policy types of your own).

    The class itself registers on definition (``kind = "..."`` as a class attribute); this table
    lets :func:`load_policy` find the module of a kind it has not seen yet.
    """
    if not kind or not module:
        raise ModelFileError("register_policy_kind needs a kind and a module name")
    POLICY_KINDS[kind] = module
