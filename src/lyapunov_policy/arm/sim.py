"""Simulation of the arm in a 3D scene: IK tracking of a task-space policy, contacts, rendering.

A :class:`Simulator` holds a :class:`~lyapunov_policy.arm.robot.RobotModel` and a 3D
:class:`~lyapunov_policy.scene.scene.Scene`. It is kinematic: each step sets the joint positions
that
damped least-squares IK chose (joint limits and speeds respected) and asks the simulator's own
collision detection which robot hulls touch which obstacles, an independent check of the
library's signed distances. :class:`MujocoSimulator` (the default, ``mujoco`` extra) builds its
MJCF from the project's robot model (one convex mesh per link hull and the payload) and the
scene's obstacle hulls; it never reads a robot description file.

:func:`track` runs any task-space :class:`~lyapunov_policy.policy.Policy` through IK, with an
optional push of the payload mid-rollout, while a :class:`LinkGuard` keeps the links (which
the obstacle module does not see) off the obstacles; :func:`write_gif` and
:func:`render_rollout` make an animation (headless: ``MUJOCO_GL=egl`` first, then
``osmesa``).

Contacts that are part of the robot's own design are not reported: robot self-contacts, the
base link (fixed, resting on the table) and the links touching obstacles listed in
``robot_obstacles`` (the scene's box around the robot's own base, which only the payload must
keep off).
"""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.arm.robot import IKSettings, RobotModel, solve_ik, tilt_and_yaw
from lyapunov_policy.errors import SimulationError
from lyapunov_policy.files import atomic_path
from lyapunov_policy.policy import Policy
from lyapunov_policy.scene.geometry import ConvexHull, signed_distance
from lyapunov_policy.scene.scene import Scene
from lyapunov_policy.settings import build_settings

FloatArray = NDArray[np.float64]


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


# --------------------------------------------------------------------------------------------
# MuJoCo
# --------------------------------------------------------------------------------------------


def _import_mujoco() -> Any:
    try:
        import mujoco
    except ImportError as exc:
        raise SimulationError(
            "the MuJoCo simulator needs the 'mujoco' package: pip install 'lyapunov-policy[sim]'"
        ) from exc
    return mujoco


def _fmt(a: ArrayLike) -> str:
    return " ".join(f"{v:.9g}" for v in np.asarray(a, dtype=np.float64).ravel())


def _axis_angle_quat(r: FloatArray) -> str:
    """MJCF quaternion (w x y z) of a rotation matrix (3, 3)."""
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
    return _fmt([w, x, y, z])


def build_mjcf(robot: RobotModel, scene: Scene, margin: float = 0.0) -> str:
    """MJCF text of ``robot`` in ``scene``: obstacles as world geoms, one body per link with its
    hull as a convex mesh, the payload on the flange. Robot geoms collide only with obstacle
    geoms (contype/conaffinity), with contact ``margin`` (m)."""
    if scene.dimension != 3:
        raise SimulationError(f"scene {scene.name!r} is {scene.dimension}D; simulation needs 3D")
    assets = []
    world = []
    for k, obs in enumerate(scene.obstacles):
        assets.append(f'<mesh name="obs{k}" vertex="{_fmt(obs.hull.world_vertices)}"/>')
        rgba = "0.55 0.55 0.55 1" if obs.name == "table" else "0.72 0.56 0.38 1"
        world.append(
            f'<geom name="obstacle:{obs.name}" type="mesh" mesh="obs{k}" rgba="{rgba}" '
            f'contype="0" conaffinity="1" margin="{margin:.9g}"/>'
        )
    hulls = [*robot.links, robot.payload_hull]
    names = robot.hull_names
    for k, h in enumerate(hulls):
        assets.append(f'<mesh name="hull{k}" vertex="{_fmt(h.world_vertices)}"/>')

    def geom(k: int, rgba: str) -> str:
        return (
            f'<geom name="robot:{names[k]}" type="mesh" mesh="hull{k}" rgba="{rgba}" '
            f'contype="1" conaffinity="0" margin="{margin:.9g}"/>'
        )

    tb = robot.T_world_base
    body = (
        f'<body name="{names[0]}" pos="{_fmt(tb[:3, 3])}" quat="{_axis_angle_quat(tb[:3, :3])}">'
        + geom(0, "0.85 0.85 0.88 1")
    )
    closing = "</body>"
    for i, j in enumerate(robot.joints):
        body += (
            f'<body name="{names[i + 1]}" pos="{_fmt(j.origin)}">'
            f'<joint name="{j.name}" type="hinge" axis="{_fmt(j.axis)}" '
            f'range="{j.lower:.9g} {j.upper:.9g}" limited="true"/>'
            + geom(i + 1, "0.85 0.85 0.88 1")
        )
        closing += "</body>"
    n = robot.n_joints
    body += geom(n + 1, "0.95 0.45 0.1 1")
    body += f'<site name="payload_centre" pos="{_fmt(robot.payload.offset)}" size="0.002"/>'
    world.append(body + closing)
    lo, hi = scene.lower, scene.upper
    centre = (lo + hi) / 2
    top_light = _fmt(centre + np.array([0.0, 0.0, 1.0]))
    side_light = _fmt(centre + np.array([-0.6, -0.6, 0.8]))
    return f"""<mujoco model="{robot.name}_{scene.name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{scene.evaluation.dt:.9g}"/>
  <visual><global offwidth="1280" offheight="960"/></visual>
  <asset>{"".join(assets)}</asset>
  <worldbody>
    <light pos="{top_light}" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <light pos="{side_light}" dir="0.6 0.6 -0.8" diffuse="0.4 0.4 0.4"/>
    {"".join(world)}
  </worldbody>
</mujoco>"""


