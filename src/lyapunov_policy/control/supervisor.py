"""The safety supervisor of the control loop: when to stop the robot, and why.

Every cycle :meth:`Supervisor.check` looks one control period ahead, at q + q̇·dt for the
joint velocities about to be commanded, and returns a :class:`Stop` (a :class:`StopReason` and
a message) when the arm is about to leave its joint limits or the payload the workspace, when
any link or the payload would come closer than ``stop_distance`` to an obstacle, when V has
risen for longer than ``value_window``, when the state has not been refreshed for
``max_stale_cycles`` cycles, or when more than ``missed_deadline_budget`` deadlines were
missed. Back-end errors, signals (SIGINT, SIGTERM, caught by :meth:`Supervisor.signals` during
a run) and exceptions are turned into stops by the loop
(:func:`~lyapunov_policy.control.loop.run_policy`), which always commands zero velocity and
stops the robot on its way out.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from enum import Enum
from types import FrameType

import numpy as np

from lyapunov_policy.arm.clearance import RobotClearance
from lyapunov_policy.arm.robot import FloatArray, RobotModel
from lyapunov_policy.control.robot import JointState
from lyapunov_policy.scene.scene import Scene
from lyapunov_policy.settings import Settings


class StopReason(str, Enum):
    """Why the supervisor (or the loop) stopped the robot."""

    JOINT_LIMIT = "joint_limit"  # a joint about to leave its limits (one step ahead)
    WORKSPACE = "workspace"  # the payload about to leave the scene's box (one step ahead)
    CLEARANCE = "clearance"  # a link or the payload about to come closer than stop_distance
    VALUE_RISING = "value_rising"  # V rose for longer than value_window
    STALE_STATE = "stale_state"  # no new joint state for max_stale_cycles cycles
    MISSED_DEADLINES = "missed_deadlines"  # more missed deadlines than the budget
    BACKEND_ERROR = "backend_error"  # the robot reported an error or its back end failed
    SIGNAL = "signal"  # SIGINT or SIGTERM
    EXCEPTION = "exception"  # any other exception in the loop


@dataclass(frozen=True)
class Stop:
    """A stop: why, in words, and at which cycle."""

    reason: StopReason
    message: str
    cycle: int


@dataclass(frozen=True)
class SupervisorSettings(Settings):
    """When :class:`Supervisor` stops the robot."""

    joint_margin: float = 0.005  # rad kept inside every joint limit (predicted one step ahead)
    workspace_margin: float = 0.02  # m the payload may go beyond the scene's box
    stop_distance: float = 0.001  # m: a predicted link/payload clearance below this stops
    check_clearance: bool = True  # predict the clearance every cycle (coal, ~1 ms)
    value_window: float | None = 1.0  # s of V rising in a row that stops; None: never
    value_tolerance: float = 1e-9  # a rise of V by more than this (relative) counts as rising
    max_stale_cycles: int = 5  # cycles without a new joint state that stop
    missed_deadline_budget: int = 20  # missed deadlines allowed in a run

    def validate(self) -> None:
        self.positive("joint_margin", "workspace_margin", "stop_distance", allow_zero=True)
        self.positive("value_window", allow_none=True)
        self.positive("value_tolerance", allow_zero=True)
        self.require(self.max_stale_cycles >= 1, "max_stale_cycles must be >= 1")
        self.require(self.missed_deadline_budget >= 0, "missed_deadline_budget must be >= 0")


class Supervisor:
    """Checks each cycle of a run of ``model`` in ``scene`` at control period ``dt`` (s)."""

    def __init__(
        self, model: RobotModel, scene: Scene, dt: float, settings: SupervisorSettings | None = None
    ) -> None:
        self.model, self.scene, self.dt = model, scene, float(dt)
        self.s = settings or SupervisorSettings()
        self.clearance = RobotClearance(model, scene) if self.s.check_clearance else None
        self.requested: Stop | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the previous run."""
        self.last_stamp: float | None = None
        self.stale = 0
        self.last_value: float | None = None
        self.rising = 0
        self.requested = None
        self.last_clearance = np.inf  # m, at the measured q (the latest check)

    def request(self, reason: StopReason, message: str, cycle: int = -1) -> None:
        """Ask for a stop at the next check (a signal handler, another thread)."""
        if self.requested is None:
            self.requested = Stop(reason, message, cycle)

    def check(
        self, cycle: int, state: JointState, dq: FloatArray, value: float, missed: int
    ) -> Stop | None:
        """The stop for cycle ``cycle`` with measured ``state``, the joint velocities ``dq``
        (n,) rad/s about to be commanded, V at the measured payload position and the number
        of deadlines ``missed`` so far; None: carry on."""
        s, m = self.s, self.model
        if self.requested is not None:
            return Stop(self.requested.reason, self.requested.message, cycle)
        if self.last_stamp is not None and state.stamp <= self.last_stamp:
            self.stale += 1
            if self.stale >= s.max_stale_cycles:
                return Stop(
                    StopReason.STALE_STATE,
                    f"no new joint state for {self.stale} cycles (last at {state.stamp:.6g} s)",
                    cycle,
                )
        else:
            self.stale = 0
        self.last_stamp = state.stamp
        if missed > s.missed_deadline_budget:
            return Stop(
                StopReason.MISSED_DEADLINES,
                f"{missed} missed deadlines (budget {s.missed_deadline_budget}): the machine "
                f"cannot hold {1.0 / self.dt:.4g} Hz",
                cycle,
            )
        q_next = state.q + dq * self.dt  # (n,) one step ahead
        lo, hi = m.lower + s.joint_margin, m.upper - s.joint_margin
        out = np.flatnonzero(((q_next < lo) & (dq < 0)) | ((q_next > hi) & (dq > 0)))
        if out.size:
            j = int(out[0])
            return Stop(
                StopReason.JOINT_LIMIT,
                f"joint {m.joints[j].name} would reach {q_next[j]:.4f} rad, limits "
                f"[{m.lower[j]:.4f}, {m.upper[j]:.4f}] less {s.joint_margin} rad",
                cycle,
            )
        p_next = m.payload_position(q_next)  # (3,) m
        box_lo = self.scene.lower - s.workspace_margin
        box_hi = self.scene.upper + s.workspace_margin
        if np.any(p_next < box_lo) or np.any(p_next > box_hi):
            return Stop(
                StopReason.WORKSPACE,
                f"the payload would reach {np.round(p_next, 4).tolist()} m, outside the "
                f"workspace {np.round(box_lo, 4).tolist()}..{np.round(box_hi, 4).tolist()} m",
                cycle,
            )
        stop = self._clearance(cycle, state.q, q_next)
        if stop is not None:
            return stop
        return self._value(cycle, value)

    def _clearance(self, cycle: int, q: FloatArray, q_next: FloatArray) -> Stop | None:
        if self.clearance is None:
            return None
        d, _ = self.clearance.below(np.stack([q, q_next]), self.s.stop_distance + 0.02)
        self.last_clearance = float(d[0].min())  # (K, J) at the measured q
        ahead = d[1]  # (K, J) one step ahead
        if ahead.min() < self.s.stop_distance:
            k, j = np.unravel_index(int(np.argmin(ahead)), ahead.shape)
            part = self.clearance.names[k]
            return Stop(
                StopReason.CLEARANCE,
                f"{part} would come {ahead[k, j] * 1e3:.2f} mm from "
                f"{self.scene.obstacles[j].name} (stop distance "
                f"{self.s.stop_distance * 1e3:.2f} mm)",
                cycle,
            )
        return None

    def _value(self, cycle: int, value: float) -> Stop | None:
        s = self.s
        last, self.last_value = self.last_value, value
        if s.value_window is None or last is None:
            return None
        if value > last + s.value_tolerance * max(abs(last), 1e-12):
            self.rising += 1
        else:
            self.rising = 0
        if self.rising * self.dt > s.value_window:
            return Stop(
                StopReason.VALUE_RISING,
                f"V rose for {self.rising} cycles in a row ({self.rising * self.dt:.3g} s > "
                f"{s.value_window} s), now {value:.4g}",
                cycle,
            )
        return None

    @contextmanager
    def signals(self) -> Iterator[None]:
        """SIGINT and SIGTERM request a stop while inside (main thread only); the previous
        handlers are restored on the way out."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return

        def handler(signum: int, frame: FrameType | None) -> None:
            self.request(StopReason.SIGNAL, f"received {signal.Signals(signum).name}")

        old = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        finally:
            for sig, h in old.items():
                signal.signal(sig, h)


__all__ = ["Stop", "StopReason", "Supervisor", "SupervisorSettings"]
