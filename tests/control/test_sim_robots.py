"""The loop on the simulated robots with dynamics: MuJoCo on the shelf end to end, PyBullet."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy.control.loop import run_policy
from lyapunov_policy.control.mujoco_robot import MujocoRobot
from lyapunov_policy.control.pybullet_robot import PybulletRobot
from lyapunov_policy.experiments.reproduce_arm import random_shelf_starts
from tests.control.conftest import start_joints


@pytest.fixture(scope="module")
def starts(shelf, arm):
    return random_shelf_starts(shelf, arm, 3, seed=3)


def _run(policy, shelf, robot, **kw):
    return run_policy(policy, shelf, robot, rate_hz=100, duration_s=6.0, **kw)


def test_mujoco_reaches_the_goal_from_random_starts_without_contact(shelf, arm, policy, starts):
    for x0 in starts:
        with MujocoRobot(arm, shelf, start=start_joints(arm, x0)) as robot:
            res = _run(policy, shelf, robot)
            final = robot.payload_position()
        assert res.status == "reached", (x0, res.summary())
        assert res.summary()["contacts"] == 0 and res.min_clearance > 0.0
        assert np.linalg.norm(final - shelf.goal) <= shelf.evaluation.tolerance + 1e-3
        lag = np.abs(res.dq[1:] - res.dq_cmd[:-1]).max()
        assert lag > 1e-3  # a servo with dynamics, not a kinematic copy of the command


def test_mujoco_holds_still_without_commands(shelf, arm):
    q0 = start_joints(arm, (0.2, 0.05, 0.25))
    with MujocoRobot(arm, shelf, start=q0) as robot:
        robot.advance(1.0)
        assert np.abs(robot.read_state().q - q0).max() < 1e-4  # gravity is compensated


def test_mujoco_recovers_from_a_push_applied_as_a_force(shelf, arm, policy):
    q0 = start_joints(arm, (0.2, 0.05, 0.25))
    with MujocoRobot(arm, shelf, start=q0) as robot:

        def push(k, t):
            if k == 30:
                robot.push([0.0, 15.0, 15.0], 0.1)  # N, for 0.1 s, at the payload

        res = _run(policy, shelf, robot, on_cycle=push)
    away = np.linalg.norm(res.payload - shelf.goal, axis=1)
    assert np.any(np.diff(away[30:45]) > 1e-3)  # the push moved the payload away from the goal
    assert res.status == "reached" and res.summary()["contacts"] == 0


def test_mujoco_reports_contacts_when_driven_into_the_shelf(shelf, arm):
    top = shelf.obstacles[0].hull.world_vertices[:, 2].max()
    q0 = start_joints(arm, (0.3, 0.0, top + 0.02))
    with MujocoRobot(arm, shelf, start=q0) as robot:
        for _ in range(50):
            q = robot.read_state().q
            robot.command_velocity(np.linalg.pinv(arm.jacobian(q)[:3]) @ [0.0, 0.0, -0.1])
            robot.advance(0.01)
        found = robot.contacts()
        z = robot.payload_position()[2]
    assert any(c.obstacle == "shelf_top" for c in found)
    assert z > top  # the board stopped the arm: no passing through


def test_pybullet_smoke(shelf, arm, policy):
    q0 = start_joints(arm, (0.2, 0.05, 0.25))
    with PybulletRobot(arm, shelf, start=q0) as robot:
        res = _run(policy, shelf, robot)
    assert res.status == "reached" and res.summary()["contacts"] == 0
