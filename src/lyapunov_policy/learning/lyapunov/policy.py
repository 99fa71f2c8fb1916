"""The gradient policy of a learned Lyapunov function, π(x) = −∇V/‖∇V‖ · speed(x), and the
training state a model file carries for resuming.

Inference is NumPy (:class:`~.kernel.NumpyLyapunov`): loading a model file builds the kernel
straight from the saved arrays, and the torch network (:attr:`LyapunovPolicy.net`) is only
created, from the same arrays, when a caller asks for it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.errors import ModelFileError, SettingsError, TrainingError
from lyapunov_policy.files import jsonable
from lyapunov_policy.learning.lyapunov.kernel import NumpyLyapunov
from lyapunov_policy.learning.lyapunov.settings import LyapunovSettings
from lyapunov_policy.learning.lyapunov.weights import (
    FloatArray,
    check_weights,
    checked_architecture,
    layers_from_arrays,
    parameter_shapes,
    read_hidden,
)
from lyapunov_policy.numerics import unit_rows
from lyapunov_policy.policy import (
    MAX_DIMENSION,
    Policy,
    SpeedProfile,
    config_array,
    config_goal,
    config_number,
)
from lyapunov_policy.settings import settings_dict, settings_from_dict

if TYPE_CHECKING:
    from lyapunov_policy.learning.lyapunov.network import LyapunovNet


@dataclass
class TrainingState:
    """What :func:`~.fit.fit_lyapunov` needs to continue a run exactly where it stopped.

    The multipliers belong to the training pairs of one dataset (``fingerprint``); resuming on
    other data keeps only the weights.
    """

    epoch: int  # epochs trained so far (all calls)
    mu: float  # augmented-Lagrangian penalty
    lambda_positivity: FloatArray  # (P,) multipliers of V(x_n) > 0
    lambda_decrease: FloatArray  # (P,) multipliers of V(x_{n+1}) <= (1 − ε) V(x_n)
    last_violation: float  # max constraint violation at the last μ update
    weights: dict[str, FloatArray]  # the last iterate (the policy holds the best feasible one)
    adam: dict[str, FloatArray]  # Adam moments, keyed "exp_avg.i" / "exp_avg_sq.i"
    adam_step: int  # Adam's step count
    fingerprint: str  # sha256 of the training data
    elapsed: float = 0.0  # s of training wall time so far (all calls)
    # (N,) multipliers of the workspace condition (empty when it is off)
    lambda_workspace: FloatArray = field(default_factory=lambda: np.zeros(0))

    def tensors(self) -> dict[str, FloatArray]:
        """The arrays of the state, keyed as in a model file (``train.*``)."""
        out = {
            "train.lambda_positivity": self.lambda_positivity,
            "train.lambda_decrease": self.lambda_decrease,
        }
        if self.lambda_workspace.size:
            out["train.lambda_workspace"] = self.lambda_workspace
        out.update({f"train.net.{k}": v for k, v in self.weights.items()})
        out.update({f"train.adam.{k}": v for k, v in self.adam.items()})
        return out

    def config(self) -> dict[str, Any]:
        """The scalars of the state, as in a model file's config (``training``)."""
        return {
            "epoch": self.epoch,
            "mu": self.mu,
            "last_violation": self.last_violation,
            "adam_step": self.adam_step,
            "fingerprint": self.fingerprint,
            "elapsed": self.elapsed,
        }

    @classmethod
    def from_file(
        cls,
        tensors: dict[str, FloatArray],
        tcfg: Any,
        shapes: dict[str, tuple[int, ...]] | None = None,
    ) -> TrainingState:
        """Inverse of :meth:`tensors` and :meth:`config`; every value is checked
        (:class:`ModelFileError` naming the field), the last iterate's weights against the
        network's parameter ``shapes`` when given."""
        if not isinstance(tcfg, dict):
            raise ModelFileError(f"config field 'training' must be a table, got {tcfg!r:.40}")
        if not isinstance(tcfg.get("fingerprint"), str):
            raise ModelFileError("config field 'training.fingerprint' must be a string")
        last = tcfg.get("last_violation")
        if not (isinstance(last, int | float) and not isinstance(last, bool) and last >= 0):
            raise ModelFileError(
                f"config field 'training.last_violation' must be a number >= 0, got {last!r}"
            )
        lam = {}
        for name in ("lambda_positivity", "lambda_decrease", "lambda_workspace"):
            key = f"train.{name}"
            if key not in tensors and name == "lambda_workspace":
                lam[name] = np.zeros(0)
                continue
            n = np.shape(tensors.get(key, np.zeros((0, 0))))
            lam[name] = config_array(tensors, key, n[:1] if len(n) == 1 else (-1,), "a vector")
        if lam["lambda_positivity"].shape != lam["lambda_decrease"].shape:
            raise ModelFileError(
                "arrays 'train.lambda_positivity' and 'train.lambda_decrease' differ in length "
                f"({lam['lambda_positivity'].size} and {lam['lambda_decrease'].size})"
            )
        weights = {k[10:]: v for k, v in tensors.items() if k.startswith("train.net.")}
        adam = {k[11:]: v for k, v in tensors.items() if k.startswith("train.adam.")}
        if shapes is not None:
            try:
                check_weights(weights, shapes, (), 0)
            except ModelFileError as exc:
                raise ModelFileError(f"training state (train.net.*): {exc}") from None
        for k, v in adam.items():
            config_array(adam, k, tuple(np.shape(v)))
        return cls(
            epoch=config_number(tcfg, "epoch", "training", 0, integer=True),
            mu=config_number(tcfg, "mu", "training", 0.0, inclusive=False),
            lambda_positivity=lam["lambda_positivity"],
            lambda_decrease=lam["lambda_decrease"],
            last_violation=float(last),
            weights=weights,
            adam=adam,
            adam_step=config_number(tcfg, "adam_step", "training", 0, integer=True),
            fingerprint=tcfg["fingerprint"],
            elapsed=config_number({"elapsed": 0.0, **tcfg}, "elapsed", "training", 0.0),
            lambda_workspace=lam["lambda_workspace"],
        )


