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
"""

from __future__ import annotations

from typing import Any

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
    track,
    track_batch,
)
from lyapunov_policy.errors import SimulationError
from lyapunov_policy.scene.scene import Scene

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
        return PybulletSimulator(robot, scene, **options)
    raise SimulationError(
        f"unknown simulator backend {backend!r} (available: {', '.join(BACKENDS)})"
    )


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
    "write_gif",
]
