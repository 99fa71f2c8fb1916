"""The start grid of an arm scene: free positions above every obstacle that the arm reaches
with the payload at its held orientation and every link clear."""

from __future__ import annotations

from typing import Any

from lyapunov_policy.arm.clearance import robot_clearance
from lyapunov_policy.arm.ik import IKSettings, solve_ik
from lyapunov_policy.arm.robot import FloatArray, RobotModel
from lyapunov_policy.errors import SceneError
from lyapunov_policy.scene.scene import Scene


def top_height(scene: Scene, exclude: tuple[str, ...] = ("table", "robot_base")) -> float:
    """Lowest payload height (m) above every obstacle but ``exclude``: the top of the highest
    one plus the payload's half height plus d_safe."""
    tops = [o.hull.world_vertices[:, 2].max() for o in scene.obstacles if o.name not in exclude]
    if scene.dimension != 3 or not tops:
        raise SceneError(f"scene {scene.name!r}: needs to be 3D with obstacles to stand on")
    half = -float(scene.robot.world_vertices[:, 2].min())
    return float(max(tops)) + half + scene.safety_distance


def reachable_starts(
    scene: Scene,
    robot: RobotModel,
    step: float | None = None,
    min_height: float | None = None,
    check_links: bool = True,
    robot_obstacles: tuple[str, ...] = ("robot_base",),
    **ik: Any,
) -> tuple[FloatArray, FloatArray]:
    """Grid starts (K, 3) on top of the scene and their IK configurations (K, n).

    The scene's valid starts (free, at ``step``, default ``[demonstrations] grid_step``) at or
    above ``min_height`` (default :func:`top_height`) for which damped least-squares IK puts the
    payload there at its held orientation, within the joint limits (``ik``: IKSettings keys),
    and, with ``check_links``, every link keeps d_safe from the obstacles too (coal; links
    against ``robot_obstacles`` do not count).
    """
    x = scene.valid_starts(step)
    h = top_height(scene) if min_height is None else float(min_height)
    x = x[x[:, 2] >= h - 1e-9]
    res = solve_ik(robot, x, settings=IKSettings(free_yaw=False), **ik)  # the NLP holds it
    x, q = x[res.success], res.q[res.success]
    if check_links and len(x):
        d = robot_clearance(robot, scene, q, robot_obstacles)  # (K, hulls, obstacles)
        keep = d.min(axis=(1, 2)) >= scene.safety_distance
        x, q = x[keep], q[keep]
    return x, q


__all__ = ["reachable_starts", "top_height"]