def _gl_backend() -> str:
    """Choose MuJoCo's headless OpenGL backend before mujoco is first imported (it reads
    ``MUJOCO_GL`` once, at import): a value the user set wins; else EGL when libEGL is present,
    else OSMesa when libOSMesa is, else MuJoCo's default (GLFW, which needs a display)."""
    import ctypes.util

    if "MUJOCO_GL" not in os.environ:
        for backend, lib in (("egl", "EGL"), ("osmesa", "OSMesa")):
            if ctypes.util.find_library(lib):
                os.environ["MUJOCO_GL"] = backend
                break
    return os.environ.get("MUJOCO_GL", "glfw")


# At import, so that the choice precedes any ``import mujoco`` made after this module.
GL_BACKEND = _gl_backend()


class MujocoSimulator(Simulator):
    """Kinematic MuJoCo simulation of ``robot`` in ``scene`` (see :func:`build_mjcf`).

    ``margin`` (m) makes MuJoCo report pairs closer than it (distance > 0); the default 0
    reports touching and penetrating pairs only. ``robot_obstacles`` are obstacles that belong
    to the robot (contacts of its links with them are self-contacts; the payload's count).
    ``width``/``height`` (pixels) and ``camera`` (lookat (3,), distance m, azimuth and elevation
    in degrees) set the rendering.
    """

    def __init__(
        self,
        robot: RobotModel,
        scene: Scene,
        margin: float = 0.0,
        robot_obstacles: Sequence[str] = ("robot_base",),
        width: int = 480,
        height: int = 360,
        camera: tuple[ArrayLike, float, float, float] | None = None,
    ) -> None:
        mujoco = _import_mujoco()
        self._mj = mujoco
        self.robot = robot
        self.scene = scene
        self.xml = build_mjcf(robot, scene, margin)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        self.width, self.height = int(width), int(height)
        centre = (scene.lower + scene.upper) / 2
        self.camera = camera or (centre - [0.02, 0.0, 0.04], 0.8, 55.0, -22.0)
        self._renderer: Any = None
        geom_names = [self.model.geom(i).name for i in range(self.model.ngeom)]
        self._part = {i: n.split(":", 1)[1] for i, n in enumerate(geom_names) if ":" in n}
        self._is_robot = {i: n.startswith("robot:") for i, n in enumerate(geom_names)}
        own = set(robot_obstacles)
        self._ignored = set()
        base = robot.hull_names[0]
        for i, n in self._part.items():
            for j, m in self._part.items():
                if self._is_robot[i] and not self._is_robot[j]:
                    if n == base or (n != "payload" and m in own):
                        self._ignored.add((i, j))
        # (geom, geom) pairs whose contacts are reported: robot part against obstacle, both
        # orders, less the ignored ones (a lookup table makes contacts() cheap at every step)
        self._report = np.zeros((self.model.ngeom, self.model.ngeom), dtype=bool)
        for i in self._part:
            for j in self._part:
                if self._is_robot[i] and not self._is_robot[j] and (i, j) not in self._ignored:
                    self._report[i, j] = self._report[j, i] = True
        self._payload_site = self.model.site("payload_centre").id
        self.set_joints(robot.clip(robot.rest))

    def set_joints(self, q: ArrayLike) -> None:
        qa = np.asarray(q, dtype=np.float64).reshape(self.robot.n_joints)
        if np.any(qa < self.robot.lower - 1e-9) or np.any(qa > self.robot.upper + 1e-9):
            raise SimulationError(f"joint positions {qa.tolist()} are outside the joint limits")
        self.data.qpos[:] = qa
        self._mj.mj_fwdPosition(self.model, self.data)  # kinematics + collision detection

    @property
    def joints(self) -> FloatArray:
        return np.array(self.data.qpos, dtype=np.float64)

    def payload_position(self) -> FloatArray:
        return np.array(self.data.site_xpos[self._payload_site], dtype=np.float64)

    def contacts(self, step: int = -1) -> list[SimContact]:
        if self.data.ncon == 0:
            return []
        con = self.data.contact  # field arrays over the ncon contacts
        g1, g2 = np.asarray(con.geom1), np.asarray(con.geom2)
        keep = np.flatnonzero(self._report[g1, g2])
        if len(keep) == 0:  # the usual case: only the base resting on the table, self-contacts
            return []
        dist, pos = np.asarray(con.dist), np.asarray(con.pos)
        out = []
        for c in keep:
            a, b = int(g1[c]), int(g2[c])
            if not self._is_robot[a]:
                a, b = b, a
            out.append(
                SimContact(step, self._part[a], self._part[b], float(dist[c]), pos[c].copy())
            )
        return out

    def render(self, markers: Sequence[tuple[ArrayLike, str]] = ()) -> NDArray[np.uint8]:
        mujoco = self._mj
        if self._renderer is None:
            try:
                self._renderer = mujoco.Renderer(self.model, self.height, self.width)
            except Exception as exc:
                raise SimulationError(
                    f"no headless rendering context (MUJOCO_GL={GL_BACKEND}): "
                    f"{type(exc).__name__}: {exc}; try MUJOCO_GL=egl or MUJOCO_GL=osmesa"
                ) from None
        cam = mujoco.MjvCamera()
        lookat, dist, az, el = self.camera
        cam.lookat[:] = np.asarray(lookat, dtype=np.float64)
        cam.distance, cam.azimuth, cam.elevation = float(dist), float(az), float(el)
        self._renderer.update_scene(self.data, camera=cam)
        scn = self._renderer.scene
        for pos, kind in markers:
            if scn.ngeom >= scn.maxgeom:
                break
            rgba = np.array([0.1, 0.8, 0.2, 1.0] if kind == "start" else [1.0, 0.55, 0.0, 1.0])
            mujoco.mjv_initGeom(
                scn.geoms[scn.ngeom],
                mujoco.mjtGeom.mjGEOM_SPHERE,
                np.array([0.008, 0.0, 0.0]),
                np.asarray(pos, dtype=np.float64),
                np.eye(3).ravel(),
                rgba.astype(np.float32),
            )
            scn.ngeom += 1
        return np.array(self._renderer.render(), dtype=np.uint8)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


