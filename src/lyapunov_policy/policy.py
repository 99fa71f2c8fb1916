"""The policy contract shared by every policy type, the speed profile, and the model file.

Every policy (the learned Lyapunov policy, SEDS, the obstacle-modulated wrapper) is a
:class:`Policy`:

* ``policy(x)`` — x of shape (B, d) or (d,), NumPy or torch — returns velocities of the same
  shape and type (m/s);
* ``policy.value(x)`` returns the Lyapunov function V, shape (B,) (or a scalar for (d,));
* ``policy.goal`` (d,) is the equilibrium, ``policy.dimension`` is d.

Subclasses implement the batched NumPy kernels :meth:`Policy.batch_velocity` and
:meth:`Policy.batch_value` (and may fuse both in :meth:`Policy.velocity_and_value`);
:attr:`Policy.nominal` is the policy without obstacle avoidance. A policy file (``.lp``) is a
safetensors file: the arrays of the policy plus a JSON config in the header metadata
(``format``, ``format_version``, ``kind``, settings, library version);
:func:`load_policy` rebuilds the exact policy from it. Arrays that only training needs (the
optimiser's moments, the multipliers) are named ``train.*`` (``inner.train.*`` inside a
wrapper) with their scalars under the config key ``training``: ``save(...,
inference_only=True)`` leaves them out.
"""

from __future__ import annotations

import json
import os
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy._version import __version__
from lyapunov_policy.errors import ModelFileError
from lyapunov_policy.files import atomic_path

FloatArray = NDArray[np.float64]

FILE_FORMAT = "lyapunov-policy"
# The layout of the file itself (metadata keys, array naming); files without the key are 1.
FORMAT_VERSION = 1
TRAINING_PREFIX = "train."  # arrays only training needs
_REGISTRY: dict[str, type[Policy]] = {}
# Every policy kind a model file may name, and the module that defines its class. The modules
# are imported on first use (the Lyapunov learner needs torch), never searched for.
POLICY_KINDS: dict[str, str] = {
    "attractor": "lyapunov_policy.policy",
    "lyapunov": "lyapunov_policy.learning.lyapunov",
    "seds": "lyapunov_policy.learning.seds",
    "modulated": "lyapunov_policy.avoidance.modulation",
}