class LyapunovPolicy(Policy):
    """π(x) = −∇V/‖∇V‖ · speed(x) for a learned :class:`~.network.LyapunovNet`.

    ``policy(x)`` (B, d) or (d,) returns velocities in m/s, ``policy.value(x)`` returns V.
    ``direction``, ``value_and_gradient`` and ``query`` are the raw NumPy kernels. The policy
    holds a float64 copy of the network's weights; :meth:`from_weights` builds one from arrays
    without torch.
    """

    kind = "lyapunov"

    def __init__(
        self,
        net: LyapunovNet,
        speed: SpeedProfile,
        settings: LyapunovSettings | None = None,
        training_state: TrainingState | None = None,
        info: dict[str, Any] | None = None,
    ) -> None:
        goal = net.goal_array()
        self._setup(
            goal, net.scale, net.hidden, net.arrays(), speed, settings, training_state, info
        )

    @classmethod
    def from_weights(
        cls,
        goal: ArrayLike,
        scale: float,
        hidden: Sequence[int] | None,
        weights: dict[str, FloatArray],
        speed: SpeedProfile,
        settings: LyapunovSettings | None = None,
        training_state: TrainingState | None = None,
        info: dict[str, Any] | None = None,
    ) -> LyapunovPolicy:
        """The policy of the network with ``weights`` (:meth:`LyapunovNet.arrays` layout);
        a bad architecture raises :class:`TrainingError`, weights that do not fit it
        :class:`ModelFileError`."""
        g, s, widths = checked_architecture(goal, scale, hidden)
        check_weights(weights, parameter_shapes(g.size, widths), widths, g.size)
        policy = cls.__new__(cls)
        policy._setup(g, s, widths, weights, speed, settings, training_state, info)
        return policy

    def _setup(
        self,
        goal: FloatArray,
        scale: float,
        hidden: tuple[int, ...],
        weights: dict[str, FloatArray],
        speed: SpeedProfile,
        settings: LyapunovSettings | None,
        training_state: TrainingState | None,
        info: dict[str, Any] | None,
    ) -> None:
        self.goal = goal
        self._scale = float(scale)
        self.hidden = tuple(hidden)
        self._weights = {k: np.array(v, dtype=np.float64) for k, v in weights.items()}
        self._net: LyapunovNet | None = None
        self.speed = speed
        self.settings = settings if settings is not None else LyapunovSettings()
        self.training_state = training_state
        self.info = dict(info or {})
        layers = layers_from_arrays(self._weights, len(self.hidden))
        self.kernel = NumpyLyapunov.from_layers(self.goal, self._scale, layers)

    @property
    def scale(self) -> float:
        """s, the normalisation length (m)."""
        return self._scale

    @property
    def net(self) -> LyapunovNet:
        """The network in torch, float64, eval mode, no gradients (created on first use)."""
        if self._net is None:
            import torch

            from lyapunov_policy.learning.lyapunov.network import LyapunovNet

            net = LyapunovNet(self.goal, self._scale, self.hidden, dtype=torch.float64)
            net.load_arrays(self._weights)
            self._net = net.eval().requires_grad_(False)
        return self._net

    def weights(self) -> dict[str, FloatArray]:
        """The network's parameters, float64, keyed by state-dict names (copies)."""
        return {k: v.copy() for k, v in self._weights.items()}

    # -- kernels ----------------------------------------------------------------------------------
    def value_and_gradient(
        self, x: ArrayLike, precision: str = "float64"
    ) -> tuple[FloatArray, FloatArray]:
        """V (B,) and ∇V (B, d) in 1/m at positions x (B, d) m; x (d,) gives V () and ∇V (d,).

        ``precision="float32"`` trades accuracy (~1e-6 relative) for speed on large batches.
        """
        arr = np.asarray(x, dtype=np.float64)
        if arr.ndim == 1 and arr.shape[0] == self.dimension:
            v, g = self.kernel.single(arr)
            return np.asarray(v), g
        v_b, g_b = self.kernel.batch(arr, True, precision)
        assert g_b is not None
        return v_b, g_b

    def direction(self, x: ArrayLike, precision: str = "float64") -> FloatArray:
        """Unit directions −∇V/‖∇V‖ (B, d) at positions x (B, d) (or (d,)); 0 where ∇V = 0."""
        arr = np.asarray(x, dtype=np.float64)
        if arr.ndim == 1:
            d, _ = self.query(arr)
            return d
        _, g = self.kernel.batch(arr, True, precision)
        assert g is not None
        return unit_rows(-g)

    def query(self, x: FloatArray) -> tuple[FloatArray, float]:
        """Direction (d,) and V at one position x (d,) m: the control-loop path."""
        v, g = self.kernel.single(x)
        n = math.sqrt(float(np.dot(g, g)))
        if n > 0.0:
            return g * (-1.0 / n), v
        return np.zeros(self.dimension), v

    def batch_velocity(self, x: FloatArray) -> FloatArray:
        if x.shape[0] == 1:
            d, _ = self.query(x[0])
            direction = d[None, :]
        else:
            direction = self.direction(x)
        return self.speed.apply(direction, x, self.goal)

    def batch_velocity_and_value(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Velocities (B, d) and V (B,) at positions x (B, d) from one network pass (the
        gradient pass yields V too), unchecked; rollouts and the modulation use it."""
        if x.shape[0] == 1:
            d, v = self.query(x[0])
            return self.speed.apply(d[None, :], x, self.goal), np.array([v])
        value, g = self.kernel.batch(x, True)
        assert g is not None
        return self.speed.apply(unit_rows(-g), x, self.goal), value

    def batch_value(self, x: FloatArray) -> FloatArray:
        if x.shape[0] == 1:
            return np.array([self.kernel.single_value(x[0])])
        v, _ = self.kernel.batch(x, False)
        return v

    # -- persistence ------------------------------------------------------------------------------
    def state(self) -> tuple[dict[str, FloatArray], dict[str, Any]]:
        tensors: dict[str, FloatArray] = {"goal": self.goal.copy()}
        tensors.update({f"net.{k}": v for k, v in self.weights().items()})
        config: dict[str, Any] = {
            "dimension": self.dimension,
            "hidden": list(self.hidden),
            "scale": self.scale,
            "speed": self.speed.to_config(),
            "settings": settings_dict(self.settings),
            "info": jsonable(self.info),
            "training": None,
        }
        ts = self.training_state
        if ts is not None:
            tensors.update(ts.tensors())
            config["training"] = ts.config()
        return tensors, config

    @classmethod
    def from_state(cls, tensors: dict[str, FloatArray], config: dict[str, Any]) -> Policy:
        """The policy of a model file's arrays and config; every value is checked before
        anything is allocated (:class:`ModelFileError` naming the field)."""
        d = config_number(config, "dimension", "", 1, maximum=MAX_DIMENSION, integer=True)
        hidden = read_hidden(config.get("hidden"), d)  # before any array of that size
        goal = config_goal(tensors, d)
        scale = config_number(config, "scale", "", 0.0, inclusive=False)
        speed = SpeedProfile.from_config(config.get("speed"), d)
        weights = {k[4:]: v for k, v in tensors.items() if k.startswith("net.")}
        shapes = parameter_shapes(d, hidden)
        check_weights(weights, shapes, hidden, d)
        raw_settings = config.get("settings", {})
        if not isinstance(raw_settings, dict):
            raise ModelFileError("config field 'settings' must be a table")
        info = config.get("info", {})
        if not isinstance(info, dict):
            raise ModelFileError("config field 'info' must be a table")
        try:
            settings = settings_from_dict(LyapunovSettings, raw_settings)
        except SettingsError as exc:
            raise ModelFileError(f"config field 'settings': {exc}") from None
        tcfg = config.get("training")
        ts = None if tcfg is None else TrainingState.from_file(tensors, tcfg, shapes)
        try:
            return cls.from_weights(goal, scale, hidden, weights, speed, settings, ts, info)
        except TrainingError as exc:
            raise ModelFileError(f"the lyapunov model config is invalid: {exc}") from None