# --------------------------------------------------------------------------------------------
# PyBullet
# --------------------------------------------------------------------------------------------


def _import_pybullet() -> Any:
    try:
        import pybullet
    except ImportError as exc:
        raise SimulationError(
            "the PyBullet simulator needs the 'pybullet' package: "
            "pip install 'lyapunov-policy[sim]'"
        ) from exc
    return pybullet


class PybulletSimulator(Simulator):
    """Kinematic PyBullet simulation (``DIRECT`` mode, no GUI) of ``robot`` in ``scene``: the
    paper's simulator. The robot is one multibody built from the project's hulls (one convex
    mesh per link, the payload on a fixed joint at the flange), every obstacle a static body.
    Contacts come from Bullet's closest-point query within ``margin`` (m); frames from the
    TinyRenderer. Same options as :class:`MujocoSimulator`. Bullet keeps a collision margin of
    about 1 mm around every convex mesh, so it reports pairs up to about 2 mm apart as touching
    (distance offset by about −2 mm): conservative, it never misses a contact.
    """

    def __init__(
        self,
        robot: RobotModel,
        scene: Scene,
        margin: float = 0.0,
        robot_obstacles: Sequence[str] = ("robot_base",),
        width: int = 480,
        height: int = 360,
        camera: tuple[ArrayLike, float, float, float] | None = None,
    ) -> None:
        if scene.dimension != 3:
            raise SimulationError(
                f"scene {scene.name!r} is {scene.dimension}D; simulation needs 3D"
            )
        p = _import_pybullet()
        self._p = p
        self.robot, self.scene, self.margin = robot, scene, float(margin)
        self.width, self.height = int(width), int(height)
        centre = (scene.lower + scene.upper) / 2
        self.camera = camera or (centre - [0.02, 0.0, 0.04], 0.8, 55.0, -22.0)
        cid = p.connect(p.DIRECT)
        self._cid = cid

        def shapes(h: ConvexHull, verts: FloatArray, rgba: list[float]) -> tuple[int, int]:
            col = p.createCollisionShape(p.GEOM_MESH, vertices=verts.tolist(), physicsClientId=cid)
            tri = h.simplices
            vis = p.createVisualShape(
                p.GEOM_MESH,
                vertices=verts.tolist(),
                indices=np.concatenate([tri, tri[:, ::-1]]).ravel().tolist(),  # both faces
                rgbaColor=rgba,
                physicsClientId=cid,
            )
            return col, vis

        self._obstacle_bodies = []
        for obs in scene.obstacles:
            rgba = [0.55, 0.55, 0.55, 1.0] if obs.name == "table" else [0.72, 0.56, 0.38, 1.0]
            col, vis = shapes(obs.hull, obs.hull.world_vertices, rgba)
            self._obstacle_bodies.append(p.createMultiBody(0.0, col, vis, physicsClientId=cid))
        grey = [0.85, 0.85, 0.88, 1.0]
        base_col, base_vis = shapes(robot.links[0], robot.links[0].vertices, grey)
        cols, viss = [], []
        for h in [*robot.links[1:], robot.payload_hull]:
            rgba = [0.95, 0.45, 0.1, 1.0] if h is robot.links[-1] else grey
            c, v = shapes(h, h.vertices, [0.95, 0.45, 0.1, 1.0] if h.name == "payload" else rgba)
            cols.append(c)
            viss.append(v)
        n = robot.n_joints
        tb = robot.T_world_base
        self._body = p.createMultiBody(
            0.0,
            base_col,
            base_vis,
            basePosition=tb[:3, 3].tolist(),
            baseOrientation=_quat_xyzw(tb[:3, :3]),
            linkMasses=[1.0] * (n + 1),
            linkCollisionShapeIndices=cols,
            linkVisualShapeIndices=viss,
            linkPositions=[j.origin.tolist() for j in robot.joints] + [[0.0, 0.0, 0.0]],
            linkOrientations=[[0.0, 0.0, 0.0, 1.0]] * (n + 1),
            # The payload link's centre of mass is the payload centre: getLinkState reports it.
            linkInertialFramePositions=[[0.0, 0.0, 0.0]] * n + [robot.payload.offset.tolist()],
            linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]] * (n + 1),
            linkParentIndices=list(range(n + 1)),  # 0 is the base, k the k-th link
            linkJointTypes=[p.JOINT_REVOLUTE] * n + [p.JOINT_FIXED],
            linkJointAxis=[j.axis.tolist() for j in robot.joints] + [[1.0, 0.0, 0.0]],
            physicsClientId=cid,
        )
        own = set(robot_obstacles)
        self._own = {k for k, o in enumerate(scene.obstacles) if o.name in own}
        self._markers: dict[str, int] = {}
        self.set_joints(robot.clip(robot.rest))

    def set_joints(self, q: ArrayLike) -> None:
        qa = np.asarray(q, dtype=np.float64).reshape(self.robot.n_joints)
        if np.any(qa < self.robot.lower - 1e-9) or np.any(qa > self.robot.upper + 1e-9):
            raise SimulationError(f"joint positions {qa.tolist()} are outside the joint limits")
        for i, v in enumerate(qa):
            self._p.resetJointState(self._body, i, float(v), physicsClientId=self._cid)
        self._q = qa.copy()

    @property
    def joints(self) -> FloatArray:
        return self._q.copy()

    def payload_position(self) -> FloatArray:
        state = self._p.getLinkState(
            self._body,
            self.robot.n_joints,
            computeForwardKinematics=True,
            physicsClientId=self._cid,
        )
        return np.array(state[0], dtype=np.float64)

    def contacts(self, step: int = -1) -> list[SimContact]:
        names = self.robot.hull_names  # link index -1 is the base, i is hull_names[i + 1]
        out = []
        for j, body in enumerate(self._obstacle_bodies):
            points = self._p.getClosestPoints(
                self._body, body, self.margin, physicsClientId=self._cid
            )
            for pt in points:
                link = int(pt[3])
                part = names[link + 1]
                if link == -1 or (part != "payload" and j in self._own):
                    continue
                out.append(
                    SimContact(
                        step, part, self.scene.obstacles[j].name, float(pt[8]), np.array(pt[5])
                    )
                )
        return out

    def render(self, markers: Sequence[tuple[ArrayLike, str]] = ()) -> NDArray[np.uint8]:
        p, cid = self._p, self._cid
        for k, (pos, kind) in enumerate(markers):
            key = f"{kind}{k}"
            if key not in self._markers:
                rgba = [0.1, 0.8, 0.2, 1.0] if kind == "start" else [1.0, 0.55, 0.0, 1.0]
                vis = p.createVisualShape(
                    p.GEOM_SPHERE, radius=0.008, rgbaColor=rgba, physicsClientId=cid
                )
                self._markers[key] = p.createMultiBody(0.0, -1, vis, physicsClientId=cid)
            p.resetBasePositionAndOrientation(
                self._markers[key],
                np.asarray(pos, dtype=float).tolist(),
                [0, 0, 0, 1],
                physicsClientId=cid,
            )
        lookat, dist, az, el = self.camera
        view = p.computeViewMatrixFromYawPitchRoll(
            np.asarray(lookat, dtype=float).tolist(),
            float(dist),
            float(az) - 90.0,
            float(el),
            0.0,
            2,
        )
        proj = p.computeProjectionMatrixFOV(45.0, self.width / self.height, 0.01, 5.0)
        img = p.getCameraImage(
            self.width, self.height, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=cid
        )
        pixels = np.reshape(np.asarray(img[2], dtype=np.uint8), (self.height, self.width, 4))
        return np.ascontiguousarray(pixels[:, :, :3])

    def close(self) -> None:
        if self._cid is not None and self._p.isConnected(self._cid):
            self._p.disconnect(self._cid)
        self._cid = -1


