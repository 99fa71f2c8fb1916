"""The :class:`Policy` base class (the contract: see the package docstring), its registry of
classes by kind, and :func:`training_scene`."""

from __future__ import annotations

import json
import os
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from lyapunov_policy._version import __version__
from lyapunov_policy.errors import ModelFileError, StateError
from lyapunov_policy.files import atomic_path
from lyapunov_policy.policy.checks import FloatArray, _as_states, check_states
from lyapunov_policy.policy.format import FILE_FORMAT, FORMAT_VERSION, strip_training

# Every policy class by its ``kind``, filled as each class is defined (Policy.__init_subclass__);
# :func:`~lyapunov_policy.policy.file.policy_class` imports the module of a kind not seen yet.
_REGISTRY: dict[str, type[Policy]] = {}


class Policy(ABC):
    """Base class of every policy type (see the package docstring for the contract)."""

    kind: ClassVar[str] = ""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.kind:
            _REGISTRY[cls.kind] = cls

    goal: FloatArray  # (d,)
    # The scene the policy was trained for (:func:`scene_record`); None: unknown (old files).
    trained_on: dict[str, Any] | None = None

    @property
    def dimension(self) -> int:
        return int(self.goal.shape[0])

    # -- kernels (batched NumPy, float64; unchecked: the fast path) -------------------------------
    @abstractmethod
    def batch_velocity(self, x: FloatArray) -> FloatArray:
        """Velocities (B, d) at positions x (B, d) float64, unchecked: the caller guarantees
        finite rows of the right width (``policy(x)`` is the checked entry point)."""

    @abstractmethod
    def batch_value(self, x: FloatArray) -> FloatArray:
        """Lyapunov function V (B,) at positions x (B, d) float64, unchecked (see
        :meth:`batch_velocity`)."""

    def batch_velocity_and_value(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Velocities (B, d) and V (B,) at x (B, d) float64, unchecked; policies that share work
        between the two override it."""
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

    def velocity_and_value(self, x: Any) -> tuple[Any, Any]:
        """Velocities (B, d) m/s and V (B,) at x (B, d) m from one pass where the policy shares
        the work; x (d,) gives (d,) and a scalar. Checked like ``policy(x)``."""
        arr, single, back = self._prepare(x)
        v, value = self.batch_velocity_and_value(arr)
        return (back(v[0]), back(value[0])) if single else (back(v), back(value))

    def _prepare(self, x: Any) -> tuple[FloatArray, bool, Any]:
        """(x as (B, d) float64, whether it was one state (d,), the converter back to the
        caller's type); :class:`StateError` for a wrong shape or a NaN, infinite or complex
        state."""
        back: Any = _identity
        if not isinstance(x, np.ndarray) and type(x).__module__.startswith("torch"):
            import torch

            t = x
            x = t.detach().cpu().numpy()

            def back(a: Any) -> Any:
                return torch.as_tensor(np.asarray(a), dtype=t.dtype, device=t.device)

        arr = _as_states(x, type(self).__name__)
        single = arr.ndim == 1
        if single:
            arr = arr[None, :]
        if arr.ndim != 2 or arr.shape[1] != self.dimension:
            raise StateError(
                f"{type(self).__name__}: expected positions of shape (B, {self.dimension}) or "
                f"({self.dimension},), got {np.shape(x)}"
            )
        return check_states(arr), single, back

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
        record = training_scene(self)
        if record is not None:
            config = {**config, "trained_on": record}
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


def training_scene(policy: Policy) -> dict[str, Any] | None:
    """The record of the scene ``policy`` (or the policy it wraps) was trained for."""
    return policy.trained_on if policy.trained_on is not None else policy.nominal.trained_on
