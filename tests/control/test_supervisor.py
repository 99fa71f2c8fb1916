"""Every stop reason of the supervisor, each with its own test; the robot is left at rest."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from lyapunov_policy.control.loop import run_policy
from lyapunov_policy.control.robot import DryRunRobot, JointState, RobotBackendError
from lyapunov_policy.control.supervisor import StopReason, Supervisor, SupervisorSettings
from tests.control.conftest import start_joints

START = (0.2, 0.05, 0.25)


class RecordingRobot(DryRunRobot):
    """A dry-run robot that records its commands and can fail on demand."""

    def __init__(self, model, start, fail_at=None, error_at=None):
        super().__init__(model, start)
        self.commands, self.stops, self.k = [], 0, 0
        self.fail_at, self.error_at = fail_at, error_at

    def read_state(self):
        self.k += 1
        if self.fail_at is not None and self.k >= self.fail_at:
            raise RobotBackendError("connection lost")
        return super().read_state()

    def error(self):
        return "collision" if self.error_at is not None and self.k >= self.error_at else None

    def command_velocity(self, dq):
        self.commands.append(np.array(dq, dtype=float))
        super().command_velocity(dq)

    def stop(self):
        self.stops += 1
        super().stop()


@pytest.fixture
def sup(arm, shelf):
    return Supervisor(arm, shelf, 0.01, SupervisorSettings(value_window=0.05))


def state(q, stamp=0.0):
    return JointState(np.asarray(q, dtype=float), np.zeros(6), stamp)


def test_joint_limit_one_step_ahead(sup, arm):
    q = start_joints(arm, START)
    q[5] = arm.upper[5] - 0.006  # the tool roll: it does not move the payload centre
    dq = np.zeros(6)
    dq[5] = 0.05  # 0.5 mrad a step: still 5.5 mrad from the limit, outside the 5 mrad margin
    assert sup.check(0, state(q, 0.0), dq, 1.0, 0) is None
    dq[5] = 0.2  # 2 mrad a step: inside the margin one step ahead
    stop = sup.check(1, state(q, 1.0), dq, 1.0, 0)
    assert stop is not None and stop.reason is StopReason.JOINT_LIMIT and "J6" in stop.message


def test_workspace_one_step_ahead(sup, arm, shelf):
    q = start_joints(arm, (0.2, 0.0, 0.29))
    dq = np.linalg.pinv(arm.jacobian(q)[:3]) @ np.array([0.0, 0.0, 4.0])  # 4 cm up per step
    stop = sup.check(0, state(q), dq, 1.0, 0)
    assert stop is not None and stop.reason is StopReason.WORKSPACE


def test_predicted_clearance_below_the_stop_distance(sup, arm, shelf):
    top = shelf.obstacles[0].hull.world_vertices[:, 2].max()
    q = start_joints(arm, (0.3, 0.0, top + 0.015 + 0.03))  # the can 3 cm above the top board
    still = sup.check(0, state(q), np.zeros(6), 1.0, 0)
    assert still is None and sup.last_clearance > 0.005
    dq = np.linalg.pinv(arm.jacobian(q)[:3]) @ np.array([0.0, 0.0, -3.0])  # 3 cm down a step
    stop = sup.check(1, state(q, 1.0), dq, 1.0, 0)
    assert stop is not None and stop.reason is StopReason.CLEARANCE
    assert "shelf_top" in stop.message


def test_value_rising_longer_than_the_window(sup, arm):
    q = start_joints(arm, START)
    stops = [sup.check(k, state(q, k), np.zeros(6), 1.0 + k, 0) for k in range(10)]
    first = next(i for i, s in enumerate(stops) if s is not None)
    assert stops[first].reason is StopReason.VALUE_RISING and first == 6  # 6 rises > 0.05 s


def test_stale_state(sup, arm):
    q = start_joints(arm, START)
    stops = [sup.check(k, state(q, 1.0), np.zeros(6), 1.0, 0) for k in range(8)]
    assert stops[4] is None and stops[5].reason is StopReason.STALE_STATE


def test_missed_deadline_budget(sup, arm):
    q = start_joints(arm, START)
    assert sup.check(0, state(q), np.zeros(6), 1.0, 20) is None
    assert sup.check(1, state(q, 1), np.zeros(6), 1.0, 21).reason is StopReason.MISSED_DEADLINES


def _run(shelf, arm, policy, robot, **kw):
    return run_policy(policy, shelf, robot, rate_hz=100, duration_s=2.0, realtime=False, **kw)


def test_backend_error_stops_and_leaves_the_robot_at_rest(shelf, arm, policy):
    robot = RecordingRobot(arm, start_joints(arm, START), error_at=5)
    res = _run(shelf, arm, policy, robot)
    assert res.stop.reason is StopReason.BACKEND_ERROR and "collision" in res.stop.message
    assert np.all(robot.commands[-1] == 0.0) and robot.stops == 1


def test_backend_exception_is_a_backend_error(shelf, arm, policy):
    robot = RecordingRobot(arm, start_joints(arm, START), fail_at=5)
    res = _run(shelf, arm, policy, robot)
    assert res.stop.reason is StopReason.BACKEND_ERROR and "connection lost" in res.stop.message
    assert np.all(robot.commands[-1] == 0.0) and robot.stops == 1


def test_any_exception_in_the_loop_stops_the_robot(shelf, arm, policy):
    robot = RecordingRobot(arm, start_joints(arm, START))

    def boom(k, t):
        if k == 3:
            raise ZeroDivisionError("bug")

    res = _run(shelf, arm, policy, robot, on_cycle=boom)
    assert res.stop.reason is StopReason.EXCEPTION and "ZeroDivisionError: bug" in res.stop.message
    assert np.all(robot.commands[-1] == 0.0) and robot.stops == 1 and res.cycles == 3


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signals_stop_the_run_and_handlers_are_restored(shelf, arm, policy, sig):
    before = signal.getsignal(sig)
    robot = RecordingRobot(arm, start_joints(arm, START))

    def interrupt(k, t):
        if k == 4:
            os.kill(os.getpid(), sig)

    res = _run(shelf, arm, policy, robot, on_cycle=interrupt)
    assert res.stop.reason is StopReason.SIGNAL and signal.Signals(sig).name in res.stop.message
    assert res.cycles == 5 and np.all(robot.commands[-1] == 0.0) and robot.stops == 1
    assert signal.getsignal(sig) is before


def test_loop_level_joint_limit_stop(shelf, arm, policy):
    q0 = start_joints(arm, START)
    sup = SupervisorSettings(joint_margin=float(np.min(arm.upper - arm.lower)) / 2 - 1e-3)
    res = _run(shelf, arm, policy, RecordingRobot(arm, q0), supervisor=sup)
    assert res.stop.reason is StopReason.JOINT_LIMIT and np.all(res.dq_cmd[-1] == 0.0)