def _quat_xyzw(r: FloatArray) -> list[float]:
    """PyBullet quaternion (x y z w) of a rotation matrix (3, 3)."""
    w, x, y, z = (float(v) for v in _axis_angle_quat(r).split())
    return [x, y, z, w]


BACKENDS = ("mujoco", "pybullet")


def simulator(
    robot: RobotModel, scene: Scene, backend: str = "mujoco", **options: Any
) -> Simulator:
    """A simulator of ``robot`` in ``scene``; ``backend`` is ``"mujoco"`` (default) or
    ``"pybullet"``."""
    if backend == "mujoco":
        return MujocoSimulator(robot, scene, **options)
    if backend == "pybullet":
        return PybulletSimulator(robot, scene, **options)
    raise SimulationError(
        f"unknown simulator backend {backend!r} (available: {', '.join(BACKENDS)})"
    )


# --------------------------------------------------------------------------------------------
# Tracking a task-space policy
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrackSettings:
    """How :func:`track` drives the arm with a task-space policy."""

    dt: float | None = None  # control period, s; None: scene.evaluation.dt
    steps: int | None = None  # maximum number of steps; None: scene.evaluation.steps
    tolerance: float | None = None  # reached within this distance of the goal, m; None: scene's
    ik_iterations: int = 4  # damped least-squares iterations per via point
    ik_damping: float = 1e-3  # λ of the damped least squares of the tracking steps
    perturb_step: int | None = None  # step at which the payload is pushed (None: never)
    perturbation: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the push, m (world)
    link_guard: bool = True  # keep every link off the obstacles (velocity damper, see LinkGuard)
    guard_distance: float = 0.002  # clearance the links keep, m
    guard_activation: float = 0.02  # pairs closer than this get a constraint, m
    guard_gain: float = 0.5  # share of the gap to guard_distance a link may close per step


