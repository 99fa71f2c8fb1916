"""IK back ends behind one interface: the project's own solver and two QP IK libraries.

Every back end (:data:`IK_BACKENDS`, made by :func:`ik_backend`) does two things for the payload
centre of a :class:`~lyapunov_policy.arm.robot.RobotModel`, holding the payload's orientation
the way :func:`~lyapunov_policy.arm.ik.solve_ik` does (``robot.payload_rotation``; only its tilt
with ``robot.free_yaw``; the position alone where ``robot.hold_orientation`` is false):

* :meth:`IKBackend.solve`: joints that put the payload at a target, from a seed (an
  :class:`~lyapunov_policy.arm.ik.IKResult`, judged by :func:`~lyapunov_policy.arm.ik.ik_errors`
  for every back end alike);
* :meth:`IKBackend.step`: one control period of differential tracking toward a via point, within
  the joint limits and the joint speeds (:meth:`IKBackend.joint_velocity` is the same step as a
  joint velocity for a task-space velocity).

``"builtin"`` is :func:`~lyapunov_policy.arm.ik.solve_ik` (damped least squares with joint
clamping, batched). ``"mink"`` (MuJoCo, package ``mink``) and ``"pink"`` (Pinocchio, package
``pin-pink``) solve a quadratic program per configuration, min ‖W (J Δq − e)‖² + μ ‖Δq‖² with
the joint limits and the joint speeds as inequalities (solver daqp through qpsolvers). Their
models are built from the RobotModel itself (its joint table, base pose and payload offset), so
they work for any arm the project has, URDF or not, and agree with its forward kinematics.
mink can also keep the links off a scene's obstacles in the QP (:class:`MinkBackend`
``scene=``; benchmarks/bench_ik.py measures it against the LinkGuard).

Shapes are batch first: q (B, n) rad, targets (B, 3) m.
"""

from __future__ import annotations

import importlib
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from lyapunov_policy.arm.ik import IKResult, IKSettings, _warm_start, ik_errors, solve_ik
from lyapunov_policy.arm.robot import FloatArray, RobotModel
from lyapunov_policy.errors import RobotError
from lyapunov_policy.scene.scene import Scene

#: IK back ends by the name :func:`ik_backend` and ``TrackSettings.ik`` take.
IK_BACKENDS = ("builtin", "mink", "pink")

#: The package each library back end needs (pip name), by back end.
PACKAGES = {"mink": ("mink", "mink"), "pink": ("pink", "pin-pink")}

#: The QP solver of the library back ends (qpsolvers name; daqp comes with mink).
QP_SOLVER = "daqp"


def import_backend(name: str) -> Any:
    """The module of a library back end (``mink`` or ``pink``), or RobotError naming the package
    to install when it is missing."""
    module, package = PACKAGES[name]
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise RobotError(
            f"the {name!r} IK backend needs the {package!r} package: pip install {package} "
            f"(or pip install 'lyapunov-policy[ik]'); missing: {exc}"
        ) from None


def limit_joint_step(robot: RobotModel, q: FloatArray, q_new: FloatArray, dt: float) -> FloatArray:
    """q_new (B, n) moved back toward q (B, n) so that no joint exceeds its top speed over
    ``dt`` (s) (each row's direction kept), within the joint limits."""
    dq = q_new - q
    ratio = np.max(np.abs(dq) / (robot.max_speed * dt), axis=1, keepdims=True)
    return robot.clip(q + dq / np.maximum(ratio, 1.0))


