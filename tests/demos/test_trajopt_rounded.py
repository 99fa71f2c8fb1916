"""Trajectory optimisation around exact curved obstacles (circle, capsule, sphere): the
rounded support rows keep d_safe along the whole path (coal verification, and the path hugs
the disc: the clearance is tight, not padded by a polygonal outline)."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy import parse_scene
from lyapunov_policy.demos.planner import Planner
from lyapunov_policy.demos.trajopt import IPOPT_SUCCESS
from lyapunov_policy.scene.geometry import signed_distance

ROUND = """
name = "round"
dimension = 2
goal = [0.9, 0.1]
lower = [0.0, 0.0]
upper = [1.0, 1.0]
velocity_limit = 0.5
safety_distance = 0.02
[robot]
ROBOT
[[obstacles]]
name = "disc"
circle = { center = [0.5, 0.5], radius = 0.2 }
[[obstacles]]
name = "pill"
capsule = { start = [0.2, 0.2], end = [0.45, 0.12], radius = 0.04 }
[demonstrations]
via_points = 30
"""

SPHERE = """
name = "ball3d"
dimension = 3
goal = [0.9, 0.5, 0.5]
lower = [0.0, 0.0, 0.0]
upper = [1.0, 1.0, 1.0]
velocity_limit = 0.5
safety_distance = 0.02
[robot]
sphere = { center = [0.0, 0.0, 0.0], radius = 0.03 }
[[obstacles]]
name = "ball"
sphere = { center = [0.5, 0.5, 0.5], radius = 0.2 }
[demonstrations]
via_points = 20
grid_step = 0.25
"""


@pytest.mark.parametrize(
    "robot",
    [
        "box = { center = [0.0, 0.0], size = [0.06, 0.06] }",
        "circle = { center = [0.0, 0.0], radius = 0.03 }",
    ],
    ids=["box_robot", "circle_robot"],
)
def test_demonstrations_around_a_circle_and_a_capsule_keep_d_safe(robot: str) -> None:
    scene = parse_scene(ROUND.replace("ROBOT", robot))
    planner = Planner(scene)
    assert planner.c_radii[0] > 0.0 and planner.c_radii[1] > 0.0
    closest = []
    for start in ([0.1, 0.9], [0.45, 0.95], [0.1, 0.05]):
        result = planner.plan(start)
        assert result.status in IPOPT_SUCCESS
        assert result.verification.ok, result.verification.message
        x = result.positions
        dist = np.array([[signed_distance(scene.robot.at(p), o.hull).distance
                          for o in scene.obstacles] for p in x])  # fmt: skip
        assert dist.min() >= scene.safety_distance - 1e-6
        closest.append(dist.min())
    # The optimal path touches the d_safe band (exact shapes: no outline padding).
    assert min(closest) < scene.safety_distance + 1e-3


def test_demonstration_around_a_sphere_keeps_d_safe() -> None:
    scene = parse_scene(SPHERE)
    result = Planner(scene).plan([0.1, 0.5, 0.5])
    assert result.status in IPOPT_SUCCESS and result.verification.ok
    sd = scene.min_distance(result.positions)
    assert sd.min() >= scene.safety_distance - 1e-6
    assert sd.min() < scene.safety_distance + 2e-3
