"""Simulation of the arm in a 3D scene: one entry point for the simulator back ends and tracking.

:func:`simulator` makes a kinematic :class:`~lyapunov_policy.arm.simulator.Simulator` of a
robot in a scene by back-end name (:data:`BACKENDS`). The pieces live one per module, and this
module re-exports them:

* :mod:`~lyapunov_policy.arm.simulator`: the interface (:class:`Simulator`, :class:`SimContact`);
* :mod:`~lyapunov_policy.arm.mujoco`: :class:`MujocoSimulator` (the default, ``mujoco``
  extra) and :func:`build_mjcf`;
* :mod:`~lyapunov_policy.arm.pybullet`: :class:`PybulletSimulator` (the paper's simulator);
* :mod:`~lyapunov_policy.arm.tracker`: :func:`track`, :func:`track_batch` and their settings
  and results, driving the arm with a task-space policy through IK;
* :mod:`~lyapunov_policy.arm.guard`: the :class:`LinkGuard` that keeps the links off the
  obstacles while tracking;
* :mod:`~lyapunov_policy.arm.clearance`: :func:`robot_clearance` (coal), the cross-check of
  the simulators' contacts;
* :mod:`~lyapunov_policy.arm.render`: :func:`render_rollout`, :func:`write_gif`.

:func:`track_batch_moving` is :func:`track_batch` in a scene whose obstacles move: step k at
t = start_time + k·dt, the policy, the link guard and the simulator each put at the obstacles'
state then (docs/modulation.md#moving-obstacles).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.arm.clearance import robot_clearance
from lyapunov_policy.arm.guard import LinkGuard
from lyapunov_policy.arm.mujoco import GL_BACKEND, MujocoSimulator, build_mjcf
from lyapunov_policy.arm.pybullet import PybulletSimulator
from lyapunov_policy.arm.render import render_rollout, write_gif
from lyapunov_policy.arm.robot import RobotModel
from lyapunov_policy.arm.simulator import SimContact, Simulator
from lyapunov_policy.arm.tracker import (
    BatchTrackResult,
    TrackResult,
    TrackSettings,
    _Lockstep,
    track,
    track_batch,
)
from lyapunov_policy.errors import SimulationError
from lyapunov_policy.policy import Policy
from lyapunov_policy.scene.scene import Scene
from lyapunov_policy.settings import build_settings

#: Simulator back ends, by the name :func:`simulator` takes.
BACKENDS = ("mujoco", "pybullet")


def simulator(
    robot: RobotModel, scene: Scene, backend: str = "mujoco", **options: Any
) -> Simulator:
    """A simulator of ``robot`` in ``scene``; ``backend`` is ``"mujoco"`` (default) or
    ``"pybullet"``; ``options`` go to its constructor (``margin``, ``robot_obstacles``,
    ``width``, ``height``, ``camera``). Raises :class:`SimulationError` for another name."""
    if backend == "mujoco":
        return MujocoSimulator(robot, scene, **options)
    if backend == "pybullet":
        if scene.moving:
            raise SimulationError(
                f"scene {scene.name!r} has moving obstacles; the pybullet backend knows static "
                "scenes only (use mujoco)"
            )
        return PybulletSimulator(robot, scene, **options)
    raise SimulationError(
        f"unknown simulator backend {backend!r} (available: {', '.join(BACKENDS)})"
    )


class _MovingLockstep(_Lockstep):
    """The tracker's lockstep runs with the clock of a moving scene: before step k's command
    the policy and the link guard get the obstacles' state at t_k, and the simulator shows
    them at t_k before it judges step k."""

    def __init__(self, start_time: float, *args: Any) -> None:
        self.start_time = start_time  # read by _observe, which __init__ calls
        super().__init__(*args)

    def _observe(self, idx: NDArray[np.intp], k: int) -> None:
        self.sim.set_time(self.start_time + k * self.dt)
        super()._observe(idx, k)

    def _command(self, idx: NDArray[np.intp], k: int) -> tuple[Any, Any]:
        states = self.scene.obstacle_states(self.start_time + k * self.dt)
        set_states = getattr(self.policy, "set_states", None)
        if set_states is not None:
            set_states(states)
        if self.guard is not None:
            self.guard.set_states(states, self.dt)
        return super()._command(idx, k)


def track_batch_moving(
    sim: Simulator,
    policy: Policy,
    starts: ArrayLike,
    settings: TrackSettings | None = None,
    start_time: float = 0.0,
    record: bool = False,
    **overrides: Any,
) -> BatchTrackResult:
    """:func:`track_batch` (no pushes) in a scene whose obstacles move: step k runs at
    t = ``start_time`` + k·dt (s). A policy with ``set_states`` (a
    :class:`~lyapunov_policy.avoidance.modulation.ModulatedPolicy` on ``sim.scene``) is put at
    the obstacles' state then and given its state back afterwards, the link guard guards
    relative to the obstacles' motion, and the simulator moves them (its contacts judge every
    step against the poses then). A scene without motions is :func:`track_batch` exactly.
    Raises :class:`SimulationError` for a modulated policy of another scene, a non-finite
    start time, or a push in the settings."""
    scene = sim.scene
    if not scene.moving:
        return track_batch(sim, policy, starts, settings, record=record, **overrides)
    if not np.isfinite(start_time):
        raise SimulationError(f"track_batch_moving: start_time must be finite, got {start_time}")
    own = getattr(policy, "scene", None)
    if hasattr(policy, "set_states") and own is not scene:
        names = [o.name for o in scene.obstacles]
        if own is None or [o.name for o in own.obstacles] != names:
            raise SimulationError(
                f"track_batch_moving: the policy avoids the obstacles of another scene than the "
                f"simulator's {scene.name!r} ({', '.join(names)})"
            )
    t0 = time.perf_counter()
    s = build_settings(TrackSettings, settings, **overrides)
    if s.perturb_step is not None:
        raise SimulationError("track_batch_moving: pushes (perturb_step) are not supported")
    x0 = np.atleast_2d(np.asarray(starts, dtype=np.float64))
    if x0.ndim != 2 or x0.shape[1] != 3 or policy.dimension != 3 or not np.isfinite(x0).all():
        raise SimulationError(
            f"track_batch_moving needs finite starts (B, 3) and a 3D policy, got starts "
            f"{np.shape(starts)} and a {policy.dimension}D policy"
        )
    before = getattr(policy, "obstacle_states", None)
    try:
        runs = _MovingLockstep(float(start_time), sim, policy, s, x0, None, False, record)
        k = 0
        while k < runs.steps and not runs.done.all():
            runs.advance(k)
            k += 1
    finally:
        if before is not None:
            policy.set_states(before)  # type: ignore[attr-defined]
    return runs.result(time.perf_counter() - t0)


__all__ = [
    "BACKENDS",
    "GL_BACKEND",
    "BatchTrackResult",
    "LinkGuard",
    "MujocoSimulator",
    "PybulletSimulator",
    "SimContact",
    "SimulationError",
    "Simulator",
    "TrackResult",
    "TrackSettings",
    "build_mjcf",
    "render_rollout",
    "robot_clearance",
    "simulator",
    "track",
    "track_batch",
    "track_batch_moving",
    "write_gif",
]
