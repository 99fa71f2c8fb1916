"""The IK back ends (lyapunov_policy.arm.ik_backends): builtin, mink (MuJoCo), pink (Pinocchio).

Each reaches FK targets on the Meca500 and the Panda, respects the joint limits and speeds,
lands in the same solution family as the builtin from the same seed, and a missing library
gives an error naming the package to install.
"""

from __future__ import annotations

import copy
import sys

import numpy as np
import pytest

from lyapunov_policy import load_scene
from lyapunov_policy.arm.ik_backends import (
    IK_BACKENDS,
    ik_backend,
    mink_model,
    pink_model,
)
from lyapunov_policy.arm.meca500 import meca500
from lyapunov_policy.errors import RobotError, SettingsError

LIBRARIES = ("mink", "pink")


@pytest.fixture(scope="module")
def arms():
    pytest.importorskip("pybullet_data")
    from lyapunov_policy.arm.from_scene import robot_from_scene

    return {"meca500": meca500(), "panda": robot_from_scene(load_scene("panda-shelf"))}


def _library(name: str) -> None:
    pytest.importorskip({"mink": "mink", "pink": "pink"}[name])


def _near_targets(robot, count: int, seed: int, spread: float = 0.3):
    """Configurations near rest (within the limits), their flange rotations and payload centres,
    and seeds 0.15 rad away from them."""
    rng = np.random.default_rng(seed)
    span = robot.upper - robot.lower
    qt = robot.clip(robot.rest + rng.uniform(-spread, spread, (count, robot.n_joints)) * span / 2)
    seeds = robot.clip(qt + rng.uniform(-0.15, 0.15, qt.shape))
    return qt, robot.payload_position(qt), seeds


@pytest.mark.parametrize("arm", ["meca500", "panda"])
@pytest.mark.parametrize("name", LIBRARIES)
def test_library_models_match_the_robot_kinematics(arms, arm, name) -> None:
    _library(name)
    robot = arms[arm]
    rng = np.random.default_rng(0)
    q = rng.uniform(robot.lower, robot.upper, (5, robot.n_joints))
    p = robot.payload_position(q)
    if name == "mink":
        import mujoco

        model = mink_model(robot)
        data = mujoco.MjData(model)
        for k in range(len(q)):
            data.qpos[:] = q[k]
            mujoco.mj_kinematics(model, data)
            np.testing.assert_allclose(data.site_xpos[0], p[k], atol=1e-8)
        np.testing.assert_allclose(model.jnt_range, np.stack([robot.lower, robot.upper], 1))
    else:
        import pinocchio as pin

        model = pink_model(robot)
        data = model.createData()
        frame = model.getFrameId("ik_payload")
        for k in range(len(q)):
            pin.framesForwardKinematics(model, data, q[k])
            np.testing.assert_allclose(data.oMf[frame].translation, p[k], atol=1e-12)
        np.testing.assert_allclose(model.velocityLimit, robot.max_speed)


@pytest.mark.parametrize("arm", ["meca500", "panda"])
@pytest.mark.parametrize("name", IK_BACKENDS)
def test_backend_reaches_fk_targets_within_limits(arms, arm, name) -> None:
    if name != "builtin":
        _library(name)
    robot = arms[arm]
    qt, _, seeds = _near_targets(robot, 6, seed=1)
    reached = 0
    for k in range(len(qt)):
        posed = copy.copy(robot)  # hold the orientation of the target configuration
        posed.payload_rotation = robot.flange(qt[k])[:3, :3]
        x = posed.payload_position(qt[k])
        res = ik_backend(name, posed).solve(x, seeds[k], tolerance=1e-5, orientation_tolerance=1e-4)
        assert np.all(res.q >= robot.lower) and np.all(res.q <= robot.upper)
        if res.success[0]:
            reached += 1
            assert np.linalg.norm(posed.payload_position(res.q)[0] - x) <= 1e-5
    assert reached == len(qt)


@pytest.mark.parametrize("name", LIBRARIES)
def test_backend_finds_the_builtin_solution_family(arms, name) -> None:
    _library(name)
    for robot in arms.values():
        qt, _, seeds = _near_targets(robot, 4, seed=2, spread=0.2)
        for k in range(len(qt)):
            posed = copy.copy(robot)
            posed.payload_rotation = robot.flange(qt[k])[:3, :3]
            x = posed.payload_position(qt[k])
            ours = ik_backend("builtin", posed, free_yaw=False).solve(x, seeds[k])
            theirs = ik_backend(name, posed, free_yaw=False).solve(x, seeds[k])
            assert ours.success[0] and theirs.success[0]
            # the same branch: for the 6-joint Meca500 the same configuration; for the 7-joint
            # Panda (one redundant joint) configurations near each other
            tol = 1e-4 if robot.n_joints == 6 else 0.2
            assert np.max(np.abs(ours.q - theirs.q)) <= tol


