"""A MuJoCo arm with dynamics behind the :class:`~lyapunov_policy.control.robot.Robot` interface.

The model is the simulator's MJCF (:func:`~lyapunov_policy.arm.sim.build_mjcf`: one convex mesh
per link hull, the payload, the scene's obstacles), made dynamic: link masses from their hulls
(density ``density``), gravity compensated (``gravcomp``, as the Meca500's drives do), joint
damping and armature, and one velocity servo per joint with a first-order command lag,
``kv`` gains and torque limits; commands are clipped to the joint speed limits. It is stepped
with ``mj_step`` at ``physics_dt``, so commands take effect with lag, the arm stops at contacts
instead of passing through, and :meth:`MujocoRobot.push` applies an external force to the
payload for a while (``xfrc_applied``) rather than moving the arm by IK.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.arm.robot import FloatArray, RobotModel
from lyapunov_policy.arm.sim import SimulationError, build_mjcf
from lyapunov_policy.control.robot import JointState, Robot, RobotContact
from lyapunov_policy.scene.scene import Scene

#: Velocity-servo gains per joint, N·m·s/rad, and torque limits, N·m (Meca500-like: the
#: shoulder and elbow carry the arm, the wrist joints are light).
SERVO_GAINS = (6.0, 6.0, 4.0, 0.8, 0.8, 0.3)
TORQUE_LIMITS = (25.0, 25.0, 12.0, 4.0, 4.0, 2.0)


def _import_mujoco() -> Any:
    try:
        import mujoco
    except ImportError as exc:
        raise SimulationError(
            "the MuJoCo robot needs the 'mujoco' package: pip install 'lyapunov-policy[sim]'"
        ) from exc
    return mujoco


def dynamic_mjcf(
    model: RobotModel,
    scene: Scene,
    physics_dt: float = 0.001,
    lag: float = 0.01,
    gains: Sequence[float] = SERVO_GAINS,
    torques: Sequence[float] = TORQUE_LIMITS,
    density: float = 1000.0,
    robot_obstacles: Sequence[str] = ("robot_base",),
) -> str:
    """The MJCF of :func:`build_mjcf` with dynamics (see the module docstring): timestep
    ``physics_dt`` (s), command lag ``lag`` (s, the servo's filter time constant), ``gains``
    (n,) N·m·s/rad, ``torques`` (n,) N·m. Links collide with the obstacles but those of
    ``robot_obstacles`` (the base box, part of the robot), which only the payload meets."""
    n = model.n_joints
    if len(gains) != n or len(torques) != n:
        raise SimulationError(f"dynamic_mjcf needs {n} gains and {n} torque limits")
    xml = build_mjcf(model, scene)
    xml = re.sub(r'<option timestep="[^"]*"/>', f'<option timestep="{physics_dt:.9g}"/>', xml)
    xml = xml.replace(
        '<compiler angle="radian" autolimits="true"/>',
        f'<compiler angle="radian" autolimits="true"/><default><geom density="{density:.9g}"/>'
        "</default>",
    )
    for name in model.link_names[1:]:
        xml = xml.replace(f'<body name="{name}" ', f'<body name="{name}" gravcomp="1" ')
    xml = xml.replace('limited="true"/>', 'limited="true" damping="0.02" armature="0.002"/>')
    for obs in robot_obstacles:  # the base box meets the payload only (contype 2)
        xml = xml.replace(f'name="obstacle:{obs}" ', f'name="obstacle:{obs}" ', 1)
        xml = re.sub(
            rf'(<geom name="obstacle:{re.escape(obs)}"[^>]*?)conaffinity="1"',
            r'\1conaffinity="2"',
            xml,
        )
    xml = re.sub(r'(<geom name="robot:payload"[^>]*?)contype="1"', r'\1contype="3"', xml)
    servos = "".join(
        f'<general name="servo:{j.name}" joint="{j.name}" dyntype="filter" dynprm="{lag:.9g}" '
        f'gainprm="{kv:.9g}" biastype="affine" biasprm="0 0 {-kv:.9g}" '
        f'ctrlrange="{-j.max_speed:.9g} {j.max_speed:.9g}" '
        f'forcerange="{-t:.9g} {t:.9g}"/>'
        for j, kv, t in zip(model.joints, gains, torques, strict=True)
    )
    return xml.replace("</mujoco>", f"<actuator>{servos}</actuator>\n</mujoco>")


class MujocoRobot(Robot):
    """``model`` in ``scene`` simulated with dynamics (:func:`dynamic_mjcf`), started at the
    joints ``start`` (n,) rad (default the model's rest), at rest. ``options`` go to
    :func:`dynamic_mjcf` (``physics_dt``, ``lag``, ``gains``, ``torques``, ``density``)."""

    simulated = True

    def __init__(
        self,
        model: RobotModel,
        scene: Scene,
        start: ArrayLike | None = None,
        robot_obstacles: Sequence[str] = ("robot_base",),
        **options: Any,
    ) -> None:
        mujoco = _import_mujoco()
        self._mj = mujoco
        self.model, self.scene = model, scene
        self.xml = dynamic_mjcf(model, scene, robot_obstacles=robot_obstacles, **options)
        self.mj_model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.mj_model)
        q0 = model.rest if start is None else np.asarray(start, dtype=np.float64)
        self.data.qpos[:] = model.clip(q0.reshape(model.n_joints))
        mujoco.mj_forward(self.mj_model, self.data)
        names = [self.mj_model.geom(i).name for i in range(self.mj_model.ngeom)]
        own = set(robot_obstacles)
        base = model.link_names[0]
        self._pairs: dict[tuple[int, int], tuple[str, str]] = {}
        for i, a in enumerate(names):
            for j, b in enumerate(names):
                if not (a.startswith("robot:") and b.startswith("obstacle:")):
                    continue
                part, obs = a.split(":", 1)[1], b.split(":", 1)[1]
                if part == base or (part != "payload" and obs in own):
                    continue
                self._pairs[(i, j)] = self._pairs[(j, i)] = (part, obs)
        self._flange = self.mj_model.body(model.link_names[-1]).id
        self._site = self.mj_model.site("payload_centre").id
        self._push = np.zeros(3)
        self._push_until = -1.0
        self._contacts: list[RobotContact] = []

    def read_state(self) -> JointState:
        d = self.data
        return JointState(np.array(d.qpos), np.array(d.qvel), float(d.time))

    def command_velocity(self, dq: ArrayLike) -> None:
        v = np.asarray(dq, dtype=np.float64).reshape(self.model.n_joints)
        if not np.all(np.isfinite(v)):
            raise SimulationError(f"joint velocity command is not finite: {v.tolist()}")
        self.data.ctrl[:] = np.clip(v, -self.model.max_speed, self.model.max_speed)

    def stop(self) -> None:
        self.data.ctrl[:] = 0.0

    def push(self, force: ArrayLike, duration: float) -> None:
        """Apply ``force`` (3,) N (world) at the payload centre for ``duration`` s from now."""
        self._push = np.asarray(force, dtype=np.float64).reshape(3)
        self._push_until = float(self.data.time) + float(duration)

    def advance(self, dt: float) -> None:
        mj, m, d = self._mj, self.mj_model, self.data
        steps = max(1, round(dt / m.opt.timestep))
        for _ in range(steps):
            d.xfrc_applied[:] = 0.0
            if d.time < self._push_until:
                lever = d.site_xpos[self._site] - d.xipos[self._flange]  # force at the payload
                d.xfrc_applied[self._flange, :3] = self._push
                d.xfrc_applied[self._flange, 3:] = np.cross(lever, self._push)
            mj.mj_step(m, d)
            self._collect()
        d.xfrc_applied[:] = 0.0

    def _collect(self) -> None:
        d = self.data
        for c in range(d.ncon):
            con = d.contact[c]
            pair = self._pairs.get((int(con.geom1), int(con.geom2)))
            if pair is not None and con.dist <= 0.0:
                self._contacts.append(RobotContact(pair[0], pair[1], float(con.dist), d.time))

    def contacts(self) -> list[RobotContact]:
        out, self._contacts = self._contacts, []
        return out

    def payload_position(self) -> FloatArray:
        """The payload centre (3,) in the simulation, m."""
        return np.array(self.data.site_xpos[self._site])


__all__ = ["SERVO_GAINS", "TORQUE_LIMITS", "MujocoRobot", "dynamic_mjcf"]
