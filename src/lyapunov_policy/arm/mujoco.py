"""The MuJoCo back end (the default; ``mujoco`` extra) of the :class:`Simulator` interface.

:func:`build_mjcf` writes the MJCF from the project's robot model (one convex mesh per link
hull and the payload) and the scene's obstacle hulls; it never reads a robot description file.
Rendering is headless: ``MUJOCO_GL`` is chosen at import (:data:`GL_BACKEND`: EGL first, then
OSMesa).
An obstacle with a motion is a mocap body (its hull in the body frame about its pivot), which
:meth:`MujocoSimulator.set_time` moves to the motion's pose at a time.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.arm.robot import FloatArray, RobotModel
from lyapunov_policy.arm.simulator import (
    LINK_RGBA,
    MARKER_RADIUS,
    PAYLOAD_RGBA,
    SimContact,
    Simulator,
    check_3d,
    default_camera,
    fmt_numbers,
    marker_rgba,
    obstacle_rgba,
    quat_wxyz,
)
from lyapunov_policy.errors import SimulationError
from lyapunov_policy.scene.scene import Scene


def _import_mujoco() -> Any:
    try:
        import mujoco
    except ImportError as exc:
        raise SimulationError(
            "the MuJoCo simulator needs the 'mujoco' package: pip install 'lyapunov-policy[sim]'"
        ) from exc
    return mujoco


def fmt_ints(a: ArrayLike) -> str:
    """Integers separated by spaces (MJCF mesh faces)."""
    return " ".join(str(int(v)) for v in np.asarray(a).ravel())


def _obstacle_elements(scene: Scene, margin: float) -> tuple[list[str], list[str]]:
    """The obstacles' mesh assets and world elements: a geom of the world for a static
    obstacle, a mocap body ``moving:<name>`` at its home pivot (the hull in the body frame)
    for a moving one."""
    assets, world = [], []
    for k, obs in enumerate(scene.obstacles):
        rgba = fmt_numbers(obstacle_rgba(obs.name))
        obs_geom = (
            f'<geom name="obstacle:{obs.name}" type="mesh" mesh="obs{k}" rgba="{rgba}" '
            f'contype="0" conaffinity="1" margin="{margin:.9g}"/>'
        )
        if obs.motion is None:
            assets.append(f'<mesh name="obs{k}" vertex="{fmt_numbers(obs.hull.world_vertices)}"/>')
            world.append(obs_geom)
            continue
        local = obs.hull.world_vertices - obs.pivot
        assets.append(f'<mesh name="obs{k}" vertex="{fmt_numbers(local)}"/>')
        world.append(
            f'<body name="moving:{obs.name}" mocap="true" pos="{fmt_numbers(obs.pivot)}">'
            f"{obs_geom}</body>"
        )
    return assets, world


def build_mjcf(robot: RobotModel, scene: Scene, margin: float = 0.0) -> str:
    """MJCF text of ``robot`` in ``scene``: obstacles as world geoms, one body per link with its
    hull as a convex mesh, the payload on the flange. Robot geoms collide only with obstacle
    geoms (contype/conaffinity), with contact ``margin`` (m). A moving obstacle is a mocap
    body ``moving:<name>`` at its home pivot, its hull in the body frame."""
    check_3d(scene)
    assets, world = _obstacle_elements(scene, margin)
    hulls = [*robot.links, robot.payload_hull]
    names = robot.hull_names
    for k, h in enumerate(hulls):
        assets.append(f'<mesh name="hull{k}" vertex="{fmt_numbers(h.world_vertices)}"/>')
    meshes = robot.link_meshes
    # With the links' real surfaces, frames draw those (visual geoms that never collide) and
    # the link hulls, which still give every contact, go to geom group 3 (not drawn).
    for k, (v, f) in enumerate(meshes or ()):
        assets.append(
            f'<mesh name="surface{k}" vertex="{fmt_numbers(v)}" face="{fmt_ints(f)}" '
            'inertia="shell"/>'
        )

    def geom(k: int, rgba: str) -> str:
        hidden = ' group="3"' if meshes is not None and k < len(meshes) else ""
        out = (
            f'<geom name="robot:{names[k]}" type="mesh" mesh="hull{k}" rgba="{rgba}" '
            f'contype="1" conaffinity="0" margin="{margin:.9g}"{hidden}/>'
        )
        if hidden:
            out += (
                f'<geom name="surface_{k}" type="mesh" mesh="surface{k}" rgba="{rgba}" '
                'contype="0" conaffinity="0" mass="0"/>'
            )
        return out

    tb = robot.T_world_base
    quat = fmt_numbers(quat_wxyz(tb[:3, :3]))
    body = f'<body name="{names[0]}" pos="{fmt_numbers(tb[:3, 3])}" quat="{quat}">' + geom(
        0, fmt_numbers(LINK_RGBA)
    )
    closing = "</body>"
    for i, j in enumerate(robot.joints):
        body += (
            f'<body name="{names[i + 1]}" pos="{fmt_numbers(j.origin)}">'
            f'<joint name="{j.name}" type="hinge" axis="{fmt_numbers(j.axis)}" '
            f'range="{j.lower:.9g} {j.upper:.9g}" limited="true"/>'
            + geom(i + 1, fmt_numbers(LINK_RGBA))
        )
        closing += "</body>"
    n = robot.n_joints
    body += geom(n + 1, fmt_numbers(PAYLOAD_RGBA))
    body += f'<site name="payload_centre" pos="{fmt_numbers(robot.payload.offset)}" size="0.002"/>'
    world.append(body + closing)
    lo, hi = scene.lower, scene.upper
    centre = (lo + hi) / 2
    top_light = fmt_numbers(centre + np.array([0.0, 0.0, 1.0]))
    side_light = fmt_numbers(centre + np.array([-0.6, -0.6, 0.8]))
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
        self.camera = camera or default_camera(scene)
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
        self._mocap = [  # (scene index, mocap index) of each moving obstacle
            (j, int(self.model.body_mocapid[self.model.body(f"moving:{o.name}").id]))
            for j, o in enumerate(scene.obstacles)
            if o.motion is not None
        ]
        self.time = 0.0
        self.set_joints(robot.clip(robot.rest))

    def set_time(self, t: float) -> None:
        """Move every moving obstacle's mocap body to its pose at time ``t`` (s) and update the
        contacts (a scene without motions: only the clock)."""
        if not np.isfinite(t):
            raise SimulationError(f"simulator time must be finite, got {t!r}")
        self.time = float(t)
        if not self._mocap:
            return
        st = self.scene.obstacle_states(self.time)
        for j, m in self._mocap:
            self.data.mocap_pos[m] = st.pivots[j]
            self.data.mocap_quat[m] = _quat(st.rotations[j])
        self._mj.mj_fwdPosition(self.model, self.data)

    def set_joints(self, q: ArrayLike) -> None:
        self.data.qpos[:] = self._checked_joints(q)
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
            rgba = np.array(marker_rgba(kind))
            mujoco.mjv_initGeom(
                scn.geoms[scn.ngeom],
                mujoco.mjtGeom.mjGEOM_SPHERE,
                np.array([MARKER_RADIUS, 0.0, 0.0]),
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


def _quat(r: FloatArray) -> FloatArray:
    """Unit quaternion (w, x, y, z) (4,) of a rotation matrix (3, 3), full precision."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(r).as_quat()
    return np.array([w, x, y, z])


__all__ = ["GL_BACKEND", "MujocoSimulator", "build_mjcf"]