class IKBackend(ABC):
    """IK of ``robot``'s payload centre (see the module docstring). ``orientation`` False solves
    for the position alone; ``free_yaw`` (default ``robot.free_yaw``) holds only the tilt."""

    name = ""

    def __init__(
        self, robot: RobotModel, orientation: bool = True, free_yaw: bool | None = None
    ) -> None:
        self.robot = robot
        self.orientation = bool(orientation and robot.hold_orientation)
        self.free_yaw = bool(robot.free_yaw if free_yaw is None else free_yaw) and self.orientation

    def _settings(self, **overrides: Any) -> IKSettings:
        return IKSettings(orientation=self.orientation, free_yaw=self.free_yaw, **overrides)

    def _targets(self, target: ArrayLike, q0: ArrayLike | None) -> tuple[FloatArray, FloatArray]:
        """Targets (B, 3) and warm starts (B, n) within the limits (those of solve_ik);
        RobotError for bad shapes."""
        x = np.atleast_2d(np.asarray(target, dtype=np.float64))
        if x.ndim != 2 or x.shape[1] != 3 or not np.all(np.isfinite(x)):
            raise RobotError(f"IK targets must be finite with shape (B, 3), got {np.shape(target)}")
        return x, _warm_start(self.robot, q0, len(x))

    def result(self, q: FloatArray, target: FloatArray, iterations: int, s: IKSettings) -> IKResult:
        """The :class:`IKResult` of joints q (B, n) for ``target`` (B, 3), judged by the
        robot's own kinematics (:func:`ik_errors`) with the tolerances of ``s``."""
        e = ik_errors(self.robot, q, target, self.orientation, self.free_yaw)
        rows = slice(3, 5) if self.free_yaw else slice(3, 6)
        pe = np.linalg.norm(e[:, :3], axis=1)
        oe = np.linalg.norm(e[:, rows], axis=1)
        ok = (pe <= s.tolerance) & (oe <= s.orientation_tolerance)
        return IKResult(q, pe, oe, iterations, ok, e[:, 5] if self.free_yaw else np.zeros(len(q)))

    @abstractmethod
    def solve(self, target: ArrayLike, q0: ArrayLike | None = None, **overrides: Any) -> IKResult:
        """Joints (B, n) that put the payload centre at ``target`` (B, 3) or (3,), m, from the
        warm starts ``q0`` ((n,) or (B, n); default robot.rest). ``overrides`` are
        :class:`IKSettings` fields (``tolerance``, ``orientation_tolerance``, ``iterations``,
        ``max_step``; ``damping`` for the builtin). The result respects the joint limits."""

    @abstractmethod
    def step(self, q: ArrayLike, target: ArrayLike, dt: float) -> FloatArray:
        """Joints (B, n) one control period ``dt`` (s) after q (B, n), moving the payload toward
        the via points ``target`` (B, 3), m, within the joint limits and the joint speeds."""

    def joint_velocity(self, q: ArrayLike, velocity: ArrayLike, dt: float) -> FloatArray:
        """Joint velocities (B, n), rad/s, that move the payload at ``velocity`` (B, 3), m/s,
        over ``dt`` (s) from q (B, n): :meth:`step` toward p(q) + velocity·dt."""
        qa = self.robot._q(q)[0]
        v = np.broadcast_to(np.asarray(velocity, dtype=np.float64), (len(qa), 3))
        target = self.robot.payload_position(qa) + v * dt
        return (self.step(qa, target, dt) - qa) / dt


class BuiltinBackend(IKBackend):
    """:func:`~lyapunov_policy.arm.ik.solve_ik`, batched: ``damping`` (λ) and ``iterations``
    damped least-squares iterations per tracking step, then the joint speeds
    (:func:`limit_joint_step`): the tracker's control law."""

    name = "builtin"

    def __init__(
        self,
        robot: RobotModel,
        orientation: bool = True,
        free_yaw: bool | None = None,
        damping: float = 1e-3,
        iterations: int = 4,
    ) -> None:
        super().__init__(robot, orientation, free_yaw)
        self.step_settings = self._settings(damping=damping, iterations=iterations, tolerance=1e-9)

    def solve(self, target: ArrayLike, q0: ArrayLike | None = None, **overrides: Any) -> IKResult:
        return solve_ik(self.robot, target, q0, self._settings(**overrides))

    def step(self, q: ArrayLike, target: ArrayLike, dt: float) -> FloatArray:
        qa = self.robot._q(q)[0]
        q_new = solve_ik(self.robot, target, q0=qa, settings=self.step_settings).q
        return limit_joint_step(self.robot, qa, q_new, dt)


