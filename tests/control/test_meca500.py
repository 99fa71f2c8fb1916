"""The Meca500 back end against the loopback protocol peer (tests/control/fake_meca500.py).

These are protocol tests, not hardware tests: mecademicpy talks to a fake controller on
127.0.0.1 that answers the commands it sends; nothing here shows how a real arm moves.
"""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from lyapunov_policy.control.loop import run_policy
from lyapunov_policy.control.meca500 import Meca500Robot
from lyapunov_policy.control.robot import RobotBackendError
from lyapunov_policy.control.supervisor import StopReason, SupervisorSettings
from tests.control.conftest import start_joints
from tests.control.fake_meca500 import FakeMeca500

# These tests are about the protocol, not timing: a loaded machine must not stop them early.
PATIENT = SupervisorSettings(missed_deadline_budget=10**6)


@pytest.fixture
def start_deg(arm):
    return np.degrees(start_joints(arm, (0.2, 0.05, 0.25)))


def test_connect_activates_homes_and_sets_the_watchdog(arm):
    with FakeMeca500() as fake:
        robot = Meca500Robot(arm, fake.address, vel_timeout=0.08, joint_vel_limit=40.0)
        with robot:
            time.sleep(0.05)  # the client sends asynchronously
            assert fake.activated and fake.homed
            assert fake.vel_timeout == 0.08 and fake.vel_limit == 40.0
            s = robot.read_state()
            assert s.q.shape == (6,) and s.stamp > 0
        assert fake.paused and not fake.activated  # stop paused, close deactivated
    order = [c for c in fake.received if c in ("ActivateRobot", "Home", "SetVelTimeout")]
    assert order == ["ActivateRobot", "Home", "SetVelTimeout"]


def test_streamed_velocities_move_the_joints_and_the_timeout_stops_them(arm):
    with FakeMeca500() as fake, Meca500Robot(arm, fake.address, vel_timeout=0.05) as robot:
        robot.command_velocity(np.radians([20.0, 0, 0, 0, 0, 0]))
        time.sleep(0.25)  # one command, then silence: the robot's watchdog stops it
        moved = fake.joints_deg()[0]
        time.sleep(0.1)
        assert 0.3 < moved < 3.0  # about 20 deg/s for the 0.05 s timeout, not 0.25 s
        assert fake.joints_deg()[0] == moved and fake.watchdog_stops >= 1
        assert np.degrees(robot.read_state().q[0]) == pytest.approx(moved, abs=1e-3)


def test_the_loop_streams_and_an_injected_error_stops_it(arm, shelf, policy, start_deg):
    with FakeMeca500(start_deg=start_deg) as fake:
        with Meca500Robot(arm, fake.address) as robot:

            def collide(k, t):
                if k == 15:
                    fake.inject_error()

            res = run_policy(
                policy, shelf, robot, rate_hz=100, duration_s=2.0, on_cycle=collide,
                supervisor=PATIENT,
            )  # fmt: skip
        assert res.stop is not None and res.stop.reason is StopReason.BACKEND_ERROR
        assert "3041" in res.stop.message or "error" in res.stop.message
        assert fake.received.count("MoveJointsVel") >= 10
        assert np.abs(fake.joints_deg() - start_deg).max() > 0.1  # it did move
        assert np.all(fake.v == 0.0) and fake.paused


def test_reset_error_lets_motion_resume(arm):
    with FakeMeca500() as fake, Meca500Robot(arm, fake.address) as robot:
        time.sleep(0.05)
        fake.inject_error()
        time.sleep(0.05)
        assert robot.error() is not None
        robot.reset_error()
        time.sleep(0.05)
        assert robot.error() is None and "ResetError" in fake.received


def test_a_stalled_stream_is_a_stale_state_stop(arm, shelf, policy, start_deg):
    with FakeMeca500(start_deg=start_deg) as fake, Meca500Robot(arm, fake.address) as robot:

        def stall(k, t):
            if k == 5:
                fake.freeze()

        res = run_policy(
            policy, shelf, robot, rate_hz=100, duration_s=2.0, on_cycle=stall, supervisor=PATIENT
        )
    assert res.stop is not None and res.stop.reason is StopReason.STALE_STATE


def test_a_robot_in_error_is_refused_unless_reset(arm):
    with FakeMeca500(error=True) as fake:
        with pytest.raises(RobotBackendError, match="is in error"):
            Meca500Robot(arm, fake.address)
    with FakeMeca500(error=True) as fake, Meca500Robot(arm, fake.address, reset_error=True):
        time.sleep(0.05)
        assert fake.error_code == 0 and fake.activated


def test_an_unhomed_robot_is_refused_without_home(arm):
    with FakeMeca500(homed=False) as fake:
        with pytest.raises(RobotBackendError, match="not homed"):
            Meca500Robot(arm, fake.address, home=False)


def test_no_robot_at_the_address(arm):
    with socket.socket() as s:  # a port that nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(RobotBackendError, match="no Meca500 at"):
        Meca500Robot(arm, f"127.0.0.1:{port}", connect_timeout=0.3)