@dataclass
class TrackResult:
    """One simulated rollout of a task-space policy."""

    payload: FloatArray  # (T+1, 3) payload centre as the simulator reports it, m
    targets: FloatArray  # (T+1, 3) via points commanded to IK, m
    joints: FloatArray  # (T+1, n) rad
    contacts: list[SimContact] = field(default_factory=list)  # robot-obstacle contacts
    reached: bool = False  # ‖payload − goal‖ <= tolerance at the end
    steps: int = 0  # steps taken (T)
    max_tracking_error: float = 0.0  # largest ‖payload − via point‖ after IK, m
    dt: float = 0.01  # s

    @property
    def collided(self) -> bool:
        """Whether the simulator reported any penetrating or touching contact."""
        return any(c.distance <= 0.0 for c in self.contacts)


def _free_pushes(scene: Scene, p: FloatArray, push: FloatArray) -> FloatArray:
    """push (B, 3) turned about z in steps of 45° until p + push is free and inside the
    limits; NaN rows where no direction is."""
    out = np.full_like(push, np.nan)
    todo = np.arange(len(p))
    for k in range(8):
        if todo.size == 0:
            break
        a = k * np.pi / 4
        c, s_ = np.cos(a), np.sin(a)
        d = push[todo].copy()
        d[:, 0], d[:, 1] = (
            c * push[todo, 0] - s_ * push[todo, 1],
            s_ * push[todo, 0] + c * push[todo, 1],
        )
        x = p[todo] + d
        ok = scene.is_free(x) & np.all((x >= scene.lower) & (x <= scene.upper), axis=1)
        out[todo[ok]] = d[ok]
        todo = todo[~ok]
    return out