class _QPBackend(IKBackend):
    """A QP IK library on one configuration at a time: a frame task on the payload frame (whose
    axes are the world's at the held orientation, so that a free yaw is its z), joint limits and
    joint speeds as inequalities. ``damping`` is the QP's Levenberg-Marquardt term μ. With a
    free yaw the task's orientation is the untilted current one turned back by the share
    ``yaw_gain`` of its yaw, at most ``yaw_rate`` (rad/s) times the step (0.2 rad per IK
    iteration), and its yaw row weighs ``yaw_cost`` against 1 for the position (m) and tilt
    rows: the yaw gives way to the position where both cannot be met (near a joint limit), and a
    far-off yaw target never bends the position rows of the SE(3) error. ``posture_cost`` is
    the pull toward robot.rest when only the position is held."""

    def __init__(
        self,
        robot: RobotModel,
        orientation: bool = True,
        free_yaw: bool | None = None,
        damping: float = 1e-6,
        yaw_cost: float = 0.01,
        yaw_gain: float = 0.5,
        yaw_rate: float = 1.0,
        posture_cost: float = 1e-5,
    ) -> None:
        super().__init__(robot, orientation, free_yaw)
        self.damping = float(damping)
        self.yaw_gain, self.yaw_rate = float(yaw_gain), float(yaw_rate)
        if not self.orientation:
            self.orientation_cost = np.zeros(3)
        else:
            self.orientation_cost = np.array([1.0, 1.0, yaw_cost if self.free_yaw else 1.0])
        self.posture_cost = 0.0 if self.orientation else float(posture_cost)
        self.failures = 0  # QPs without a solution (the step then holds the joints)
        #: The payload frame in the flange frame: its centre, turned so that it is world-aligned
        #: at the held orientation.
        self.payload_frame = np.eye(4)
        self.payload_frame[:3, :3] = robot.payload_rotation.T
        self.payload_frame[:3, 3] = robot.payload.offset
        self._speed_limits: dict[tuple[float, ...], Any] = {}

    @abstractmethod
    def _pose(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Set the library's configuration to q (n,): the payload frame's (position (3,) m,
        rotation (3, 3)) in the world."""

    @abstractmethod
    def _qp(self, position: FloatArray, rotation: FloatArray, dt: float, limit: Any) -> Any:
        """Joint velocity (n,) rad/s of the QP at the configuration of the last :meth:`_pose`
        toward the payload frame pose (position (3,) m, rotation (3, 3)) over dt (s), within
        the joint limits and the speed ``limit`` (:meth:`_speed_limit`); None if infeasible."""

    @abstractmethod
    def _speed_limit(self, max_speed: FloatArray) -> Any:
        """The library's joint speed limit for ``max_speed`` (n,) rad/s."""

    def _target_rotation(self, r: FloatArray, dt: float) -> FloatArray:
        """The task's orientation (3, 3) from the current one ``r`` for a step of dt (s): the
        held one (identity in the payload frame), or with a free yaw the current yaw less its
        share ``yaw_gain`` (at most ``yaw_rate``·dt, 0.2 rad)."""
        if not self.free_yaw:
            return np.eye(3)
        yaw = float(np.arctan2(r[1, 0] - r[0, 1], r[0, 0] + r[1, 1]))
        turn = min(0.2, self.yaw_rate * dt)
        yaw -= float(np.clip(self.yaw_gain * yaw, -turn, turn))
        c, s = np.cos(yaw), np.sin(yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def _errors(self, position: FloatArray, rotation: FloatArray, target: FloatArray) -> Any:
        """(position error m, orientation error rad: the tilt with a free yaw)."""
        pe = float(np.linalg.norm(target - position))
        if not self.orientation:
            return pe, 0.0
        if self.free_yaw:
            return pe, float(np.arccos(np.clip(rotation[2, 2], -1.0, 1.0)))
        return pe, float(np.arccos(np.clip((np.trace(rotation) - 1.0) / 2.0, -1.0, 1.0)))

    def _advance(self, q: FloatArray, target: FloatArray, dt: float, max_speed: FloatArray) -> Any:
        """q (n,) after one QP step toward ``target`` (3,) (held where the QP is infeasible)."""
        key = tuple(max_speed)
        if key not in self._speed_limits:
            self._speed_limits[key] = self._speed_limit(max_speed)
        _, r = self._pose(q)
        v = self._qp(target, self._target_rotation(r, dt), dt, self._speed_limits[key])
        if v is None:
            self.failures += 1
            return q
        # the QP solver meets its bounds to its tolerance (about 1e-9 rad/s): make them exact
        return self.robot.clip(q + np.clip(np.asarray(v), -max_speed, max_speed) * dt)

    def solve(self, target: ArrayLike, q0: ArrayLike | None = None, **overrides: Any) -> IKResult:
        s = self._settings(**overrides)
        x, q = self._targets(target, q0)
        speed = np.full(self.robot.n_joints, s.max_step)  # per iteration (dt = 1)
        worst = 0
        for b in range(len(x)):
            it = 0
            for it in range(1, s.iterations + 1):
                pe, oe = self._errors(*self._pose(q[b]), x[b])
                if pe <= s.tolerance and oe <= s.orientation_tolerance:
                    it -= 1
                    break
                q[b] = self._advance(q[b], x[b], 1.0, speed)
            worst = max(worst, it)
        return self.result(q, x, worst, s)

    def step(self, q: ArrayLike, target: ArrayLike, dt: float) -> FloatArray:
        qa = self.robot._q(q)[0].copy()
        x = np.broadcast_to(np.asarray(target, dtype=np.float64), (len(qa), 3))
        speed = self.robot.max_speed
        for b in range(len(qa)):
            qa[b] = self._advance(qa[b], x[b], dt, speed)
        return qa


class MinkBackend(_QPBackend):
    """mink (MuJoCo) differential IK on :func:`mink_model` of the robot (see
    :class:`_QPBackend` for the task and the limits).

    With a ``scene`` the QP also keeps the moving hulls (links 1..n, payload) off its obstacles
    (mink's CollisionAvoidanceLimit on the link hulls of
    :func:`~lyapunov_policy.arm.mujoco.build_mjcf`): pairs closer than ``guard_activation``
    (m) may close at most the share ``guard_gain`` of their gap to ``guard_distance`` (m) per
    step, the velocity damper of :class:`~lyapunov_policy.arm.guard.LinkGuard`, as an
    inequality of the QP; links are not guarded against the ``own`` obstacles (the payload is).
    """

    name = "mink"

    def __init__(
        self,
        robot: RobotModel,
        *args: Any,
        scene: Scene | None = None,
        guard_distance: float = 0.002,
        guard_activation: float = 0.02,
        guard_gain: float = 0.5,
        own: Sequence[str] = ("robot_base",),
        **kwargs: Any,
    ) -> None:
        super().__init__(robot, *args, **kwargs)
        mink = import_backend("mink")
        self._mink = mink
        self.model = mink_model(robot, self.payload_frame, scene)
        self.config = mink.Configuration(self.model)
        self.task = mink.FrameTask(
            "ik_payload", "site", position_cost=1.0, orientation_cost=self.orientation_cost
        )
        self.tasks = [self.task]
        if self.posture_cost > 0:
            posture = mink.PostureTask(self.model, cost=self.posture_cost)
            posture.set_target(robot.clip(robot.rest))
            self.tasks.append(posture)
        self.config_limit = mink.ConfigurationLimit(self.model)
        self._site = self.model.site("ik_payload").id
        self.collision_limit: Any = None
        self.guard_gain = float(guard_gain)
        if scene is not None:
            obstacles = [o.name for o in scene.obstacles]
            away = [f"obstacle:{n}" for n in obstacles if n not in set(own)]
            links = [f"robot:{n}" for n in robot.link_names[1:]]
            pairs = [(links, away), (["robot:payload"], [f"obstacle:{n}" for n in obstacles])]
            self.collision_limit = mink.CollisionAvoidanceLimit(
                self.model,
                [p for p in pairs if p[0] and p[1]],
                gain=guard_gain,
                minimum_distance_from_collisions=guard_distance,
                collision_detection_distance=guard_activation,
            )

    def _pose(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        self.config.update(q)
        d = self.config.data
        return d.site_xpos[self._site], d.site_xmat[self._site].reshape(3, 3)

    def _speed_limit(self, max_speed: FloatArray) -> Any:
        names = [j.name for j in self.robot.joints]
        return self._mink.VelocityLimit(self.model, dict(zip(names, max_speed, strict=True)))

    def _qp(self, position: FloatArray, rotation: FloatArray, dt: float, limit: Any) -> Any:
        mink = self._mink
        rot = mink.SO3.from_matrix(rotation)
        if self.collision_limit is not None:
            # mink 1.3 bounds the displacement J·Δq by gain·(d − d_s)/dt (a speed): with the
            # gain times dt a pair closes at most guard_gain of its gap per step, as LinkGuard
            self.collision_limit.gain = self.guard_gain * min(dt, 1.0)
        self.task.set_target(mink.SE3.from_rotation_and_translation(rot, position))
        try:
            return mink.solve_ik(
                self.config,
                self.tasks,
                dt,
                QP_SOLVER,
                damping=self.damping,
                limits=[self.config_limit, limit]
                + ([] if self.collision_limit is None else [self.collision_limit]),
            )
        except mink.NoSolutionFound:
            return None


def _quat_wxyz(r: FloatArray) -> FloatArray:
    """The unit quaternion (w, x, y, z) (4,) of a rotation matrix (3, 3), to full precision."""
    return np.asarray(Rotation.from_matrix(r).as_quat(scalar_first=True), dtype=np.float64)


def mink_model(
    robot: RobotModel, payload_frame: ArrayLike | None = None, scene: Scene | None = None
) -> Any:
    """A kinematic MuJoCo model (MjModel) of ``robot`` with the site ``ik_payload`` at
    ``payload_frame`` (4, 4) in the flange frame (default: the payload centre). Without a
    ``scene``: the body chain of :func:`lyapunov_policy.arm.mujoco.build_mjcf` (a body per link
    at its joint origin, a hinge per joint with its limits; the base at ``T_world_base``) at
    full precision, without geoms; with one: build_mjcf's model itself (link hulls, payload and
    obstacles as geoms, for collision limits)."""
    mujoco = importlib.import_module("mujoco")
    names = robot.link_names
    if scene is not None:
        from lyapunov_policy.arm.mujoco import build_mjcf

        spec = mujoco.MjSpec.from_string(build_mjcf(robot, scene))
        body = spec.body(names[-1])
    else:
        spec = mujoco.MjSpec()
        spec.compiler.degree = False
        tb = robot.T_world_base
        body = spec.worldbody.add_body(name=names[0], pos=tb[:3, 3], quat=_quat_wxyz(tb[:3, :3]))
        for i, j in enumerate(robot.joints):
            body = body.add_body(
                name=names[i + 1], pos=j.origin, mass=0.1, inertia=[1e-4] * 3,
                explicitinertial=True,
            )  # fmt: skip
            body.add_joint(
                name=j.name,
                type=mujoco.mjtJoint.mjJNT_HINGE,
                axis=j.axis,
                range=[j.lower, j.upper],
                limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            )
    frame = np.eye(4) if payload_frame is None else np.asarray(payload_frame, dtype=np.float64)
    if payload_frame is None:
        frame[:3, 3] = robot.payload.offset
    body.add_site(name="ik_payload", pos=frame[:3, 3], quat=_quat_wxyz(frame[:3, :3]))
    return spec.compile()


class PinkBackend(_QPBackend):
    """pink (Pinocchio) differential IK on :func:`pink_model` of the robot (see
    :class:`_QPBackend` for the task and the limits)."""

    name = "pink"

    def __init__(self, robot: RobotModel, *args: Any, **kwargs: Any) -> None:
        super().__init__(robot, *args, **kwargs)
        pink = import_backend("pink")
        self._pink = pink
        self._pin = importlib.import_module("pinocchio")
        self.model = pink_model(robot, self.payload_frame)
        q0 = robot.clip(robot.rest)
        self.config = pink.Configuration(self.model, self.model.createData(), q0)
        self.task = pink.FrameTask(
            "ik_payload", position_cost=1.0, orientation_cost=self.orientation_cost
        )
        self.tasks = [self.task]
        if self.posture_cost > 0:
            posture = pink.PostureTask(cost=self.posture_cost)
            posture.set_target(q0)
            self.tasks.append(posture)
        self.config_limit = pink.limits.ConfigurationLimit(self.model)

    def _pose(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        self.config.update(q)
        m = self.config.get_transform_frame_to_world("ik_payload")
        return np.asarray(m.translation), np.asarray(m.rotation)

    def _speed_limit(self, max_speed: FloatArray) -> Any:
        return self._pink.limits.VelocityLimit(self.model, np.asarray(max_speed))

    def _qp(self, position: FloatArray, rotation: FloatArray, dt: float, limit: Any) -> Any:
        pink = self._pink
        self.task.set_target(self._pin.SE3(rotation, position))
        try:
            return pink.solve_ik(
                self.config,
                self.tasks,
                dt,
                QP_SOLVER,
                damping=self.damping,
                limits=[self.config_limit, limit],
                safety_break=False,
            )
        except pink.exceptions.NoSolutionFound:
            return None


def pink_model(robot: RobotModel, payload_frame: ArrayLike | None = None) -> Any:
    """A Pinocchio model of ``robot``: one revolute joint per joint (axis, limits, top speed),
    placed at its origin (the first one after ``T_world_base``), and the operational frame
    ``ik_payload`` at ``payload_frame`` (4, 4) in the flange frame (default: the payload
    centre)."""
    pin = importlib.import_module("pinocchio")
    model = pin.Model()
    parent = 0
    for i, j in enumerate(robot.joints):
        local = np.eye(4)
        local[:3, 3] = j.origin
        if i == 0:
            local = robot.T_world_base @ local
        parent = model.addJoint(
            parent,
            pin.JointModelRevoluteUnaligned(np.asarray(j.axis, dtype=np.float64)),
            pin.SE3(local[:3, :3], local[:3, 3]),
            j.name,
            np.array([1e3]),
            np.array([j.max_speed]),
            np.array([j.lower]),
            np.array([j.upper]),
        )
    frame = np.eye(4) if payload_frame is None else np.asarray(payload_frame, dtype=np.float64)
    if payload_frame is None:
        frame[:3, 3] = robot.payload.offset
    placement = pin.SE3(frame[:3, :3], frame[:3, 3])
    model.addFrame(pin.Frame("ik_payload", parent, placement, pin.FrameType.OP_FRAME))
    return model


def ik_backend(name: str, robot: RobotModel, **options: Any) -> IKBackend:
    """The IK back end ``name`` (:data:`IK_BACKENDS`) for ``robot``; ``options`` go to its
    constructor (``orientation``, ``free_yaw``; ``damping``; ``iterations`` for the builtin,
    ``yaw_cost`` and ``posture_cost`` for mink and pink). RobotError for another name, or
    naming the package to install when a library is missing."""
    classes: dict[str, type[IKBackend]] = {
        "builtin": BuiltinBackend,
        "mink": MinkBackend,
        "pink": PinkBackend,
    }
    if name not in classes:
        raise RobotError(f"unknown IK backend {name!r} (available: {', '.join(IK_BACKENDS)})")
    return classes[name](robot, **options)


__all__ = [
    "IK_BACKENDS",
    "BuiltinBackend",
    "IKBackend",
    "MinkBackend",
    "PinkBackend",
    "ik_backend",
    "import_backend",
    "limit_joint_step",
    "mink_model",
    "pink_model",
]
