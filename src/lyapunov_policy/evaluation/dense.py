"""The dense check: rollouts with avoidance from every free point of a dense regular grid.

:func:`dense_grid_step` picks a grid step with at least ``n_min`` free starts,
:func:`dense_free_starts` returns those starts, and :func:`dense_check` rolls a policy out with
obstacle avoidance from them and counts reached / collided / stuck / left the limits
(:class:`DenseCheck`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.avoidance.modulation import ModulatedPolicy
from lyapunov_policy.evaluation.rollout import rollout
from lyapunov_policy.policy import Policy
from lyapunov_policy.scene.scene import Scene
from lyapunov_policy.settings import settings_dict

FloatArray = NDArray[np.float64]


def dense_grid_step(scene: Scene, n_min: int = 10_000) -> float:
    """The step (m) of a regular grid with at least ``n_min`` free starts in ``scene``.

    Starts from the scene's dense start grid step (``evaluation.dense_grid_step``, else
    ``grid_step / 3``) and shrinks it by the d-th root of the shortfall (times 0.99) until
    :meth:`Scene.valid_starts` — grid points inside the limits, at least d_safe from every
    obstacle and farther than the goal tolerance from the goal — counts at least ``n_min``.
    Deterministic: the same scene and ``n_min`` give the same step.
    """
    if n_min < 1:
        raise ValueError(f"dense_grid_step: n_min must be >= 1, got {n_min}")
    ev = scene.evaluation
    step = float(ev.dense_grid_step or scene.demonstrations.grid_step / 3.0)
    for _ in range(60):
        count = len(scene.valid_starts(step))
        if count >= n_min:
            return step
        shrink = (max(count, 1) / n_min) ** (1.0 / scene.dimension)
        step *= min(shrink, 1.0) * 0.99
    raise ValueError(
        f"dense_grid_step: scene {scene.name!r} has fewer than {n_min} free grid points even "
        f"at step {step:.3g} m (is its free space empty?)"
    )


def dense_free_starts(scene: Scene, n_min: int = 10_000) -> FloatArray:
    """(N, d) free starts, N ≥ ``n_min``, on the regular grid of :func:`dense_grid_step`."""
    return scene.valid_starts(dense_grid_step(scene, n_min))


@dataclass
class DenseCheck:
    """:func:`dense_check`: rollouts with avoidance from a dense grid of free starts."""

    scene: str
    step: float  # m, grid step of the starts
    runs: int  # number of starts
    reached: int  # runs within the goal tolerance by the last step
    collided: int  # runs whose signed distance to some obstacle went below 0
    stuck: int  # runs that had not reached the goal after ``steps`` steps
    left_limits: int  # runs that left the workspace box
    diverged: int  # runs stopped on a non-finite velocity
    closest: float  # m, smallest signed distance of any run to any obstacle
    median_time: float  # s, median time to reach the goal (NaN: none reached)
    dt: float  # s
    steps: int  # step budget of each run
    wall_time: float  # s
    modulation: dict[str, Any] = field(default_factory=dict)  # settings of the avoidance

    @property
    def passed(self) -> bool:
        """Every run reached the goal, none collided, none left the limits."""
        return self.reached == self.runs and self.collided == 0 and self.left_limits == 0

    def as_dict(self) -> dict[str, Any]:
        return {
            "scene": self.scene,
            "step": self.step,
            "runs": self.runs,
            "reached": self.reached,
            "collided": self.collided,
            "stuck": self.stuck,
            "left_limits": self.left_limits,
            "diverged": self.diverged,
            "closest": self.closest,
            "median_time_s": self.median_time,
            "dt": self.dt,
            "steps": self.steps,
            "wall_time_s": self.wall_time,
            "passed": self.passed,
            "modulation": self.modulation,
        }


def dense_check(
    policy: Policy,
    scene: Scene,
    n_min: int = 10_000,
    modulation: dict[str, Any] | None = None,
    steps: int | None = None,
) -> DenseCheck:
    """Roll ``policy`` out with obstacle avoidance from ≥ ``n_min`` dense free starts
    (:func:`dense_free_starts`) and count reached / collided / stuck / left the limits.

    ``policy`` is wrapped in :class:`~lyapunov_policy.avoidance.modulation.ModulatedPolicy` with the
    ``modulation`` settings unless it already is one (then ``modulation`` must be empty).
    ``steps`` defaults to the scene's; dt and the tolerance are the scene's. In a scene with
    moving obstacles the starts are those free at t = 0 and collisions are judged at every
    step against the obstacles' poses then (:func:`~lyapunov_policy.evaluation.rollout.rollout`).
    """
    if isinstance(policy, ModulatedPolicy):
        if modulation:
            raise ValueError("dense_check: the policy is already modulated; pass no modulation")
        modulated = policy
    else:
        modulated = ModulatedPolicy(policy, scene, **dict(modulation or {}))
    at_start = scene.at(0.0)  # moving obstacles: the starts are free at t = 0
    step = dense_grid_step(at_start, n_min)
    starts = at_start.valid_starts(step)
    t0 = time.perf_counter()
    ro = rollout(modulated, scene, starts, steps=steps, record=False, track_value=False)
    wall = time.perf_counter() - t0
    times = ro.reached_time
    return DenseCheck(
        scene=scene.name,
        step=step,
        runs=len(ro),
        reached=int(ro.reached.sum()),
        collided=int(ro.collided().sum()),
        stuck=int(ro.stuck.sum()),
        left_limits=int(ro.position_violation.sum()),
        diverged=int(ro.diverged.sum()),
        closest=float(ro.closest.min(initial=np.inf)),
        median_time=float(np.median(times[ro.reached])) if ro.reached.any() else math.nan,
        dt=ro.dt,
        steps=ro.steps,
        wall_time=wall,
        modulation=settings_dict(modulated.settings),
    )


__all__ = ["DenseCheck", "dense_check", "dense_free_starts", "dense_grid_step"]
