"""The speed profile: how a policy turns a unit direction into a velocity."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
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
        try:
            return cls(max_speed, taper, limits)
        except SettingsError as exc:
            raise ModelFileError(f"config field {field!r}: {exc}") from None