class LinkGuard:
    """Keeps the arm's links off the obstacles while it tracks a task-space policy.

    The obstacle module modulates the payload's velocity only (as in the paper); the links are
    the tracker's job. Each step, every (link, obstacle) pair whose axis-aligned bounds come
    within ``activation`` gets its exact signed distance d, normal n and witness point p from
    coal, and the joint step Δq must satisfy the velocity damper of Faverjon & Tournassoud
    (1987), linearised: nᵀ J_p(q) Δq ≥ −ξ (d − d_s) — a link may close at most the share ξ of
    its gap to d_s per step, and moves away when it is closer than d_s. A step that breaks a
    constraint is corrected by the smallest joint change that meets the violated ones (a
    min-norm projection, repeated while new ones break); the payload then lags its via point
    and the policy carries on from where it is. Pairs of a link with one of ``own`` obstacles
    (the robot's own base box) are not guarded, as the simulator does not count them.
    """

    def __init__(
        self,
        robot: RobotModel,
        scene: Scene,
        distance: float = 0.002,
        activation: float = 0.02,
        gain: float = 0.5,
        own: Sequence[str] = ("robot_base",),
    ) -> None:
        if not (0.0 <= distance < activation and 0.0 < gain <= 1.0):
            raise SimulationError(
                f"link guard needs 0 <= distance < activation and 0 < gain <= 1, got "
                f"distance={distance}, activation={activation}, gain={gain}"
            )
        self.robot, self.distance, self.activation, self.gain = robot, distance, activation, gain
        keep = [j for j, o in enumerate(scene.obstacles) if o.name not in set(own)]
        self.obstacles = [scene.obstacles[j].hull for j in keep]
        w = [h.world_vertices for h in self.obstacles]
        self.lo = np.array([v.min(axis=0) for v in w]).reshape(-1, 3)  # (J, 3)
        self.hi = np.array([v.max(axis=0) for v in w]).reshape(-1, 3)

    def __call__(self, q: FloatArray, dq: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
        """The joint steps dq (B, n) from q (B, n), corrected to meet every link's damper, and
        (B,) which of them the guard changed."""
        r, n = self.robot, self.robot.n_joints
        changed = np.zeros(len(q), dtype=bool)
        if not self.obstacles or len(q) == 0:
            return dq, changed
        tf = r.forward_kinematics(q)  # (B, n+1, 4, 4)
        verts = r.link_vertices(q, tf)[1 : n + 1]  # links 1..n, each (B, v, 3)
        lo = np.stack([v.min(axis=1) for v in verts], 1)  # (B, n, 3)
        hi = np.stack([v.max(axis=1) for v in verts], 1)
        gap = np.maximum(
            np.maximum(self.lo[None, None] - hi[:, :, None], lo[:, :, None] - self.hi[None, None]),
            0.0,
        )  # (B, n, J, 3)
        near = np.linalg.norm(gap, axis=3) < self.activation  # a lower bound on the distance
        runs = np.flatnonzero(near.any(axis=(1, 2)))
        if runs.size == 0:
            return dq, changed
        out = dq.copy()
        axes = np.zeros((len(q), n, 3))  # joint axes (world) of the runs near an obstacle
        for m in range(n):
            axes[runs, m] = tf[runs, m + 1, :3, :3] @ r.joints[m].axis
        for b in runs:
            rows, bounds = [], []
            for k, j in zip(*np.nonzero(near[b]), strict=True):
                link = r.links[k + 1].at(tf[b, k + 1, :3, 3], tf[b, k + 1, :3, :3])
                c = signed_distance(link, self.obstacles[j])
                if c.distance >= self.activation:
                    continue
                # n · (velocity of the witness point): joint m moves it by z_m × (p − o_m).
                lever = c.point_a - tf[b, 1 : k + 2, :3, 3]  # (k+1, 3)
                row = np.zeros(n)
                row[: k + 1] = np.einsum("mi,mi->m", axes[b, : k + 1], np.cross(lever, c.normal))
                rows.append(row)
                bounds.append(-self.gain * (c.distance - self.distance))
            if rows:
                a, beta = np.array(rows), np.array(bounds)
                step = out[b]
                active = a @ step < beta - 1e-12
                changed[b] = bool(active.any())
                for _ in range(len(rows)):
                    if not active.any():
                        break
                    av = a[active]
                    step = step + av.T @ np.linalg.solve(
                        av @ av.T + 1e-12 * np.eye(len(av)), beta[active] - av @ step
                    )
                    active |= a @ step < beta - 1e-9
                out[b] = step
        return out, changed


def _limit_joint_step(robot: RobotModel, q: FloatArray, q_new: FloatArray, dt: float) -> FloatArray:
    """q_new (B, n) moved back toward q (B, n) so that no joint exceeds its top speed (each
    row's direction kept)."""
    dq = q_new - q
    ratio = np.max(np.abs(dq) / (robot.max_speed * dt), axis=1, keepdims=True)
    return robot.clip(q + dq / np.maximum(ratio, 1.0))


def track(
    sim: Simulator,
    policy: Policy,
    start: ArrayLike,
    settings: TrackSettings | None = None,
    **overrides: Any,
) -> TrackResult:
    """Drive the payload with ``policy`` from ``start`` (3,) in ``sim`` until it reaches the goal.

    Each step reads the payload position p from the simulator, asks the policy for v(p), and
    tracks the via point p + v·dt with a few damped least-squares IK iterations warm-started at
    the current joints (payload orientation held, up to a turn about the vertical when
    ``robot.free_yaw``; joint limits respected), lets the :class:`LinkGuard` correct the step
    so that no link closes in on an obstacle (``link_guard``), then limits the joint change to
    the joint speeds. With ``perturb_step`` the payload is pushed by
    ``perturbation`` (m) at that step: the arm is moved there by IK at once (a push is not
    bound by the joint speeds) and the policy resumes from wherever the push left it. This is
    :func:`track_batch` for one start, with the whole joint path kept.
    """
    x0 = np.asarray(start, dtype=np.float64)
    if x0.shape != (3,):
        raise SimulationError(f"track needs a 3D start (3,), got shape {np.shape(start)}")
    res = track_batch(sim, policy, x0[None], settings, record=True, **overrides)
    k = int(res.steps[0])
    assert res.targets is not None and res.joints is not None  # record=True
    return TrackResult(
        res.payload[: k + 1, 0],
        res.targets[: k + 1, 0],
        res.joints[: k + 1, 0],
        res.contacts[0],
        bool(res.reached[0]),
        k,
        float(res.max_tracking_error[0]),
        res.dt,
    )


@dataclass
class BatchTrackResult:
    """Simulated rollouts of a task-space policy from B starts (:func:`track_batch`)."""

    starts: FloatArray  # (B, 3) m
    payload: (
        FloatArray  # (T+1, B, 3) payload centre as the simulator reports it (frozen at the end)
    )
    reached: NDArray[np.bool_]  # (B,) within the tolerance of the goal at the end
    steps: NDArray[np.int64]  # (B,) steps each run took
    contacts: list[list[SimContact]]  # per run, every robot-obstacle contact the simulator saw
    max_tracking_error: FloatArray  # (B,) largest ‖payload − via point‖ after IK, m
    final_joints: FloatArray  # (B, n) rad
    dt: float  # s
    wall_time: float  # s
    pushes: FloatArray | None = None  # (B, 3) m, the push each run got (NaN: none)
    targets: FloatArray | None = None  # (T+1, B, 3) m, via points sent to IK (record=True)
    joints: FloatArray | None = None  # (T+1, B, n) rad, the joint path (record=True)
    guarded_steps: NDArray[np.int64] | None = None  # (B,) steps the link guard changed
    max_yaw: FloatArray | None = None  # (B,) largest |yaw| of the payload (free yaw), rad

    def __len__(self) -> int:
        return len(self.starts)

    @property
    def collided(self) -> NDArray[np.bool_]:
        """(B,) whether the simulator reported a touching or penetrating contact in the run."""
        return np.array([any(c.distance <= 0.0 for c in cs) for cs in self.contacts], dtype=bool)

    def contact_counts(self) -> dict[str, int]:
        """Runs with at least one touching/penetrating contact, per robot part."""
        out: dict[str, int] = {}
        for cs in self.contacts:
            for part in {c.robot_part for c in cs if c.distance <= 0.0}:
                out[part] = out.get(part, 0) + 1
        return out

    def summary(self) -> dict[str, Any]:
        """Counts for reports: runs, reached, collided, contacts per part, steps, wall time."""
        return {
            "runs": len(self),
            "reached": int(self.reached.sum()),
            "collided": int(self.collided.sum()),
            "contacts_by_part": self.contact_counts(),
            "median_steps": float(np.median(self.steps)) if len(self) else 0.0,
            "max_tracking_error_m": float(self.max_tracking_error.max()) if len(self) else 0.0,
            "runs_guarded": int(np.count_nonzero(self.guarded_steps))
            if self.guarded_steps is not None
            else 0,
            "max_yaw_deg": float(np.degrees(self.max_yaw.max()))
            if self.max_yaw is not None and len(self)
            else 0.0,
            "wall_time_s": self.wall_time,
        }


def track_batch(
    sim: Simulator,
    policy: Policy,
    starts: ArrayLike,
    settings: TrackSettings | None = None,
    perturbations: ArrayLike | None = None,
    free_pushes: bool = False,
    record: bool = False,
    **overrides: Any,
) -> BatchTrackResult:
    """:func:`track` from every start (B, 3) at once: the same control law, vectorised.

    All runs advance in lockstep: one batched policy call and one batched damped least-squares
    IK step per control period for the runs still going, then the simulator is set to each run's
    joints in turn to read its payload position and its contacts (the simulator stays the
    judge of every step of every run). A run stops when it reaches the goal or after ``steps``
    steps. The push of ``perturb_step`` applies to every run that is still going then: the
    settings' ``perturbation`` (3,) for all, or ``perturbations`` (B, 3), one per run, m. With
    ``free_pushes`` a push that would put the payload where it is not free (closer than d_safe
    to an obstacle, or outside the limits) is turned about the vertical axis in steps of 45°
    until it does not (a push test is about recovering from a displacement, not about being
    shoved into the shelf); a run with no such direction is not pushed. ``pushes`` in the
    result holds the push each run got (NaN: none, or not running at that step). ``record``
    keeps the joint path and the commanded via points too (``joints``, ``targets``).
    """
    import time

    t0 = time.perf_counter()
    s = build_settings(TrackSettings, settings, **overrides)
    scene, robot = sim.scene, sim.robot
    ev = scene.evaluation
    dt = float(ev.dt if s.dt is None else s.dt)
    steps = int(ev.steps if s.steps is None else s.steps)
    tol = float(ev.tolerance if s.tolerance is None else s.tolerance)
    x0 = np.atleast_2d(np.asarray(starts, dtype=np.float64))
    if x0.ndim != 2 or x0.shape[1] != 3 or policy.dimension != 3:
        raise SimulationError(
            f"track_batch needs starts (B, 3) and a 3D policy, got starts {np.shape(starts)} "
            f"and a {policy.dimension}D policy"
        )
    if not np.all(np.isfinite(x0)):
        raise SimulationError("track_batch: starts contain NaN or infinite values")
    B = len(x0)
    ik_full = IKSettings()  # placing the arm (start, push): converge tightly
    # The arm starts with the payload at its held orientation where it can (the demonstrations'
    # start configurations); a free yaw takes over where it cannot.
    init = solve_ik(robot, x0, settings=ik_full, free_yaw=False)
    if robot.free_yaw and not init.success.all():
        miss = ~init.success
        again = solve_ik(robot, x0[miss], q0=init.q[miss], settings=ik_full)
        init.q[miss], init.success[miss] = again.q, again.success
        init.position_error[miss] = again.position_error
    if not init.success.all():
        bad = int(np.flatnonzero(~init.success)[0])
        raise SimulationError(
            f"{int((~init.success).sum())} of {B} starts are out of the arm's reach, first "
            f"{x0[bad].tolist()} (IK error {init.position_error[bad]:.3g} m)"
        )
    ik_step = IKSettings(damping=s.ik_damping, iterations=s.ik_iterations, tolerance=1e-9)
    guard = (
        LinkGuard(robot, scene, s.guard_distance, s.guard_activation, s.guard_gain)
        if s.link_guard
        else None
    )
    goal = np.asarray(policy.goal, dtype=np.float64)
    if perturbations is None:
        push = np.broadcast_to(np.asarray(s.perturbation, dtype=np.float64).reshape(3), (B, 3))
    else:
        push = np.asarray(perturbations, dtype=np.float64)
        if push.shape != (B, 3) or not np.all(np.isfinite(push)):
            raise SimulationError(
                f"perturbations must be finite with shape ({B}, 3), got {np.shape(perturbations)}"
            )
    q = init.q.copy()
    applied = np.full((B, 3), np.nan)
    p = np.empty((B, 3))
    contacts: list[list[SimContact]] = [[] for _ in range(B)]

    def observe(idx: NDArray[np.intp], k: int) -> None:
        for b in idx:
            sim.set_joints(q[b])
            p[b] = sim.payload_position()
            contacts[b].extend(sim.contacts(k))

    observe(np.arange(B), 0)
    path = [p.copy()]
    via = [x0.copy()] if record else []  # the via point each run was sent to (the start first)
    jpath = [q.copy()] if record else []
    n_steps = np.zeros(B, dtype=np.int64)
    worst = np.zeros(B)
    guarded = np.zeros(B, dtype=np.int64)
    yaw = np.zeros(B)

    def turned(idx: NDArray[np.intp]) -> None:
        if robot.free_yaw:
            r = robot.flange(q[idx])[:, :3, :3]
            yaw[idx] = np.maximum(yaw[idx], np.abs(tilt_and_yaw(r, robot.payload_rotation)[1]))

    turned(np.arange(B))
    done = np.linalg.norm(p - goal, axis=1) <= tol
    k = 0
    while k < steps and not done.all():
        idx = np.flatnonzero(~done)
        pa, qa = p[idx], q[idx]
        if s.perturb_step is not None and k == s.perturb_step:
            dx = push[idx].copy()
            if free_pushes:
                dx = _free_pushes(scene, pa, dx)
            applied[idx] = dx
            dx = np.nan_to_num(dx)
            target = pa + dx
            q_new = solve_ik(robot, target, q0=qa, settings=ik_full).q
        else:
            v = np.asarray(policy(pa), dtype=np.float64).reshape(len(idx), 3)
            target = pa + v * dt
            q_new = solve_ik(robot, target, q0=qa, settings=ik_step).q
            q_new = _limit_joint_step(robot, qa, q_new, dt)
            if guard is not None:
                dq, changed = guard(qa, q_new - qa)
                q_new = _limit_joint_step(robot, qa, qa + dq, dt)
                guarded[idx] += changed
        q[idx] = q_new
        k += 1
        observe(idx, k)
        worst[idx] = np.maximum(worst[idx], np.linalg.norm(p[idx] - target, axis=1))
        turned(idx)
        n_steps[idx] = k
        done[idx] = np.linalg.norm(p[idx] - goal, axis=1) <= tol
        path.append(p.copy())
        if record:
            via.append(via[-1].copy())
            via[-1][idx] = target
            jpath.append(q.copy())
    return BatchTrackResult(
        x0,
        np.array(path),
        done.copy(),
        n_steps,
        contacts,
        worst,
        q.copy(),
        dt,
        time.perf_counter() - t0,
        applied,
        np.array(via) if record else None,
        np.array(jpath) if record else None,
        guarded,
        yaw,
    )


# --------------------------------------------------------------------------------------------
# Animation
# --------------------------------------------------------------------------------------------


def write_gif(
    frames: Sequence[NDArray[np.uint8]], path: str | os.PathLike[str], fps: float = 20.0
) -> Path:
    """Write RGB frames (H, W, 3) as a looping GIF at ``fps``, atomically."""
    from PIL import Image

    if not frames:
        raise SimulationError("write_gif: no frames")
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    with atomic_path(path, suffix=".gif") as tmp:
        images[0].save(
            tmp,
            format="GIF",
            save_all=True,
            append_images=images[1:],
            duration=max(1, round(1000.0 / fps)),
            loop=0,
        )
    return Path(path)


def render_rollout(
    sim: Simulator,
    result: TrackResult,
    path: str | os.PathLike[str] | None = None,
    frames: int = 40,
    fps: float = 20.0,
) -> list[NDArray[np.uint8]]:
    """Replay ``result``'s joint path in ``sim`` and render ``frames`` evenly spaced frames
    (start marked green, goal orange); with ``path``, also write them as a GIF."""
    idx = np.unique(np.linspace(0, len(result.joints) - 1, max(frames, 2)).round().astype(int))
    markers = [(result.payload[0], "start"), (sim.scene.goal, "goal")]
    images = []
    for i in idx:
        sim.set_joints(result.joints[i])
        images.append(sim.render(markers))
    if path is not None:
        write_gif(images, path, fps)
    return images


def robot_clearance(
    robot: RobotModel,
    scene: Scene,
    q: ArrayLike,
    robot_obstacles: Sequence[str] = ("robot_base",),
) -> FloatArray:
    """Signed distance (B, n_hulls, n_obstacles) in m of every moving robot hull (links 1..n
    and the payload, in the order of ``robot.hull_names[1:]``) to every obstacle at q (B, n),
    through coal; used to cross-check the simulator's contacts. Pairs of a link with one of
    ``robot_obstacles`` (part of the robot itself) are +inf, as the simulator ignores them."""

    qa = np.atleast_2d(np.asarray(q, dtype=np.float64))
    tf = robot.forward_kinematics(qa)  # (B, n+1, 4, 4)
    hulls = [*robot.links[1:], robot.payload_hull]
    frames = [*range(1, robot.n_joints + 1), robot.n_joints]
    names = robot.hull_names[1:]
    own = set(robot_obstacles)
    out = np.full((len(qa), len(hulls), len(scene.obstacles)), np.inf)
    for b in range(len(qa)):
        for k, (h, i) in enumerate(zip(hulls, frames, strict=True)):
            placed = h.at(tf[b, i, :3, 3], tf[b, i, :3, :3])  # shares the coal geometry
            for j, obs in enumerate(scene.obstacles):
                if names[k] != "payload" and obs.name in own:
                    continue
                out[b, k, j] = signed_distance(placed, obs.hull).distance
    return out


__all__ = [
    "BACKENDS",
    "BatchTrackResult",
    "LinkGuard",
    "MujocoSimulator",
    "PybulletSimulator",
    "SimContact",
    "SimulationError",
    "Simulator",
    "TrackResult",
    "TrackSettings",
    "build_mjcf",
    "render_rollout",
    "robot_clearance",
    "simulator",
    "track",
    "track_batch",
    "write_gif",
]
