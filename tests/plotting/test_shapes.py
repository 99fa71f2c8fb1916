"""Curved shapes are drawn as their exact boundary: the obstacle patches, the C-space outlines
and the robot's hull of a scene with a circle and a capsule lie on the true curves."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from lyapunov_policy.plotting.scene import draw_cspace, draw_hull, draw_scene
from lyapunov_policy.scene.scene import load_scene
from lyapunov_policy.scene.shapes import core_distance

ROUND = "examples/scenes/round.toml"


def test_curved_obstacles_and_robot_draw_on_their_exact_boundary() -> None:
    scene = load_scene(ROUND)
    fig, ax = plt.subplots()
    try:
        draw_scene(ax, scene)
        draw_cspace(ax, scene)
        draw_hull(ax, scene, [[0.2, 0.8]])
        patches = ax.patches
        hulls = [o.hull for o in scene.obstacles]
        robot_r = scene.robot.radius  # type: ignore[attr-defined]
        for k, hull in enumerate(hulls):
            # Obstacle k, then (after the workspace box) its C-space outline.
            for patch, grow in ((patches[k], 0.0), (patches[len(hulls) + 1 + k], robot_r)):
                pts = patch.get_xy()
                assert len(pts) >= 256  # a smooth outline, not the 64-gon
                dist = core_distance(hull.world_core, pts)  # type: ignore[attr-defined]
                assert np.allclose(dist, hull.radius + grow, atol=1e-12)  # type: ignore[attr-defined]
        robot_pts = ax.collections[0].get_paths()[0].vertices
        assert np.allclose(np.linalg.norm(robot_pts - [0.2, 0.8], axis=1), robot_r, atol=1e-12)
    finally:
        plt.close(fig)
