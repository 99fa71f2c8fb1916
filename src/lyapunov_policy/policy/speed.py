"""The speed profile: how a policy turns a unit direction into a velocity, optionally with a
speed learned from the demonstrations (:class:`LearnedSpeed`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.errors import ModelFileError, SettingsError
from lyapunov_policy.policy.checks import FloatArray, _is_real, _kind, _short, config_number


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
    # learned speed fraction σ(x) ∈ [floor, 1] multiplying max_speed; None: 1 everywhere
    learned: LearnedSpeed | None = None

    def __post_init__(self) -> None:
        # A negative or NaN top speed would run away from the goal or diverge without a word.
        checks = [("max_speed", self.max_speed, False), ("taper_radius", self.taper_radius, True)]
        checks += [
            (f"velocity_limit[{i}]", v, False) for i, v in enumerate(self.velocity_limit or ())
        ]
        for name, value, zero_ok in checks:
            ok = _is_real(value) and math.isfinite(value) and (value >= 0 if zero_ok else value > 0)
            if not ok:
                bound = ">= 0" if zero_ok else "> 0"
                raise SettingsError(
                    f"SpeedProfile.{name} must be a finite number {bound}, got {value!r}"
                )
        if self.velocity_limit is not None and not self.velocity_limit:
            raise SettingsError("SpeedProfile.velocity_limit must be None or one limit per axis")
        if self.learned is not None and not isinstance(self.learned, LearnedSpeed):
            raise SettingsError(
                f"SpeedProfile.learned must be a LearnedSpeed or None, got {_kind(self.learned)}"
            )

    def apply(self, direction: FloatArray, x: FloatArray, goal: FloatArray) -> FloatArray:
        """Velocities (B, d) from unit directions (B, d) at positions x (B, d)."""
        r = np.linalg.norm(x - goal, axis=1)  # (B,)
        speed = self.max_speed * np.minimum(1.0, r / max(self.taper_radius, 1e-12))
        if self.learned is not None:
            speed = speed * self.learned.fraction(x, goal)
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
        out: dict[str, Any] = {
            "max_speed": self.max_speed,
            "taper_radius": self.taper_radius,
            "velocity_limit": self.velocity_limit,
        }
        if self.learned is not None:  # files without the key (all before it) have none
            out["learned"] = self.learned.to_config()
        return out

    @classmethod
    def from_config(
        cls, cfg: Any, dimension: int | None = None, field: str = "speed"
    ) -> SpeedProfile:
        """The profile of a model file's ``speed`` config; a bad value raises
        :class:`ModelFileError` naming the field (``speed.max_speed``). ``dimension``: the
        policy's, which ``velocity_limit`` (one limit per axis) must match."""
        if not isinstance(cfg, dict):
            raise ModelFileError(f"config field {field!r} must be a table, got {_kind(cfg)}")
        max_speed = config_number(cfg, "max_speed", field, minimum=0.0, inclusive=False)
        taper = config_number(cfg, "taper_radius", field, minimum=0.0)
        vl = cfg.get("velocity_limit")
        limits: tuple[float, ...] | None = None
        if vl is not None:
            if not isinstance(vl, list) or (dimension is not None and len(vl) != dimension):
                n = f"{dimension} numbers" if dimension is not None else "a list of numbers"
                raise ModelFileError(
                    f"config field '{field}.velocity_limit' must be {n} (m/s, one per axis), "
                    f"got {_short(vl)}"
                )
            where = f"{field}.velocity_limit"
            limits = tuple(
                config_number(dict(enumerate(vl)), i, where, minimum=0.0, inclusive=False)
                for i in range(len(vl))
            )
        raw_learned = cfg.get("learned")
        learned = (
            None
            if raw_learned is None
            else LearnedSpeed.from_config(raw_learned, dimension, f"{field}.learned")
        )
        try:
            return cls(max_speed, taper, limits, learned)
        except SettingsError as exc:
            raise ModelFileError(f"config field {field!r}: {exc}") from None


#: The largest hidden width and depth of a learned speed network (it is a JSON table in the
#: model file's config).
MAX_LEARNED_WIDTH = 256
MAX_LEARNED_LAYERS = 4


