"""The robot interface of the control loop, and the dry-run robot.

A :class:`Robot` reads its joint state (with the time it was measured), takes joint velocity
commands, stops, and closes; it is a context manager whose exit always stops it. A simulated
robot (``simulated = True``) runs on simulated time: the loop calls :meth:`Robot.advance` once
per control period instead of sleeping. Shapes: q, q̇ (n,) in rad and rad/s.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from types import TracebackType

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.arm.robot import FloatArray, RobotModel
from lyapunov_policy.errors import LyapunovPolicyError


class RobotBackendError(LyapunovPolicyError, RuntimeError):
    """A robot back end failed: no robot at the address, the robot in error, not homed, a
    missing optional package, a lost connection."""


@dataclass(frozen=True)
class JointState:
    """One measurement of the arm's joints."""

    q: FloatArray  # (n,) rad
    dq: FloatArray  # (n,) rad/s (measured, or the last command where the back end has none)
    stamp: float  # s, the back end's own clock when measured (advances with every new sample)


@dataclass(frozen=True)
class RobotContact:
    """A touching or penetrating contact of a robot part with an obstacle."""

    robot_part: str  # a link name or "payload"
    obstacle: str  # the obstacle's name
    distance: float  # m, <= 0 when touching or penetrating
    time: float  # s, the back end's clock


class Robot(ABC):
    """A velocity-controlled arm (see the module docstring)."""

    model: RobotModel
    simulated: bool = False  # True: runs on simulated time, stepped by advance()

    @abstractmethod
    def read_state(self) -> JointState:
        """The latest joint state."""

    @abstractmethod
    def command_velocity(self, dq: ArrayLike) -> None:
        """Command joint velocities dq (n,), rad/s, held until the next command (a back end with
        a velocity timeout stops by itself when commands stop coming)."""

    @abstractmethod
    def stop(self) -> None:
        """Command zero velocity, then hold (pause) the arm; safe to call more than once."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the back end (disconnect, free the simulator)."""

    def advance(self, dt: float) -> None:  # noqa: B027 - hardware runs on its own
        """Step a simulated robot by dt (s); a real robot runs on its own and ignores it."""

    def error(self) -> str | None:
        """The back end's error message when the robot is in error, else None."""
        return None

    def contacts(self) -> list[RobotContact]:
        """Contacts since the last call (simulators; a real robot reports none)."""
        return []

    def __enter__(self) -> Robot:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        try:
            self.stop()
        finally:
            self.close()


class DryRunRobot(Robot):
    """Connects to nothing: integrates its own commanded velocities from ``start`` (n,) rad,
    clipped to the joint limits, by the loop's period at every :meth:`advance`, so that a dry
    run logs what it would command (it runs at the loop's real-time rate all the same)."""

    def __init__(self, model: RobotModel, start: ArrayLike | None = None) -> None:
        self.model = model
        q0 = model.rest if start is None else np.asarray(start, dtype=np.float64)
        self.q = model.clip(q0.reshape(model.n_joints)).copy()
        self.dq = np.zeros(model.n_joints)
        self.stamp = 0.0  # s of integrated time
        self.stopped = False

    def read_state(self) -> JointState:
        return JointState(self.q.copy(), self.dq.copy(), self.stamp)

    def command_velocity(self, dq: ArrayLike) -> None:
        self.dq = np.asarray(dq, dtype=np.float64).reshape(self.model.n_joints).copy()
        self.stopped = False

    def advance(self, dt: float) -> None:
        self.q = self.model.clip(self.q + self.dq * dt)
        self.stamp += dt

    def stop(self) -> None:
        self.dq = np.zeros(self.model.n_joints)
        self.stopped = True


__all__ = ["DryRunRobot", "JointState", "Robot", "RobotBackendError", "RobotContact"]
