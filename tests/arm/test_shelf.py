"""The built-in 3D scene ``shelf`` (the paper's Experiments 2-3) and its start grid."""

from __future__ import annotations

import numpy as np

from lyapunov_policy import load_scene
from lyapunov_policy.arm.clearance import robot_clearance
from lyapunov_policy.arm.ik import solve_ik
from lyapunov_policy.arm.meca500 import meca500
from lyapunov_policy.arm.trajopt import reachable_starts, top_height


def _obstacle(scene, name):
    return next(o.hull for o in scene.obstacles if o.name == name)


def test_shelf_loads_and_goal_is_under_the_top_board() -> None:
    scene = load_scene("shelf")
    assert scene.dimension == 3 and scene.path == "builtin:shelf"
    names = {o.name for o in scene.obstacles}
    expected = {"shelf_top", "shelf_bottom", "shelf_left", "shelf_right", "shelf_back", "table"}
    assert expected | {"robot_base"} == names
    top = _obstacle(scene, "shelf_top").world_vertices
    bottom = _obstacle(scene, "shelf_bottom").world_vertices
    g = scene.goal
    # Inside the compartment: between the boards, within the footprint, clear of everything.
    assert bottom[:, 2].max() < g[2] < top[:, 2].min()
    assert top[:, 0].min() < g[0] < top[:, 0].max() and top[:, 1].min() < g[1] < top[:, 1].max()
    assert scene.min_distance(g)[0] >= scene.safety_distance
    # The scene's robot is the Meca500's payload, in world axes, as it sweeps turning about
    # the vertical (the yaw IK leaves free): it contains the payload at every yaw and is at
    # most 0.1 mm larger than the hull the robot model computes for that.
    robot = meca500()
    payload = robot.payload_hull.vertices - robot.payload.offset
    for yaw in np.linspace(0.0, 2 * np.pi, 37):
        c, s_ = np.cos(yaw), np.sin(yaw)
        turned = payload @ np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]]).T
        assert scene.robot.contains(turned, margin=1e-12).all()
        assert robot.task_hull().contains(turned, margin=1e-12).all()
    assert robot.task_hull().contains(scene.robot.vertices, margin=1e-4).all()
    assert scene.robot.contains(robot.task_hull().vertices, margin=1e-12).all()
    assert np.all(scene.velocity_limit > 0) and scene.seds_components == 3
    # Dense evaluation grid: free starts, and few enough for 3D rollouts on 2 cores.
    dense = scene.dense_starts()
    assert 5000 < len(dense) < 20000 and np.all(scene.is_free(dense[::97]))


def test_about_1200_reachable_starts_on_top() -> None:
    scene = load_scene("shelf")
    robot = meca500()
    x, q = reachable_starts(scene, robot)
    assert 1150 <= len(x) <= 1350
    assert np.all(x[:, 2] >= top_height(scene) - 1e-9)
    assert np.all(scene.is_free(x))
    np.testing.assert_allclose(robot.payload_position(q), x, atol=1e-6)
    assert np.all((q >= robot.lower) & (q <= robot.upper))
    # Every link keeps d_safe at every start, and the payload-only count is larger.
    assert robot_clearance(robot, scene, q[::50]).min() >= scene.safety_distance
    assert len(reachable_starts(scene, robot, check_links=False)[0]) > len(x)


def test_goal_configuration_keeps_links_off_the_shelf() -> None:
    scene = load_scene("shelf")
    robot = meca500()
    res = solve_ik(robot, scene.goal)
    assert res.success[0]
    d = robot_clearance(robot, scene, res.q)[0]  # (hulls, obstacles)
    assert d.min() > 0.0, d.min()
