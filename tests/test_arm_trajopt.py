"""Joint-space trajectory optimization for the Meca500 on the shelf: feasibility, the link
clearance constraints (a planted case where only a link would collide), storage."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from lyapunov_policy import SceneError, load_demonstrations, load_scene, parse_scene
from lyapunov_policy.arm_trajopt import (
    ArmPlanner,
    arm_demonstrations,
    arm_trajopt_settings,
    save_arm_demonstrations,
)
from lyapunov_policy.robot import meca500
from lyapunov_policy.trajopt import StartError

N = 20  # via points: small problems keep the tests fast
# A small lamp that link 3 (the elbow) sweeps through on the payload-only path from START.
LAMP = """
[[obstacles]]
name = "lamp"
box = { center = [0.16, -0.02, 0.29], size = [0.02, 0.02, 0.02] }
"""
START = np.array([0.2, -0.1, 0.28])


@pytest.fixture(scope="module")
def planner() -> ArmPlanner:
    return ArmPlanner(load_scene("shelf"), meca500(), arm_trajopt_settings(via_points=N))


def _sim_contacts(scene, robot, joints, samples=3):
    from lyapunov_policy.sim import MujocoSimulator

    sim = MujocoSimulator(robot, scene)
    t = np.linspace(0.0, 1.0, samples + 1)[:-1]
    found = set()
    for a, b in itertools.pairwise(joints):
        for ti in t:
            sim.set_joints(robot.clip(a + ti * (b - a)))
            found |= {(c.robot_part, c.obstacle) for c in sim.contacts()}
    return found


def test_plans_reach_the_goal_within_limits(planner, tmp_path) -> None:
    scene, robot = planner.scene, planner.robot
    starts = [START, np.array([0.3, 0.06, 0.26])]
    results = [planner.plan(x) for x in starts]
    for x, res in zip(starts, results, strict=True):
        assert res.success, (res.status, res.verification.message)
        q = res.joints
        assert q.shape == (N + 1, 6)
        np.testing.assert_allclose(res.positions, robot.payload_position(q), atol=1e-12)
        np.testing.assert_allclose(res.positions[0], x, atol=1e-6)
        np.testing.assert_allclose(res.positions[-1], scene.goal, atol=1e-5)
        assert np.all(q >= robot.lower - 1e-9) and np.all(q <= robot.upper + 1e-9)
        assert np.all(np.abs(res.joint_velocities) <= robot.max_speed * (1 + 1e-6))
        rot = robot.flange(q)[:, :3, :3]
        np.testing.assert_allclose(rot, np.broadcast_to(np.eye(3), rot.shape), atol=1e-4)
        np.testing.assert_allclose(res.velocities[:-1], np.diff(res.positions, axis=0) / res.dt)
        # Every link and the payload keep d_safe (coal, via points and sub-samples).
        assert res.verification.min_distance >= scene.safety_distance - 1e-6
    # MuJoCo's own collision detection agrees: no contact anywhere along the first plan.
    assert _sim_contacts(scene, robot, results[0].joints) == set()
    demos, joints = arm_demonstrations(results, scene, robot)
    assert demos.n_trajectories == 2 and joints.shape == (2 * (N + 1), 6)
    assert demos.metadata["robot"] == "meca500" and demos.metadata["failed_starts"] == []
    path = save_arm_demonstrations(tmp_path / "shelf.npz", demos, joints)
    loaded = load_demonstrations(path)
    np.testing.assert_array_equal(loaded.positions, demos.positions)
    with np.load(path) as f:
        np.testing.assert_array_equal(f["joints"], joints)


def test_link_clearance_is_enforced_where_only_a_link_would_collide() -> None:
    robot = meca500()
    scene = parse_scene(load_scene("shelf").source + LAMP, "shelf+lamp")
    lamp = len(scene.obstacles) - 1
    planner = ArmPlanner(scene, robot, arm_trajopt_settings(via_points=N))
    init = planner.initial_guess(START)
    assert init is not None
    guess = init[0]
    d_guess = planner.clearance(guess)[:, :, lamp]  # (N+1, hulls)
    # The payload-only path is clear for the payload but drives the elbow into the lamp.
    assert d_guess[:, -1].min() > scene.safety_distance
    assert d_guess.min() < 0.0
    assert ("link3", "lamp") in _sim_contacts(scene, robot, guess)
    res = planner.plan(START)
    assert res.success, (res.status, res.verification.message)
    assert planner.clearance(res.joints).min() >= scene.safety_distance - 1e-6
    assert _sim_contacts(scene, robot, res.joints) == set()


def test_bad_input(planner) -> None:
    with pytest.raises(SceneError, match="3D"):
        ArmPlanner(load_scene("hallway"), meca500())
    with pytest.raises(StartError, match="reach"):
        planner.plan([0.09, 0.0, 0.07])
    with pytest.raises(StartError):
        planner.plan([0.3, 0.0, 0.17])  # inside the top board
    with pytest.raises(TypeError, match="unknown"):
        arm_trajopt_settings(via_point=3)
    with pytest.raises(SceneError, match="joints"):
        save_arm_demonstrations("unused.npz", _tiny_demos(), np.zeros((3, 6)))


def _tiny_demos():
    from lyapunov_policy import Demonstrations

    p = np.array([[0.2, 0.0, 0.2], [0.3, 0.0, 0.1]])
    return Demonstrations.from_trajectories([(p, np.zeros_like(p))], p[-1], 0.1)


def test_parallel_collection_matches_serial() -> None:
    from lyapunov_policy.arm_trajopt import collect_arm

    scene, robot = load_scene("shelf"), meca500()
    starts = np.array([[0.14, 0.14, 0.2], [0.22, 0.06, 0.22]])
    serial = collect_arm(scene, robot, starts, workers=1, via_points=10)
    parallel = collect_arm(scene, robot, starts, workers=2, via_points=10)
    assert serial.n_success == parallel.n_success == 2
    assert serial.demonstrations is not None and parallel.demonstrations is not None
    np.testing.assert_allclose(
        parallel.demonstrations.positions, serial.demonstrations.positions, atol=1e-9
    )
    np.testing.assert_allclose(parallel.joints, serial.joints, atol=1e-9)
