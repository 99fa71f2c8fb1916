"""The simplest stable policy, :class:`AttractorPolicy`: the reference for tests and benchmarks."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.numerics import unit_rows
from lyapunov_policy.policy.checks import FloatArray, config_goal
from lyapunov_policy.policy.contract import Policy
from lyapunov_policy.policy.speed import SpeedProfile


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
        return self.speed.apply(unit_rows(self.goal - x), x, self.goal)

    def batch_value(self, x: FloatArray) -> FloatArray:
        return np.sum((x - self.goal) ** 2, axis=1)

    def state(self) -> tuple[dict[str, FloatArray], dict[str, Any]]:
        return {"goal": self.goal}, {"speed": self.speed.to_config()}

    @classmethod
    def from_state(cls, tensors: dict[str, FloatArray], config: dict[str, Any]) -> Policy:
        goal = config_goal(tensors)
        return cls(goal, SpeedProfile.from_config(config.get("speed"), goal.size))