class LearnedSpeed:
    """A bounded speed fraction learned from demonstrations: σ(x) ∈ [floor, 1].

    σ(x) = floor + (1 − floor) · sigmoid(f((x − x_g) / scale)), f a small tanh network
    (``layers``: the (W (out, in), b (out,)) pairs, the last one linear with one output).
    :class:`SpeedProfile` multiplies it by its top speed and its taper, so the speed is
    bounded by ``max_speed``, zero at the goal only, and the direction is never changed.
    Evaluated in NumPy float64.
    """

    def __init__(
        self,
        layers: Sequence[tuple[Any, Any]],
        scale: float,
        floor: float,
        train_rmse: float | None = None,
    ) -> None:
        self.layers = [
            (np.array(w, dtype=np.float64), np.array(b, dtype=np.float64).reshape(-1))
            for w, b in layers
        ]
        self.scale = float(scale)
        self.floor = float(floor)
        self.train_rmse = None if train_rmse is None else float(train_rmse)
        _check_learned(self)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, LearnedSpeed):
            return NotImplemented
        return (
            (self.scale, self.floor, self.hidden) == (other.scale, other.floor, other.hidden)
            and len(self.layers) == len(other.layers)
            and all(
                np.array_equal(w1, w2) and np.array_equal(b1, b2)
                for (w1, b1), (w2, b2) in zip(self.layers, other.layers, strict=True)
            )
        )

    def __hash__(self) -> int:
        return hash((self.scale, self.floor, self.hidden))

    def __repr__(self) -> str:
        return f"LearnedSpeed(hidden={self.hidden}, scale={self.scale:g}, floor={self.floor:g})"

    @property
    def hidden(self) -> tuple[int, ...]:
        return tuple(int(w.shape[0]) for w, _ in self.layers[:-1])

    @property
    def dimension(self) -> int:
        return int(self.layers[0][0].shape[1])

    def fraction(self, x: FloatArray, goal: FloatArray) -> FloatArray:
        """σ(x) (B,) in [floor, 1] at positions x (B, d)."""
        h = (x - goal) / self.scale
        for w, b in self.layers[:-1]:
            h = np.tanh(h @ w.T + b)
        w, b = self.layers[-1]
        z = (h @ w.T + b)[:, 0]  # (B,)
        return self.floor + (1.0 - self.floor) * (0.5 * (1.0 + np.tanh(0.5 * z)))

    def to_config(self) -> dict[str, Any]:
        return {
            "scale": self.scale,
            "floor": self.floor,
            "train_rmse": self.train_rmse,
            "layers": [[w.tolist(), b.tolist()] for w, b in self.layers],
        }

    @classmethod
    def from_config(cls, cfg: Any, dimension: int | None, field: str) -> LearnedSpeed:
        """The learned speed of a model file's ``speed.learned`` table; a bad value raises
        :class:`ModelFileError` naming the field."""
        if not isinstance(cfg, dict):
            raise ModelFileError(f"config field {field!r} must be a table, got {_kind(cfg)}")
        scale = config_number(cfg, "scale", field, minimum=0.0, inclusive=False)
        floor = config_number(cfg, "floor", field, minimum=0.0, inclusive=False, maximum=1.0)
        rmse = cfg.get("train_rmse")
        raw = cfg.get("layers")
        if not isinstance(raw, list) or not 2 <= len(raw) <= MAX_LEARNED_LAYERS + 1:
            raise ModelFileError(
                f"config field '{field}.layers' must be a list of 2 to {MAX_LEARNED_LAYERS + 1} "
                f"[weights, bias] pairs, got {_short(raw)}"
            )
        layers = []
        for i, pair in enumerate(raw):
            where = f"{field}.layers[{i}]"
            if not (isinstance(pair, list) and len(pair) == 2):
                raise ModelFileError(f"config field {where!r} must be [weights, bias]")
            w, b = (_matrix(v, f"{where}[{j}]") for j, v in enumerate(pair))
            layers.append((w, b))
        try:
            out = cls(layers, scale, floor, rmse if _is_real(rmse) else None)
        except SettingsError as exc:
            raise ModelFileError(f"config field {field!r}: {exc}") from None
        if dimension is not None and out.dimension != dimension:
            raise ModelFileError(
                f"config field {field!r}: the network takes {out.dimension}D positions, the "
                f"policy is {dimension}D"
            )
        return out


def _matrix(value: Any, where: str) -> FloatArray:
    """A nested list of finite numbers as a float64 array (at most 2D, bounded size)."""
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ModelFileError(f"config field {where!r} is not an array of numbers") from None
    if a.ndim > 2 or a.size > MAX_LEARNED_WIDTH * MAX_LEARNED_WIDTH or not np.all(np.isfinite(a)):
        raise ModelFileError(f"config field {where!r} must be a finite vector or matrix")
    return a


def _check_learned(speed: LearnedSpeed) -> None:
    """Shapes chain, one output, widths and depth within the limits, finite (SettingsError)."""
    if not (math.isfinite(speed.scale) and speed.scale > 0):
        raise SettingsError(f"LearnedSpeed.scale must be a finite number > 0, got {speed.scale}")
    if not (math.isfinite(speed.floor) and 0 < speed.floor <= 1):
        raise SettingsError(f"LearnedSpeed.floor must be in (0, 1], got {speed.floor}")
    if not 2 <= len(speed.layers) <= MAX_LEARNED_LAYERS + 1:
        raise SettingsError(f"LearnedSpeed needs 1 to {MAX_LEARNED_LAYERS} hidden layers")
    width = None
    for i, (w, b) in enumerate(speed.layers):
        ok = w.ndim == 2 and b.shape == (w.shape[0],) and (width is None or w.shape[1] == width)
        ok = ok and 1 <= w.shape[0] <= MAX_LEARNED_WIDTH and w.shape[1] >= 1
        if not ok:
            raise SettingsError(f"LearnedSpeed layer {i}: weights {w.shape} and bias {b.shape}")
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
            raise SettingsError(f"LearnedSpeed layer {i} is not finite")
        width = w.shape[0]
    if width != 1:
        raise SettingsError(f"LearnedSpeed: the last layer must have one output, got {width}")