@dataclass(frozen=True)
class SpeedProfile:
    """How a policy turns a unit direction into a velocity (the direction is never changed).

    speed(x) = max_speed · min(1, ‖x − x_g‖ / taper_radius), then the whole vector is scaled
    down (never up) so that every component respects ``velocity_limit``. The taper stops a
    discrete-time rollout from chattering around the goal; because only the magnitude changes,
    the Lyapunov decrease along the direction is untouched.
    """

    max_speed: float  # m/s along the direction, far from the goal
    taper_radius: float  # m; inside it the speed falls linearly to 0 at the goal
    velocity_limit: tuple[float, ...] | None = None  # per-axis |v_i| limit, m/s

    def apply(self, direction: FloatArray, x: FloatArray, goal: FloatArray) -> FloatArray:
        """Velocities (B, d) from unit directions (B, d) at positions x (B, d)."""
        r = np.linalg.norm(x - goal, axis=1)  # (B,)
        speed = self.max_speed * np.minimum(1.0, r / max(self.taper_radius, 1e-12))
        v = direction * speed[:, None]
        if self.velocity_limit is not None:
            lim = np.asarray(self.velocity_limit)
            ratio = np.max(np.abs(v) / lim, axis=1)  # (B,)
            v = v / np.maximum(ratio, 1.0)[:, None]
        return v

    @classmethod
    def for_scene(cls, velocity_limit: ArrayLike, scale: float) -> SpeedProfile:
        """Default for a scene: top speed = the smallest axis limit; taper over 5% of its size."""
        lim = np.asarray(velocity_limit, dtype=np.float64).ravel()
        return cls(float(lim.min()), 0.05 * float(scale), tuple(float(v) for v in lim))

    def to_config(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_config(cls, cfg: dict[str, Any]) -> SpeedProfile:
        vl = cfg.get("velocity_limit")
        return cls(
            float(cfg["max_speed"]),
            float(cfg["taper_radius"]),
            None if vl is None else tuple(float(v) for v in vl),
        )


class Policy(ABC):
    """Base class of every policy type (see the module docstring for the contract)."""

    kind: ClassVar[str] = ""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.kind:
            _REGISTRY[cls.kind] = cls

    goal: FloatArray  # (d,)

    @property
    def dimension(self) -> int:
        return int(self.goal.shape[0])

    # -- kernels (batched NumPy, float64) --------------------------------------------------------
    @abstractmethod
    def batch_velocity(self, x: FloatArray) -> FloatArray:
        """Velocities (B, d) at positions x (B, d)."""

    @abstractmethod
    def batch_value(self, x: FloatArray) -> FloatArray:
        """Lyapunov function V (B,) at positions x (B, d)."""

    def velocity_and_value(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Velocities (B, d) and V (B,) at x (B, d); policies that share work override it."""
        return self.batch_velocity(x), self.batch_value(x)

    @property
    def nominal(self) -> Policy:
        """The policy without obstacle avoidance (itself, unless it wraps another policy)."""
        return self

    # -- public, type- and shape-preserving wrappers ------------------------------------------
    def __call__(self, x: Any) -> Any:
        arr, single, back = self._prepare(x)
        v = self.batch_velocity(arr)
        return back(v[0] if single else v)

    def value(self, x: Any) -> Any:
        arr, single, back = self._prepare(x)
        val = self.batch_value(arr)
        return back(val[0] if single else val)

    def _prepare(self, x: Any) -> tuple[FloatArray, bool, Any]:
        back: Any = _identity
        if not isinstance(x, np.ndarray) and type(x).__module__.startswith("torch"):
            import torch

            t = x
            x = t.detach().cpu().numpy()

            def back(a: Any) -> Any:
                return torch.as_tensor(np.asarray(a), dtype=t.dtype, device=t.device)

        arr = np.asarray(x, dtype=np.float64)
        single = arr.ndim == 1
        arr = np.atleast_2d(arr)
        if arr.ndim != 2 or arr.shape[1] != self.dimension:
            raise ValueError(
                f"{type(self).__name__}: expected positions of shape (B, {self.dimension}) or "
                f"({self.dimension},), got {np.shape(x)}"
            )
        return arr, single, back

    # -- persistence ---------------------------------------------------------------------
    def state(self) -> tuple[dict[str, FloatArray], dict[str, Any]]:
        """Arrays and JSON-serialisable config that :meth:`from_state` rebuilds the policy from."""
        raise ModelFileError(f"{type(self).__name__} cannot be saved")

    @classmethod
    def from_state(cls, tensors: dict[str, FloatArray], config: dict[str, Any]) -> Policy:
        raise ModelFileError(f"{cls.__name__} cannot be loaded")

    def inference_state(self) -> tuple[dict[str, FloatArray], dict[str, Any]]:
        """:meth:`state` without what only training needs (see :func:`strip_training`)."""
        return strip_training(*self.state())

    def save(self, path: str | os.PathLike[str], inference_only: bool = False) -> Path:
        """Write the policy to ``path`` (safetensors + JSON config), atomically.

        ``inference_only=True`` leaves out the training state (optimiser moments, multipliers:
        a training checkpoint keeps them so that training can resume); the file loads to a
        policy with identical outputs.
        """
        from safetensors.numpy import save_file

        tensors, config = self.inference_state() if inference_only else self.state()
        meta = {
            "format": FILE_FORMAT,
            "format_version": str(FORMAT_VERSION),
            "kind": self.kind,
            "version": __version__,
            "inference_only": "true" if inference_only else "false",
            "config": json.dumps(config),
        }
        arrays = {k: np.ascontiguousarray(v) for k, v in tensors.items()}
        with atomic_path(path) as tmp:
            save_file(arrays, str(tmp), metadata=meta)
        return Path(path)


def _identity(a: Any) -> Any:
    return a


def strip_training(
    tensors: dict[str, FloatArray], config: dict[str, Any]
) -> tuple[dict[str, FloatArray], dict[str, Any]]:
    """(arrays, config) of a policy state without the training state.

    Drops the arrays named ``train.*`` (also below any number of ``inner.`` prefixes, the
    wrapper convention of :class:`~lyapunov_policy.avoidance.modulation.ModulatedPolicy`) and
    sets every ``training`` entry of the config (and of nested ``inner_config``) to None.
    """

    def is_training(key: str) -> bool:
        while key.startswith("inner."):
            key = key[len("inner.") :]
        return key.startswith(TRAINING_PREFIX)

    def strip_config(cfg: dict[str, Any]) -> dict[str, Any]:
        out = dict(cfg)
        if "training" in out:
            out["training"] = None
        if isinstance(out.get("inner_config"), dict):
            out["inner_config"] = strip_config(out["inner_config"])
        return out

    return {k: v for k, v in tensors.items() if not is_training(k)}, strip_config(config)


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
        return cls.from_state(tensors, config)
    except ModelFileError as exc:
        if str(exc).startswith(where):
            raise
        raise ModelFileError(f"{where}: {exc}") from None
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


class AttractorPolicy(Policy):
    """The simplest stable policy: straight to the goal, V(x) = ‖x − x_g‖².

    A reference point for tests and benchmarks (every other policy is compared against the
    same contract); it knows nothing of obstacles.
    """

    kind = "attractor"

    def __init__(self, goal: ArrayLike, speed: SpeedProfile) -> None:
        self.goal = np.asarray(goal, dtype=np.float64).ravel()
        self.speed = speed

    def batch_velocity(self, x: FloatArray) -> FloatArray:
        e = self.goal - x
        n = np.linalg.norm(e, axis=1, keepdims=True)
        direction = np.divide(e, n, out=np.zeros_like(e), where=n > 0)
        return self.speed.apply(direction, x, self.goal)

    def batch_value(self, x: FloatArray) -> FloatArray:
        return np.sum((x - self.goal) ** 2, axis=1)

    def state(self) -> tuple[dict[str, FloatArray], dict[str, Any]]:
        return {"goal": self.goal}, {"speed": self.speed.to_config()}

    @classmethod
    def from_state(cls, tensors: dict[str, FloatArray], config: dict[str, Any]) -> Policy:
        return cls(tensors["goal"], SpeedProfile.from_config(config["speed"]))
