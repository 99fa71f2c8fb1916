"""The default speed profile of every learner, and the settings that override it.

A learned policy keeps the direction of its model and takes the magnitude from a
:class:`~lyapunov_policy.policy.SpeedProfile`. Both learners (the Lyapunov network and SEDS)
choose it the same way: the scene's profile when the demonstrations carry a scene of their
dimension, else a top speed at the 90th percentile of the non-zero demonstrated speeds and a
taper over 5% of the demonstrations' extent (largest side of the data ∪ goal box), with no
per-axis limit. ``max_speed`` / ``taper_radius`` override either.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.policy import SpeedProfile
from lyapunov_policy.policy.speed import MAX_LEARNED_LAYERS, MAX_LEARNED_WIDTH
from lyapunov_policy.settings import Settings


@dataclass(frozen=True)
class SpeedSettings(Settings):
    """Overrides of the default speed profile (:func:`default_speed`)."""

    max_speed: float | None = None  # m/s; None: the scene's velocity limit, else demo speeds
    taper_radius: float | None = None  # m; None: 5% of the scene / demonstration extent
    # learn the speed along the path from the demonstrations (learning.learned_speed)
    learned_speed: bool = False
    learned_speed_hidden: tuple[int, ...] = (32, 32)  # hidden widths of the speed network σ
    learned_speed_steps: int = 1500  # full-batch Adam steps
    learned_speed_lr: float = 1e-2  # Adam learning rate
    learned_speed_floor: float = 0.05  # σ >= this: the speed is > 0 away from the goal
    learned_speed_taper: float = 0.01  # taper radius / extent when taper_radius is None

    def validate(self) -> None:
        self.require(self.max_speed is None or self.max_speed > 0, "max_speed must be > 0 or None")
        self.require(
            self.taper_radius is None or self.taper_radius > 0, "taper_radius must be > 0 or None"
        )
        hidden = self.learned_speed_hidden
        ok = 1 <= len(hidden) <= MAX_LEARNED_LAYERS and all(
            1 <= w <= MAX_LEARNED_WIDTH for w in hidden
        )
        self.require(
            ok,
            f"learned_speed_hidden must be 1 to {MAX_LEARNED_LAYERS} widths in "
            f"[1, {MAX_LEARNED_WIDTH}], got {hidden}",
        )
        self.require(self.learned_speed_steps >= 1, "learned_speed_steps must be >= 1")
        self.positive("learned_speed_lr", "learned_speed_taper")
        self.require(0 < self.learned_speed_floor <= 1, "learned_speed_floor must be in (0, 1]")


def default_speed(
    demos: Demonstrations,
    scene: Any = None,
    max_speed: float | None = None,
    taper_radius: float | None = None,
) -> SpeedProfile:
    """The speed profile of a policy learned from ``demos`` (see the module docstring).

    ``scene``: the parsed scene of the demonstrations (None: none); a scene of another
    dimension than the demonstrations is ignored. ``max_speed`` (m/s) and ``taper_radius`` (m)
    replace the default's values when given.
    """
    if scene is not None and scene.dimension == demos.dimension:
        base = SpeedProfile.for_scene(scene.velocity_limit, scene.scale)
    else:
        speeds = np.linalg.norm(demos.velocities, axis=1)
        speeds = speeds[speeds > 0]
        top = float(np.percentile(speeds, 90)) if speeds.size else 1.0
        lo = np.minimum(demos.positions.min(axis=0), demos.goal)
        hi = np.maximum(demos.positions.max(axis=0), demos.goal)
        base = SpeedProfile(top, 0.05 * float(np.max(hi - lo)), None)
    return SpeedProfile(
        max_speed if max_speed is not None else base.max_speed,
        taper_radius if taper_radius is not None else base.taper_radius,
        base.velocity_limit,
    )
