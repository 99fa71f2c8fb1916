"""Trajectory optimisation around an exact ellipse: the support rows ``c·a + ‖Aᵀa‖ + max p·a``
keep d_safe along the whole path (checked densely along every segment with the exact kernel
and at the via points with coal), and the path hugs the ellipse (tight, not padded by the
outline)."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy import parse_scene
from lyapunov_policy.demos.planner import Planner
from lyapunov_policy.demos.trajopt import IPOPT_SUCCESS
from lyapunov_policy.scene.geometry import signed_distance

SCENE = """
name = "egg"
dimension = 2
goal = [0.9, 0.1]
lower = [0.0, 0.0]
upper = [1.0, 1.0]
velocity_limit = 0.5
safety_distance = 0.02
[robot]
ROBOT
[[obstacles]]
name = "egg"
ellipse = { center = [0.5, 0.5], semi_axes = [0.3, 0.08], angle = -0.7 }
[demonstrations]
via_points = 30
"""


@pytest.mark.parametrize(
    "robot",
    [
        "box = { center = [0.0, 0.0], size = [0.06, 0.04], angle = 0.3 }",
        "circle = { center = [0.0, 0.0], radius = 0.03 }",
    ],
    ids=["box_robot", "circle_robot"],
)
def test_demonstrations_around_an_ellipse_keep_d_safe(robot: str) -> None:
    scene = parse_scene(SCENE.replace("ROBOT", robot))
    planner = Planner(scene)
    assert planner.c_ellipses[0] is not None
    closest = []
    for start in ([0.1, 0.9],):
        result = planner.plan(start)
        assert result.status in IPOPT_SUCCESS
        assert result.verification.ok, result.verification.message
        x = result.positions
        via = [signed_distance(scene.robot.at(p), scene.obstacles[0].hull).distance for p in x]
        t = np.linspace(0.0, 1.0, 21)[None, :, None]
        dense = (x[:-1, None, :] * (1 - t) + x[1:, None, :] * t).reshape(-1, 2)
        sd = scene.clearance(dense)[0][:, 0]
        assert min(via) >= scene.safety_distance - 1e-6
        assert sd.min() >= scene.safety_distance - 1e-6
        closest.append(sd.min())
    # The optimal path touches the d_safe band (the exact ellipse, no outline padding).
    assert min(closest) < scene.safety_distance + 1e-3
