"""The robot a scene names: ``[robot] urdf = ...`` (:class:`~lyapunov_policy.scene.robot_spec.
RobotSpec`) built into a :class:`~lyapunov_policy.arm.robot.RobotModel`.

:func:`robot_from_scene` is what ``reproduce`` uses for a 3D scene: the scene's arm when it
names one, the Meca500 (:func:`~lyapunov_policy.arm.meca500.meca500`, unchanged) when it does
not. Every problem with the URDF (it does not parse, a mesh is missing or cannot be hulled, the
tip is not on the chain from the base, a joint has no limits) raises
:class:`~lyapunov_policy.errors.RobotError` naming the scene and the file, link or joint.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lyapunov_policy.arm.robot import Payload, RobotModel
from lyapunov_policy.errors import RobotError
from lyapunov_policy.scene.robot_spec import PYBULLET_DATA_PREFIX, RobotSpec
from lyapunov_policy.scene.scene import Scene

#: How far (m) the model's payload at its held orientation may stick out of the scene's hull.
HULL_CONTAINS_TOLERANCE = 1e-6


def pybullet_data_dir() -> Path:
    """``pybullet_data.getDataPath()``; RobotError naming the ``sim`` extra without pybullet."""
    try:
        import pybullet_data
    except ImportError:
        raise RobotError(
            "the robot's URDF is inside pybullet_data, which needs pybullet: "
            "pip install 'lyapunov-policy[sim]'"
        ) from None
    return Path(pybullet_data.getDataPath())


def urdf_path(spec: RobotSpec, urdf: str | None = None) -> Path:
    """The URDF file of ``spec`` (or ``urdf``, written the same way): ``pybullet_data:REL``
    inside pybullet's data folder, a relative path against the scene file's folder."""
    name = spec.urdf if urdf is None else urdf
    if name.startswith(PYBULLET_DATA_PREFIX):
        return pybullet_data_dir() / name[len(PYBULLET_DATA_PREFIX) :].lstrip("/")
    return spec.resolve(name)


def robot_from_spec(spec: RobotSpec, where: str = "scene", urdf: str | None = None) -> RobotModel:
    """The :class:`RobotModel` of ``spec`` (``urdf`` replaces its file); ``where`` names the
    scene in errors. A cylindrical payload gets a free yaw unless the spec says otherwise."""
    path = urdf_path(spec, urdf)
    if not path.is_file():
        raise RobotError(f"{where}: key 'robot.urdf': no such URDF file {str(path)!r}")
    pay = spec.payload
    payload = None if pay is None else Payload(pay.size, pay.offset, pay.shape, pay.sides)
    free_yaw = spec.free_yaw
    if free_yaw is None:
        free_yaw = pay is not None and pay.shape == "cylinder"
    try:
        robot = RobotModel.from_urdf(
            path,
            spec.base_link,
            spec.tip_link,
            payload,
            spec.mesh_margin,
            package_dirs=tuple(spec.resolve(d) for d in spec.package_dirs),
            base_pose=spec.base_pose,
            rest=None if spec.rest is None else np.asarray(spec.rest),
            free_yaw=free_yaw,
            max_hull_vertices=spec.max_hull_vertices,
        )
    except RobotError as exc:
        key = "key 'robot.rest': " if "rest has shape" in str(exc) else ""
        raise RobotError(f"{where}: {key}{exc}") from None
    _check_rest(robot, spec, where)
    return robot


def _check_rest(robot: RobotModel, spec: RobotSpec, where: str) -> None:
    """``rest`` lies within the joint limits (its length is checked by ``from_urdf``)."""
    if spec.rest is None:
        return
    for j, q in zip(robot.joints, spec.rest, strict=True):
        if not j.lower <= q <= j.upper:
            raise RobotError(
                f"{where}: key 'robot.rest': {q:g} rad is outside joint {j.name!r}'s limits "
                f"[{j.lower:g}, {j.upper:g}]"
            )


def check_task_hull(robot: RobotModel, scene: Scene) -> None:
    """The scene's robot hull (what the policy and the obstacle module move) contains the
    robot's payload at its held orientation (:meth:`RobotModel.task_hull`), else RobotError."""
    task = robot.task_hull()
    inside = scene.robot.contains(task.vertices, margin=HULL_CONTAINS_TOLERANCE)
    if not np.all(inside):
        out = task.vertices[~np.asarray(inside)][0]
        raise RobotError(
            f"{scene.path or scene.name}: key 'robot': the scene's robot hull does not contain "
            f"the payload of {robot.name!r} at its held orientation (vertex {out.round(4).tolist()}"
            f" is outside); enlarge the hull to hold RobotModel.task_hull()"
        )


def robot_from_scene(scene: Scene, urdf: str | None = None) -> RobotModel:
    """The robot of a 3D arm scene: its ``[robot] urdf`` arm (``urdf`` replaces the file; a
    relative ``urdf`` is against the working directory), else the Meca500.
    The scene's robot hull must contain the arm's payload (:func:`check_task_hull`)."""
    where = scene.path or scene.name
    if urdf is not None and not urdf.startswith(PYBULLET_DATA_PREFIX):
        urdf = str(Path(urdf).expanduser().resolve())  # a user's path: the working directory
    if scene.arm is None and urdf is None:
        from lyapunov_policy.arm.meca500 import meca500

        return meca500()
    spec = scene.arm if scene.arm is not None else RobotSpec(urdf=urdf or "")
    robot = robot_from_spec(spec, where, urdf)
    check_task_hull(robot, scene)
    return robot


__all__ = [
    "check_task_hull",
    "pybullet_data_dir",
    "robot_from_scene",
    "robot_from_spec",
    "urdf_path",
]
