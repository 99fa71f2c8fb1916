"""Joint-space demonstrations for every reachable start, planned in parallel (one planner per
worker process)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.arm.robot import RobotModel
from lyapunov_policy.arm.trajopt import (
    ArmPlanner,
    ArmTrajOptResult,
    ArmTrajOptSettings,
    ArmVerification,
    FloatArray,
    arm_demonstrations,
    reachable_starts,
)
from lyapunov_policy.demos.collect import select_starts
from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.errors import SceneError
from lyapunov_policy.parallel import default_chunk_size, run_parallel
from lyapunov_policy.scene.scene import Scene, parse_scene
from lyapunov_policy.settings import build_settings


def _worker_planner(
    source: str, where: str, robot: RobotModel, settings: ArmTrajOptSettings
) -> ArmPlanner:
    """The planner of a worker process (the runner's ``init``), rebuilt from the scene TOML."""
    return ArmPlanner(parse_scene(source, where), robot, settings)


def _plan_one(planner: ArmPlanner, start: FloatArray) -> ArmTrajOptResult:
    """Plan from ``start``; an exception becomes a failed result (one bad start never ends a
    collection)."""
    try:
        return planner.plan(start)
    except Exception as exc:  # recorded as a failure with its message
        n, N = planner.robot.n_joints, planner.N
        nan = np.full((N + 1, 3), np.nan)
        msg = f"Error: {type(exc).__name__}: {exc}"
        return ArmTrajOptResult(
            np.asarray(start, dtype=np.float64),
            np.full((N + 1, n), np.nan),
            nan,
            nan,
            float("nan"),
            msg,
            False,
            ArmVerification(False, -np.inf, msg),
            0.0,
            0.0,
        )


@dataclass(frozen=True, eq=False)
class ArmCollection:
    """Outcome of :func:`collect_arm`."""

    results: list[ArmTrajOptResult]  # one per start, in order
    demonstrations: Demonstrations | None  # the successful ones (None: none succeeded)
    joints: FloatArray  # (M, n) rad, stacked like demonstrations.positions
    wall_time: float  # s
    workers: int

    @property
    def n_success(self) -> int:
        return sum(r.success for r in self.results)


def collect_arm(
    scene: Scene,
    robot: RobotModel,
    starts: ArrayLike | None = None,
    limit: int | None = None,
    workers: int = 1,
    settings: ArmTrajOptSettings | None = None,
    **overrides: Any,
) -> ArmCollection:
    """Joint-space demonstrations from ``starts`` (K, 3) (default: :func:`reachable_starts`),
    thinned to ``limit`` evenly spread ones, on ``workers`` processes
    (:func:`~lyapunov_policy.parallel.run_parallel`: a ``spawn`` pool, one :class:`ArmPlanner`
    per process, rebuilt from the scene TOML); results in the order of the starts."""
    s = build_settings(ArmTrajOptSettings, settings, **overrides)
    t0 = time.perf_counter()
    x = reachable_starts(scene, robot)[0] if starts is None else starts
    x = select_starts(scene, x, limit)
    if workers > 1 and not scene.source:
        raise SceneError(f"scene {scene.name!r} has no TOML source for the workers")
    results = run_parallel(
        _worker_planner,
        (scene.source, scene.path or scene.name, robot, s),
        _plan_one,
        list(x),  # (3,) rows
        workers=workers,
        chunk_size=default_chunk_size(len(x), workers, max_size=8),
        state=ArmPlanner(scene, robot, s) if workers <= 1 else None,
    )
    good = [r for r in results if r.success]
    if good:
        demos, joints = arm_demonstrations(results, scene, robot)
    else:
        demos, joints = None, np.zeros((0, robot.n_joints))
    return ArmCollection(results, demos, joints, time.perf_counter() - t0, max(1, workers))


__all__ = ["ArmCollection", "collect_arm"]
