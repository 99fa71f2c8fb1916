"""The simulator interface: a kinematic arm in a 3D scene that reports its own contacts.

A :class:`Simulator` holds a :class:`~lyapunov_policy.arm.robot.RobotModel` and a 3D
:class:`~lyapunov_policy.scene.scene.Scene`. It is kinematic: each step sets the joint positions
(joint limits respected) and asks the simulator's own collision detection which robot hulls
touch which obstacles, an independent check of the library's signed distances. The back ends
are :class:`~lyapunov_policy.arm.mujoco.MujocoSimulator` and
:class:`~lyapunov_policy.arm.pybullet.PybulletSimulator`; :func:`lyapunov_policy.arm.sim.simulator`
makes one by name.

Contacts that are part of the robot's own design are not reported: robot self-contacts, the
base link (fixed, resting on the table) and the links touching obstacles listed in
``robot_obstacles`` (the scene's box around the robot's own base, which only the payload must
keep off).

Obstacles that move (the scene's motions, ``docs/scenes.md#moving-obstacles``) follow the
simulator's clock: :meth:`Simulator.set_time` puts them at their poses at a time, and their
contacts count like any other (the MuJoCo back end; PyBullet knows static scenes only).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.arm.robot import FloatArray, RobotModel
from lyapunov_policy.errors import SimulationError
from lyapunov_policy.scene.scene import Scene

#: RGBA colours the back ends share: obstacles (the table grey, the rest wood), the robot's
#: links, the payload, and the "start" / "goal" marker spheres of :meth:`Simulator.render`.
TABLE_RGBA = (0.55, 0.55, 0.55, 1.0)
OBSTACLE_RGBA = (0.72, 0.56, 0.38, 1.0)
LINK_RGBA = (0.85, 0.85, 0.88, 1.0)
PAYLOAD_RGBA = (0.95, 0.45, 0.1, 1.0)
MARKER_RGBA = {"start": (0.1, 0.8, 0.2, 1.0), "goal": (1.0, 0.55, 0.0, 1.0)}
MARKER_RADIUS = 0.008  # m


@dataclass(frozen=True)
class SimContact:
    """One contact reported by the simulator between a robot hull and an obstacle."""

    step: int  # index of the rollout step it happened at (-1 outside a rollout)
    robot_part: str  # link name or "payload"
    obstacle: str  # obstacle name
    distance: float  # m, < 0: penetration depth; > 0 only within the contact margin
    position: FloatArray  # (3,) m, world


class Simulator(ABC):
    """A kinematic arm simulator for one scene: set joints, read contacts, render."""

    robot: RobotModel
    scene: Scene
    time: float = 0.0  # s, the time the moving obstacles are shown at

    def set_time(self, t: float) -> None:
        """Put the moving obstacles at their poses at time ``t`` (s); a scene without motions
        has nothing to move. Raises :class:`SimulationError` for a non-finite time, and where
        the back end cannot move obstacles while the scene's do."""
        if not np.isfinite(t):
            raise SimulationError(f"simulator time must be finite, got {t!r}")
        if self.scene.moving:
            raise SimulationError(
                f"{type(self).__name__} cannot move the obstacles of scene {self.scene.name!r}; "
                "use the mujoco backend"
            )
        self.time = float(t)

    @abstractmethod
    def set_joints(self, q: ArrayLike) -> None:
        """Move the robot to joint positions q (n,) in rad (within the joint limits)."""

    @property
    @abstractmethod
    def joints(self) -> FloatArray:
        """Current joint positions (n,), rad."""

    @abstractmethod
    def payload_position(self) -> FloatArray:
        """World position (3,) of the payload centre as the simulator computes it, m."""

    @abstractmethod
    def contacts(self, step: int = -1) -> list[SimContact]:
        """Contacts between robot hulls and obstacles at the current configuration."""

    @abstractmethod
    def render(self, markers: Sequence[tuple[ArrayLike, str]] = ()) -> NDArray[np.uint8]:
        """An RGB frame (H, W, 3); ``markers`` are (position (3,), "start"|"goal") spheres."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release backend resources."""

    def _checked_joints(self, q: ArrayLike) -> FloatArray:
        """q as (n,) rad; raises :class:`SimulationError` outside the joint limits."""
        qa = np.asarray(q, dtype=np.float64).reshape(self.robot.n_joints)
        if np.any(qa < self.robot.lower - 1e-9) or np.any(qa > self.robot.upper + 1e-9):
            raise SimulationError(f"joint positions {qa.tolist()} are outside the joint limits")
        return qa


def obstacle_rgba(name: str) -> tuple[float, float, float, float]:
    """The colour of obstacle ``name``: the table grey, every other obstacle wood."""
    return TABLE_RGBA if name == "table" else OBSTACLE_RGBA


def marker_rgba(kind: str) -> tuple[float, float, float, float]:
    """The colour of a marker sphere: green for ``"start"``, orange otherwise (the goal)."""
    return MARKER_RGBA["start" if kind == "start" else "goal"]


def default_camera(scene: Scene) -> tuple[FloatArray, float, float, float]:
    """(lookat (3,) m, distance m, azimuth °, elevation °) that frames ``scene``: the view of
    a workspace up to :data:`CAMERA_SCENE_SIZE` across, moved back in proportion for larger
    ones (the Panda's shelf)."""
    centre = (scene.lower + scene.upper) / 2
    f = max(1.0, scene.scale / CAMERA_SCENE_SIZE)
    return (centre - f * np.array([0.02, 0.0, 0.04]), 0.8 * f, 55.0, -22.0)


#: The workspace size (m) the default camera frames without moving back (the Meca500's shelf).
CAMERA_SCENE_SIZE = 0.35


def check_3d(scene: Scene) -> None:
    """Raise :class:`SimulationError` unless ``scene`` is 3D."""
    if scene.dimension != 3:
        raise SimulationError(f"scene {scene.name!r} is {scene.dimension}D; simulation needs 3D")


def fmt_numbers(a: ArrayLike) -> str:
    """The numbers of ``a`` as MJCF text, 9 significant digits, space separated."""
    return " ".join(f"{v:.9g}" for v in np.asarray(a, dtype=np.float64).ravel())


def quat_wxyz(r: FloatArray) -> FloatArray:
    """Unit quaternion (w, x, y, z) (4,) of a rotation matrix (3, 3), at the 9 significant
    digits of :func:`fmt_numbers` (both back ends place the base with it)."""
    w = np.sqrt(max(0.0, 1.0 + r[0, 0] + r[1, 1] + r[2, 2])) / 2.0
    if w > 1e-6:
        x = (r[2, 1] - r[1, 2]) / (4 * w)
        y = (r[0, 2] - r[2, 0]) / (4 * w)
        z = (r[1, 0] - r[0, 1]) / (4 * w)
    else:  # rotation by pi: pick the largest diagonal
        i = int(np.argmax(np.diag(r)))
        v = np.sqrt(np.maximum(0.0, (np.diag(r) + 1.0) / 2.0))
        v[[j for j in range(3) if j != i]] *= np.sign(r[i, [j for j in range(3) if j != i]])
        x, y, z = v
    return np.array([float(t) for t in fmt_numbers([w, x, y, z]).split()])


__all__ = [
    "SimContact",
    "Simulator",
    "check_3d",
    "default_camera",
    "fmt_numbers",
    "marker_rgba",
    "obstacle_rgba",
    "quat_wxyz",
]