@pytest.mark.parametrize("name", IK_BACKENDS)
def test_step_tracks_a_via_point_within_the_joint_speeds(arms, name) -> None:
    if name != "builtin":
        _library(name)
    dt = 0.01
    for robot in arms.values():
        be = ik_backend(name, robot)
        q = np.broadcast_to(robot.clip(robot.rest), (3, robot.n_joints)).copy()
        p = robot.payload_position(q)
        near = p + np.array([[0.002, 0.0, 0.0], [0.0, -0.002, 0.001], [0.0, 0.0, -0.002]])
        q1 = be.step(q, near, dt)
        assert np.linalg.norm(robot.payload_position(q1) - near, axis=1).max() < 5e-5
        far = p + np.array([0.5, 0.5, -0.5])  # out of a step's reach: the speeds bind
        q2 = be.step(q, far, dt)
        assert np.all(np.abs(q2 - q) <= robot.max_speed * dt * (1 + 1e-9))
        assert np.all(q2 >= robot.lower) and np.all(q2 <= robot.upper)
        before = np.linalg.norm(p - far, axis=1)
        assert np.all(np.linalg.norm(robot.payload_position(q2) - far, axis=1) < before - 1e-3)
        qd = be.joint_velocity(q[:1], [[0.05, 0.0, 0.0]], dt)
        assert qd.shape == (1, robot.n_joints)
        moved = robot.payload_position(q[:1] + qd * dt) - p[:1]
        np.testing.assert_allclose(moved, [[0.0005, 0.0, 0.0]], atol=2e-5)


@pytest.mark.parametrize("name", IK_BACKENDS)
def test_step_at_a_joint_limit_stays_within_it(name) -> None:
    if name != "builtin":
        _library(name)
    robot = meca500()
    q = robot.clip(robot.rest)[None].copy()
    q[0, 0] = robot.upper[0]  # J1 (the base) at its upper limit
    be = ik_backend(name, robot)
    for _ in range(20):  # the payload pushed where J1 alone would take it: past its limit
        d = robot.jacobian(q)[0, :3, 0]
        target = robot.payload_position(q) + 0.002 * d / np.linalg.norm(d)
        q_new = be.step(q, target, 0.01)
        assert np.all(q_new >= robot.lower) and np.all(q_new <= robot.upper)
        if name != "builtin":  # the QP keeps tracking with the other joints (the builtin's
            # yaw return, far from the held yaw here, eats its speed budget: it stalls)
            assert np.linalg.norm(robot.payload_position(q_new) - target) < 1e-4
        q = q_new


def test_tracker_runs_with_each_backend() -> None:
    pytest.importorskip("mujoco")
    from lyapunov_policy.arm.sim import MujocoSimulator, track
    from lyapunov_policy.policy import AttractorPolicy, SpeedProfile

    scene, robot = load_scene("shelf"), meca500()
    sim = MujocoSimulator(robot, scene, width=64, height=48)
    policy = AttractorPolicy(scene.goal, SpeedProfile.for_scene(scene.velocity_limit, scene.scale))
    for name in IK_BACKENDS:
        if name != "builtin":
            _library(name)
        res = track(sim, policy, [0.2, 0.05, 0.12], ik=name)
        assert res.reached and not res.contacts, name
        assert res.max_tracking_error < 2e-4, name
        dq = np.abs(np.diff(res.joints, axis=0))
        assert np.all(dq <= robot.max_speed * res.dt + 1e-12), name
    with pytest.raises(SettingsError, match="ik must be one of"):
        track(sim, policy, [0.2, 0.05, 0.12], ik="trac-ik")
    sim.close()


@pytest.mark.parametrize(("name", "package"), [("mink", "mink"), ("pink", "pin-pink")])
def test_missing_library_names_the_package(monkeypatch, name, package) -> None:
    monkeypatch.setitem(sys.modules, name, None)  # import mink / pink raises ImportError
    with pytest.raises(RobotError, match=f"needs the '{package}' package: pip install {package}"):
        ik_backend(name, meca500())


def test_unknown_backend_and_bad_targets() -> None:
    robot = meca500()
    with pytest.raises(RobotError, match="unknown IK backend 'trac-ik'"):
        ik_backend("trac-ik", robot)
    for name in IK_BACKENDS:
        if name != "builtin":
            _library(name)
        be = ik_backend(name, robot)
        with pytest.raises(RobotError, match="shape"):
            be.solve([[0.1, 0.2]])
        with pytest.raises(RobotError, match="q must have shape"):
            be.step(np.zeros((1, 5)), [[0.2, 0.0, 0.2]], 0.01)


def test_mink_collision_limit_sees_the_obstacles_near_the_links() -> None:
    _library("mink")
    from lyapunov_policy.arm.ik import solve_ik

    scene, robot = load_scene("shelf"), meca500()
    be = ik_backend("mink", robot, scene=scene, guard_activation=0.02)
    model, limit = be.model, be.collision_limit
    for z, near in ((0.21, True), (0.28, False)):  # the wrist 1 cm / 8 cm above the top board
        q = solve_ik(robot, [0.3, 0.0, z]).q[0]
        be.config.update(q)
        c = limit.compute_qp_inequalities(be.config, 0.01)
        rows = np.flatnonzero(np.isfinite(c.h))
        pairs = {tuple(sorted(model.geom(g).name for g in limit.geom_id_pairs[i])) for i in rows}
        assert (("obstacle:shelf_top", "robot:link5") in pairs) == near
        assert not any("robot_base" in a and "payload" not in b for a, b in pairs)
