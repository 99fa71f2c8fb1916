"""A PyBullet arm with dynamics behind the :class:`~lyapunov_policy.control.robot.Robot` interface.

The multibody of :class:`~lyapunov_policy.arm.sim.PybulletSimulator` (one convex mesh per
link hull, the payload, static obstacles) driven by ``VELOCITY_CONTROL`` motors with torque
limits and stepped with ``stepSimulation`` at ``physics_dt``; no gravity (the Meca500's drives
compensate it). Links do not collide with the robot's own base box (``robot_obstacles``); the
payload does. Contacts are Bullet's closest points (about 2 mm conservative, see the
simulator).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.arm.robot import RobotModel
from lyapunov_policy.arm.sim import PybulletSimulator, SimulationError
from lyapunov_policy.control.robot import JointState, Robot, RobotContact
from lyapunov_policy.scene.scene import Scene

#: Motor torque limits per joint, N·m.
MOTOR_TORQUES = (25.0, 25.0, 12.0, 4.0, 4.0, 2.0)


class PybulletRobot(Robot):
    """``model`` in ``scene`` in PyBullet with velocity motors, started at ``start`` (n,) rad
    (default the model's rest); stepped at ``physics_dt`` (s)."""

    simulated = True

    def __init__(
        self,
        model: RobotModel,
        scene: Scene,
        start: ArrayLike | None = None,
        physics_dt: float = 1.0 / 480.0,
        torques: Sequence[float] = MOTOR_TORQUES,
        robot_obstacles: Sequence[str] = ("robot_base",),
    ) -> None:
        if len(torques) != model.n_joints:
            raise SimulationError(f"PybulletRobot needs {model.n_joints} torque limits")
        self.model, self.scene = model, scene
        self.sim = PybulletSimulator(model, scene, robot_obstacles=robot_obstacles)
        p, cid, body = self.sim._p, self.sim._cid, self.sim._body
        self._p, self._cid, self._body = p, cid, body
        self.physics_dt = float(physics_dt)
        p.setTimeStep(self.physics_dt, physicsClientId=cid)
        p.setGravity(0.0, 0.0, 0.0, physicsClientId=cid)
        own = {o.name for o in scene.obstacles} & set(robot_obstacles)
        for j, obs in enumerate(scene.obstacles):
            if obs.name in own:
                for link in range(model.n_joints):  # the payload (link n) still meets it
                    p.setCollisionFilterPair(
                        body, self.sim._obstacle_bodies[j], link, -1, 0, physicsClientId=cid
                    )
        q0 = model.rest if start is None else np.asarray(start, dtype=np.float64)
        self.sim.set_joints(model.clip(q0.reshape(model.n_joints)))
        self._joints = list(range(model.n_joints))
        self._forces = [float(t) for t in torques]
        self.time = 0.0
        self._contacts: list[RobotContact] = []
        self.command_velocity(np.zeros(model.n_joints))

    def read_state(self) -> JointState:
        states = self._p.getJointStates(self._body, self._joints, physicsClientId=self._cid)
        q = np.array([s[0] for s in states])
        dq = np.array([s[1] for s in states])
        return JointState(q, dq, self.time)

    def command_velocity(self, dq: ArrayLike) -> None:
        v = np.asarray(dq, dtype=np.float64).reshape(self.model.n_joints)
        if not np.all(np.isfinite(v)):
            raise SimulationError(f"joint velocity command is not finite: {v.tolist()}")
        v = np.clip(v, -self.model.max_speed, self.model.max_speed)
        self._p.setJointMotorControlArray(
            self._body,
            self._joints,
            self._p.VELOCITY_CONTROL,
            targetVelocities=v.tolist(),
            forces=self._forces,
            physicsClientId=self._cid,
        )

    def stop(self) -> None:
        self.command_velocity(np.zeros(self.model.n_joints))

    def advance(self, dt: float) -> None:
        for _ in range(max(1, round(dt / self.physics_dt))):
            self._p.stepSimulation(physicsClientId=self._cid)
            self.time += self.physics_dt
        q = self.read_state().q
        self.sim._q = q  # the simulator's record of its joints, for its own queries
        for c in self.sim.contacts():
            if c.distance <= 0.0:
                self._contacts.append(RobotContact(c.robot_part, c.obstacle, c.distance, self.time))

    def contacts(self) -> list[RobotContact]:
        out, self._contacts = self._contacts, []
        return out

    def close(self) -> None:
        self.sim.close()


__all__ = ["MOTOR_TORQUES", "PybulletRobot"]
