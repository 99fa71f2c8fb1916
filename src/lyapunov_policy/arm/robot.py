"""A serial arm of the project's own: kinematics, link hulls, the payload, and inverse kinematics.

The Meca500 R3 of the paper's Experiments 2-3 is built by :func:`meca500` from its published
kinematics (joint origins, axes, limits and speeds; the flange is at (0.2025, 0, 0.308) m at
q = 0). Frames follow the URDF convention: link i's frame is its parent's frame moved by the
joint origin and then rotated about the joint axis by q_i,
``T_world_link[i] = T_world_link[i-1] · Trans(origin_i) · Rot(axis_i, q_i)``.

Every link carries one convex hull (a box in its own frame, sized to the real link), and the
flange holds a convex payload (a box, or an upright cylinder). The task-space robot of a scene
is the payload: its centre is the position the policy moves, and IK keeps its orientation
(``payload_rotation``), so the payload translates without turning, as the scene's translating
hull assumes. With ``free_yaw`` (the Meca500's cylinder) IK holds the payload upright but lets
it turn about the vertical, which leaves an upright cylinder's shape unchanged; the scene's
hull is then the one the payload sweeps (:meth:`RobotModel.task_hull`). That freedom is what
lets a tracker pass the wrist singularity with the payload held.

IK (:func:`solve_ik`) is damped least squares with joint clamping: a joint at its limit that a
step would push further is locked and the step solved again with the others.

Shapes are batch first: q (B, n) in rad, positions (B, 3) in m, transforms (B, ..., 4, 4).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from lyapunov_policy.errors import GeometryError, RobotError
from lyapunov_policy.scene.geometry import ConvexHull
from lyapunov_policy.settings import build_settings

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Joint:
    """One revolute joint: its origin in the parent link frame, axis, limits and top speed."""

    name: str
    origin: FloatArray  # (3,) m, translation parent frame -> joint frame
    axis: FloatArray  # (3,) unit, in the joint frame
    lower: float  # rad
    upper: float  # rad
    max_speed: float  # rad/s


#: Payload shapes (:class:`Payload`).
PAYLOAD_SHAPES = ("box", "cylinder")


@dataclass(frozen=True)
class Payload:
    """An object held at the flange, centred at ``offset`` (flange frame, m): a box of full side
    lengths ``size``, or an upright cylinder (axis along the flange's z) of diameter ``size[0]``
    (= ``size[1]``) and height ``size[2]``, as the ``sides``-gon prism that contains it."""

    size: FloatArray  # (3,) m
    offset: FloatArray  # (3,) m, centre in the flange frame
    shape: str = "box"
    sides: int = 12  # the cylinder's prism (each vertex adds rows to the optimizer's NLP)

    @property
    def hull(self) -> ConvexHull:
        """The payload in the flange frame."""
        if self.shape == "cylinder":
            return ConvexHull.cylinder(
                self.offset, self.size[0] / 2, self.size[2], self.sides, name="payload"
            )
        return ConvexHull.box(self.offset, self.size, [0.0, 0.0, 0.0], name="payload")


def _rotation_about(axis: FloatArray, angle: FloatArray) -> FloatArray:
    """Rotation matrices (B, 3, 3) about a unit ``axis`` (3,) by ``angle`` (B,) (Rodrigues)."""
    k = np.array(
        [[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]]
    )  # (3, 3)
    s = np.sin(angle)[:, None, None]
    c = np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


class RobotModel:
    """A serial chain of revolute joints with one convex hull per link and a payload.

    ``links`` are the hulls of the base link and of the n moving links (n + 1, link frames);
    ``T_world_base`` (4, 4) places the base in the world. ``payload_rotation`` (3, 3) is the
    world orientation of the flange that IK holds (default: the orientation at q = 0).
    """

    def __init__(
        self,
        name: str,
        joints: list[Joint],
        links: list[ConvexHull],
        payload: Payload,
        T_world_base: ArrayLike | None = None,
        link_names: list[str] | None = None,
        payload_rotation: ArrayLike | None = None,
        rest: ArrayLike | None = None,
        free_yaw: bool = False,
    ) -> None:
        if not joints:
            raise RobotError(f"robot {name!r}: needs at least one joint")
        if len(links) != len(joints) + 1:
            raise RobotError(
                f"robot {name!r}: {len(joints)} joints need {len(joints) + 1} link hulls "
                f"(base + one per joint), got {len(links)}"
            )
        for j in joints:
            if not j.lower < j.upper:
                raise RobotError(f"robot {name!r}: joint {j.name!r} has lower >= upper")
            if not j.max_speed > 0:
                raise RobotError(f"robot {name!r}: joint {j.name!r} needs max_speed > 0")
            if abs(float(np.linalg.norm(j.axis)) - 1.0) > 1e-9:
                raise RobotError(f"robot {name!r}: joint {j.name!r} axis is not a unit vector")
        for h in [*links, payload.hull]:
            if h.dimension != 3:
                raise GeometryError(f"robot {name!r}: hull {h.name!r} is not 3D")
        self.name = name
        self.joints = tuple(joints)
        self.links = tuple(links)
        self.link_names = tuple(link_names or [h.name for h in links])
        self.payload = payload
        tb = np.eye(4) if T_world_base is None else np.asarray(T_world_base, dtype=np.float64)
        if tb.shape != (4, 4):
            raise RobotError(f"robot {name!r}: T_world_base must be (4, 4), got {tb.shape}")
        self.T_world_base = tb
        self.lower = np.array([j.lower for j in joints])  # (n,) rad
        self.upper = np.array([j.upper for j in joints])  # (n,) rad
        self.max_speed = np.array([j.max_speed for j in joints])  # (n,) rad/s
        self.rest = np.zeros(self.n_joints) if rest is None else np.asarray(rest, dtype=np.float64)
        self.free_yaw = bool(free_yaw)
        if payload_rotation is None:
            payload_rotation = self.flange(np.zeros(self.n_joints))[:3, :3]
        self.payload_rotation = np.asarray(payload_rotation, dtype=np.float64).reshape(3, 3)

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def payload_hull(self) -> ConvexHull:
        """The payload hull in the flange frame."""
        return self.payload.hull

    def task_hull(self, sides: int = 12) -> ConvexHull:
        """The payload in world axes with its centre at the origin, at ``payload_rotation``: the
        translating robot hull of a scene. With ``free_yaw`` it is the hull the payload sweeps
        turning about the vertical: the upright ``sides``-gon prism around the circle its
        vertices reach (for a cylindrical payload, barely larger than the payload itself)."""
        verts = (self.payload_hull.vertices - self.payload.offset) @ self.payload_rotation.T
        if self.free_yaw:
            radius = float(np.max(np.linalg.norm(verts[:, :2], axis=1)))
            z0, z1 = float(verts[:, 2].min()), float(verts[:, 2].max())
            swept = ConvexHull.cylinder([0.0, 0.0, (z0 + z1) / 2], radius, z1 - z0, sides)
            verts = swept.vertices
        return ConvexHull(verts, name="payload", reference=np.zeros(3))

    def _q(self, q: ArrayLike) -> tuple[FloatArray, bool]:
        arr = np.asarray(q, dtype=np.float64)
        single = arr.ndim == 1
        arr = np.atleast_2d(arr)
        if arr.ndim != 2 or arr.shape[1] != self.n_joints:
            raise RobotError(
                f"robot {self.name!r}: q must have shape (B, {self.n_joints}) or "
                f"({self.n_joints},), got {np.shape(q)}"
            )
        if not np.all(np.isfinite(arr)):
            raise RobotError(f"robot {self.name!r}: q contains NaN or infinite values")
        return arr, single

    # -- forward kinematics ------------------------------------------------------------------
    def forward_kinematics(self, q: ArrayLike) -> FloatArray:
        """T_world_link (B, n + 1, 4, 4) of the base and every link (the last one is the flange);
        (n + 1, 4, 4) for q of shape (n,)."""
        qa, single = self._q(q)
        b = len(qa)
        out = np.empty((b, self.n_joints + 1, 4, 4))
        t = np.broadcast_to(self.T_world_base, (b, 4, 4)).copy()
        out[:, 0] = t
        for i, j in enumerate(self.joints):
            local = np.zeros((b, 4, 4))
            local[:, :3, :3] = _rotation_about(j.axis, qa[:, i])
            local[:, :3, 3] = j.origin
            local[:, 3, 3] = 1.0
            t = t @ local
            out[:, i + 1] = t
        return out[0] if single else out

    def flange(self, q: ArrayLike) -> FloatArray:
        """T_world_flange (B, 4, 4) (the last link's frame)."""
        return self.forward_kinematics(q)[..., -1, :, :]

    def payload_position(self, q: ArrayLike) -> FloatArray:
        """World position (B, 3) of the payload centre (the task-space point), m."""
        t = self.flange(q)
        return t[..., :3, :3] @ self.payload.offset + t[..., :3, 3]

    def link_vertices(self, q: ArrayLike, frames: FloatArray | None = None) -> list[FloatArray]:
        """World vertices of every hull: n + 2 arrays (B, v_k, 3): base, links 1..n, payload.
        ``frames`` is :meth:`forward_kinematics` of q when the caller has it already."""
        qa, _ = self._q(q)
        tf = self.forward_kinematics(qa) if frames is None else frames  # (B, n+1, 4, 4)
        out = []
        for k, h in enumerate(self.links):
            out.append(h.vertices @ np.swapaxes(tf[:, k, :3, :3], 1, 2) + tf[:, k, None, :3, 3])
        f = tf[:, -1]
        out.append(self.payload_hull.vertices @ np.swapaxes(f[:, :3, :3], 1, 2) + f[:, None, :3, 3])
        return out

    @property
    def hull_names(self) -> tuple[str, ...]:
        """Names matching :meth:`link_vertices`: the links, then ``"payload"``."""
        return (*self.link_names, "payload")

    def jacobian(self, q: ArrayLike, link: int = -1, point: ArrayLike | None = None) -> FloatArray:
        """Geometric Jacobian (B, 6, n) of a point fixed to ``link`` (index into the n + 1
        frames; default the flange): rows 0-2 map q̇ to the point's linear velocity (m/s), rows
        3-5 to the link's angular velocity (rad/s), both in the world frame. ``point`` (3,) is in
        the link frame (default: the payload centre for the flange, else the frame origin)."""
        qa, single = self._q(q)
        n = self.n_joints
        k = link % (n + 1)
        if point is None:
            point = self.payload.offset if k == n else np.zeros(3)
        p_local = np.asarray(point, dtype=np.float64).reshape(3)
        tf = self.forward_kinematics(qa)
        p = tf[:, k, :3, :3] @ p_local + tf[:, k, :3, 3]  # (B, 3)
        jac = np.zeros((len(qa), 6, n))
        for i in range(k):
            z = tf[:, i + 1, :3, :3] @ self.joints[i].axis  # (B, 3) joint axis, world
            o = tf[:, i + 1, :3, 3]
            jac[:, :3, i] = np.cross(z, p - o)
            jac[:, 3:, i] = z
        return jac[0] if single else jac

    # -- CasADi -----------------------------------------------------------------------------
    def casadi_forward_kinematics(self, q: Any) -> list[Any]:
        """T_world_link as n + 1 CasADi 4×4 expressions of ``q`` (an SX/MX vector of n)."""
        import casadi as ca

        t = ca.DM(self.T_world_base)
        out = [t]
        for i, j in enumerate(self.joints):
            ax = j.axis
            kx = ca.DM([[0.0, -ax[2], ax[1]], [ax[2], 0.0, -ax[0]], [-ax[1], ax[0], 0.0]])  # (3, 3)
            rot = ca.DM.eye(3) + ca.sin(q[i]) * kx + (1 - ca.cos(q[i])) * (kx @ kx)
            local = ca.vertcat(
                ca.horzcat(rot, ca.DM(j.origin.reshape(3, 1))), ca.DM([[0.0, 0.0, 0.0, 1.0]])
            )
            t = t @ local
            out.append(t)
        return out

    def casadi_hull_vertices(self, q: Any) -> list[Any]:
        """World vertices of every hull as CasADi (v_k, 3) expressions (order of
        :meth:`link_vertices`)."""
        import casadi as ca

        tf = self.casadi_forward_kinematics(q)
        out = []
        hulls = [*self.links, self.payload_hull]
        for k, h in enumerate(hulls):
            t = tf[min(k, self.n_joints)]
            out.append(ca.DM(h.vertices) @ t[:3, :3].T + ca.repmat(t[:3, 3].T, len(h.vertices), 1))
        return out

    def clip(self, q: ArrayLike) -> FloatArray:
        """q clipped to the joint limits."""
        return np.clip(np.asarray(q, dtype=np.float64), self.lower, self.upper)


# --------------------------------------------------------------------------------------------
# Inverse kinematics
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class IKSettings:
    """Damped least-squares IK for the payload position (see :func:`solve_ik`)."""

    damping: float = 1e-3  # λ in (J Jᵀ + λ² I)⁻¹, m (rad for the orientation rows)
    iterations: int = 100  # maximum number of Newton-like steps
    tolerance: float = 1e-6  # position error at which IK stops, m
    orientation_tolerance: float = 1e-5  # orientation error at which IK stops, rad
    max_step: float = 0.2  # largest joint change per iteration, rad
    orientation: bool = True  # hold payload_rotation (6D task); False: position only (3D)
    posture_gain: float = 0.05  # null-space pull toward robot.rest (position-only mode), 1/step
    free_yaw: bool | None = None  # hold the payload's tilt only; None: robot.free_yaw
    yaw_gain: float = 0.5  # share of the yaw error a free-yaw step corrects (null space)
    yaw_damping: float = 0.3  # damping of that correction: it fades where yaw is costly
    clamp: bool = True  # lock joints at a limit that a step pushes out (else: clip only)


@dataclass(frozen=True)
class IKResult:
    """Outcome of :func:`solve_ik` for B targets."""

    q: FloatArray  # (B, n) rad, within the joint limits
    position_error: FloatArray  # (B,) m
    orientation_error: FloatArray  # (B,) rad (the tilt with a free yaw; 0: position only)
    iterations: int
    success: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))  # (B,)
    yaw: FloatArray = field(default_factory=lambda: np.zeros(0))  # (B,) rad left (free yaw)


def _orientation_error(r: FloatArray, r_target: FloatArray) -> FloatArray:
    """Rotation vectors (B, 3) (world frame) that turn ``r`` (B, 3, 3) into ``r_target``."""
    re = r_target @ np.swapaxes(r, 1, 2)  # (B, 3, 3)
    cos = np.clip((np.trace(re, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    v = np.stack(
        [re[:, 2, 1] - re[:, 1, 2], re[:, 0, 2] - re[:, 2, 0], re[:, 1, 0] - re[:, 0, 1]], 1
    )
    s = np.sin(angle)
    scale = np.where(s > 1e-9, angle / np.maximum(2.0 * s, 1e-300), 0.5)
    return v * scale[:, None]


def tilt_and_yaw(r: FloatArray, r_held: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Split the orientation error of flange rotations ``r`` (B, 3, 3) against ``r_held``
    (3, 3) into the tilt (B, 3), the horizontal rotation vector (world) that turns the
    payload's held-vertical axis back to vertical, and the yaw (B,), the rotation about the
    world vertical (rad, in (−π, π]) that then remains."""
    up = r_held.T @ np.array([0.0, 0.0, 1.0])  # the flange-frame axis held vertical
    a = r @ up  # (B, 3) where it points now
    axis = np.stack([a[:, 1], -a[:, 0], np.zeros(len(a))], 1)  # a × z
    s = np.linalg.norm(axis, axis=1)
    angle = np.arctan2(s, a[:, 2])
    tilt = axis * np.where(s > 1e-12, angle / np.maximum(s, 1e-300), 0.0)[:, None]
    untilted = Rotation.from_rotvec(tilt).as_matrix() @ r
    m = r_held @ np.swapaxes(untilted, 1, 2)  # a rotation about z
    return tilt, np.arctan2(m[:, 1, 0], m[:, 0, 0])


def ik_errors(
    robot: RobotModel,
    q: FloatArray,
    target: FloatArray,
    orientation: bool = True,
    free_yaw: bool = False,
) -> FloatArray:
    """Task error (B, 6) of q (B, n) against target positions (B, 3) and
    ``robot.payload_rotation``: [position (m); rotation vector (rad)]. With ``free_yaw`` the
    last three are [tilt_x, tilt_y, yaw] (:func:`tilt_and_yaw`); without ``orientation``
    they are 0."""
    tf = robot.forward_kinematics(q)[:, -1]
    p = tf[:, :3, :3] @ robot.payload.offset + tf[:, :3, 3]
    e = np.zeros((len(q), 6))
    e[:, :3] = target - p
    if orientation and free_yaw:
        tilt, yaw = tilt_and_yaw(tf[:, :3, :3], robot.payload_rotation)
        e[:, 3:5] = tilt[:, :2]
        e[:, 5] = yaw
    elif orientation:
        e[:, 3:] = _orientation_error(tf[:, :3, :3], robot.payload_rotation[None])
    return e


def _damped_pinv(jac: FloatArray, damping: float) -> FloatArray:
    """Jᵀ (J Jᵀ + λ² I)⁻¹ (B, n, m) of J (B, m, n)."""
    m = jac.shape[1]
    jjt = jac @ np.swapaxes(jac, 1, 2) + damping**2 * np.eye(m)
    return np.swapaxes(np.linalg.solve(jjt, jac), 1, 2)


def dls_step(
    robot: RobotModel,
    q: FloatArray,
    error: FloatArray,
    settings: IKSettings,
    free_yaw: bool | None = None,
    locked: NDArray[np.bool_] | None = None,
) -> FloatArray:
    """Joint change (B, n) that reduces the task ``error`` (B, 6), damped least squares:
    Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e on the task rows, plus a null-space term: the pull toward
    robot.rest when only the position is held, the yaw correction when the yaw is free.
    ``locked`` (B, n) joints do not move (their Jacobian columns are dropped)."""
    free = _free_yaw(robot, settings) if free_yaw is None else free_yaw
    jac = robot.jacobian(q)  # (B, 6, n)
    if locked is not None:
        jac = np.where(locked[:, None, :], 0.0, jac)
    n = robot.n_joints
    if not settings.orientation:
        pinv = _damped_pinv(jac[:, :3], settings.damping)
        dq = np.einsum("bnm,bm->bn", pinv, error[:, :3])
        if settings.posture_gain > 0:
            null = np.eye(n) - pinv @ jac[:, :3]
            pull = robot.rest - q if locked is None else np.where(locked, 0.0, robot.rest - q)
            dq += settings.posture_gain * np.einsum("bij,bj->bi", null, pull)
        return dq
    if not free:
        return np.einsum("bnm,bm->bn", _damped_pinv(jac, settings.damping), error)
    # Free yaw: position and tilt are the task (rows of the world angular velocity about x and
    # y move the tilt); the yaw (about z) is pulled toward the held one along the exact null
    # space of those 5 rows (so the pull never disturbs them), damped so that it gives way
    # where turning the payload would take large motions (near the wrist singularity).
    task = jac[:, :5]
    dq = np.einsum("bnm,bm->bn", _damped_pinv(task, settings.damping), error[:, :5])
    _, sv, vh = np.linalg.svd(task)  # vh (B, n, n)
    null_row = np.ones((len(q), n), dtype=bool)  # right singular vectors with σ = 0
    k = min(5, n)
    null_row[:, :k] = sv[:, :k] <= 1e-9 * np.maximum(sv[:, :1], 1e-300)
    jz = jac[:, 5]  # (B, n) yaw rate per joint rate
    c = np.einsum("bkn,bn->bk", vh, jz) * null_row  # (B, n) yaw rate along each null direction
    d = np.einsum("bk,bkn->bn", c, vh)  # jz projected on the null space
    want = settings.yaw_gain * error[:, 5] - np.einsum("bn,bn->b", jz, dq)
    return dq + d * (want / (np.sum(c * c, axis=1) + settings.yaw_damping**2))[:, None]


def _free_yaw(robot: RobotModel, settings: IKSettings) -> bool:
    return bool(robot.free_yaw if settings.free_yaw is None else settings.free_yaw)


def solve_ik(
    robot: RobotModel,
    target: ArrayLike,
    q0: ArrayLike | None = None,
    settings: IKSettings | None = None,
    **overrides: Any,
) -> IKResult:
    """Joint configurations (B, n) that put the payload centre at ``target`` (B, 3) or (3,), m.

    ``q0`` is the warm start: (n,) for every target or (B, n), one per target (default: the
    robot's rest configuration).

    Damped least squares (Wampler / Nakamura): each iteration takes
    Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e on the 6D error [position; rotation vector to
    ``robot.payload_rotation``] (``orientation=True``, the default, the payload keeps its
    orientation), or on the position alone with a null-space pull toward ``robot.rest``
    (``orientation=False``). With ``free_yaw`` (default: ``robot.free_yaw``) the payload keeps
    its tilt but may turn about the vertical: the task is the position and the tilt, and the
    yaw is pulled back toward the held one in the task's null space (a payload whose shape does
    not change under yaw, such as an upright cylinder, loses nothing by it). A joint at its
    limit that a step pushes further out is locked and the step solved again with the others
    (``clamp``). Steps are capped at ``max_step`` and q is clipped to the joint limits after
    every step, so the result always respects them; ``success`` says whether the tolerances
    were met (position and orientation; the tilt with a free yaw). A target out of reach
    leaves the closest configuration found.
    """
    s = build_settings(IKSettings, settings, **overrides)
    free = _free_yaw(robot, s) and s.orientation
    x = np.atleast_2d(np.asarray(target, dtype=np.float64))
    if x.ndim != 2 or x.shape[1] != 3 or not np.all(np.isfinite(x)):
        raise RobotError(f"IK targets must be finite with shape (B, 3), got {np.shape(target)}")
    if q0 is None:
        q = np.broadcast_to(robot.rest, (len(x), robot.n_joints)).copy()
    else:
        start = robot._q(q0)[0]  # (1, n): one warm start for every target, or (B, n): one each
        if len(start) not in (1, len(x)):
            raise RobotError(
                f"IK warm starts q0 must have shape ({robot.n_joints},), (1, {robot.n_joints}) "
                f"or ({len(x)}, {robot.n_joints}), got {np.shape(q0)}"
            )
        q = np.array(np.broadcast_to(start, (len(x), robot.n_joints)))
    q = robot.clip(q)
    rows = slice(3, 5) if free else slice(3, 6)
    yaw_before = np.full(len(x), np.inf)
    it = 0
    for it in range(1, s.iterations + 1):
        e = ik_errors(robot, q, x, s.orientation, free)
        done = (np.linalg.norm(e[:, :3], axis=1) <= s.tolerance) & (
            np.linalg.norm(e[:, rows], axis=1) <= s.orientation_tolerance
        )
        if free:  # ... and the yaw has settled
            done &= np.abs(e[:, 5] - yaw_before) <= s.orientation_tolerance
            yaw_before = e[:, 5]
        if done.all():
            it -= 1
            break
        dq = dls_step(robot, q, e, s, free)
        # Joints at a limit that the step pushes further out are locked and the step is
        # solved again without them (joint clamping): the others take up the task.
        locked = ((q <= robot.lower + 1e-9) & (dq < 0)) | ((q >= robot.upper - 1e-9) & (dq > 0))
        if s.clamp and locked.any():
            hit = np.flatnonzero(locked.any(axis=1))
            dq[hit] = dls_step(robot, q[hit], e[hit], s, free, locked[hit])
        big = np.max(np.abs(dq), axis=1, keepdims=True) / s.max_step
        dq = dq / np.maximum(big, 1.0)
        dq[done] = 0.0
        q = robot.clip(q + dq)
    e = ik_errors(robot, q, x, s.orientation, free)
    pe = np.linalg.norm(e[:, :3], axis=1)
    oe = np.linalg.norm(e[:, rows], axis=1)
    ok = (pe <= s.tolerance) & (oe <= s.orientation_tolerance)
    return IKResult(q, pe, oe, it, ok, e[:, 5] if free else np.zeros(len(x)))


# --------------------------------------------------------------------------------------------
# The Meca500 R3
# --------------------------------------------------------------------------------------------

#: Joints of the Meca500 R3: origin in the parent frame (m), axis, limits (rad), speed (rad/s).
MECA500_JOINTS = (
    ("J1", (0.012498, 0.0, 0.091), (0.0, 0.0, 1.0), -3.05433, 3.05433, 2.61799),
    ("J2", (0.0, 0.0, 0.044), (0.0, 1.0, 0.0), -1.22173048, 1.5708, 2.61799),
    ("J3", (0.0, 0.0, 0.135), (0.0, 1.0, 0.0), -2.35619, 1.22173048, 3.14159),
    ("J4", (0.0, 0.0, 0.038), (1.0, 0.0, 0.0), -2.96706, 2.96706, 5.23599),
    ("J5", (0.12, 0.0, 0.0), (0.0, 1.0, 0.0), -2.00713, 2.00713, 5.23599),
    ("J6", (0.07, 0.0, 0.0), (1.0, 0.0, 0.0), -3.14159, 3.14159, 8.72665),
)

#: One box per link in its own frame, (lower corner, upper corner) in m, sized to enclose the
#: real link (the manufacturer's collision shapes, with about 1 mm of margin).
MECA500_LINK_BOXES = (
    ("base", (-0.0745, -0.046, 0.0), (0.0585, 0.046, 0.094)),
    ("link1", (-0.0435, -0.0525, 0.0), (0.0435, 0.051, 0.0775)),
    ("link2", (-0.041, -0.0525, -0.0325), (0.033, 0.051, 0.164)),
    ("link3", (-0.0283, -0.033, -0.0407), (0.0632, 0.037, 0.062)),
    ("link4", (0.0617, -0.0375, -0.023), (0.1434, 0.0339, 0.024)),
    ("link5", (-0.0227, -0.0245, -0.0239), (0.0705, 0.0427, 0.0231)),
    ("link6", (-0.0062, -0.0142, -0.0143), (0.0005, 0.0142, 0.0142)),
)


def meca500(
    payload_size: ArrayLike = (0.03, 0.03, 0.03),
    payload_offset: ArrayLike = (0.0165, 0.0, 0.0),
    base_position: ArrayLike = (0.0, 0.0, 0.0),
    rest: ArrayLike = (0.0, 0.3, 0.3, 0.0, -0.6, 0.0),
    payload_shape: str = "cylinder",
    free_yaw: bool | None = None,
) -> RobotModel:
    """The Mecademic Meca500 R3 holding a payload (``payload_shape`` "cylinder": an upright can
    of diameter ``payload_size[0]`` and height ``payload_size[2]``; "box": a box of those side
    lengths) centred at ``payload_offset`` in the flange frame (m), with its base frame (the
    centre of the bottom plate) at ``base_position`` (world, m).

    The payload is held at the flange orientation of q = 0 (tool axis along world +x). IK keeps
    that orientation, up to a turn about the vertical when ``free_yaw`` (default: for the
    cylinder, whose shape the turn does not change): the freedom lets the tracker pass the
    wrist singularity and work along joint limits. ``rest`` is the IK starting posture (rad).
    """
    size = np.asarray(payload_size, dtype=np.float64).reshape(3)
    offset = np.asarray(payload_offset, dtype=np.float64).reshape(3)
    if np.any(size <= 0) or not np.all(np.isfinite(size)):
        raise RobotError(f"payload size must be finite and > 0, got {size.tolist()}")
    if payload_shape not in PAYLOAD_SHAPES:
        raise RobotError(
            f"payload shape must be one of {', '.join(PAYLOAD_SHAPES)}, got {payload_shape!r}"
        )
    if payload_shape == "cylinder" and size[0] != size[1]:
        raise RobotError(
            f"a cylindrical payload has one diameter: payload_size[0] == payload_size[1], got "
            f"{size.tolist()}"
        )
    joints = [
        Joint(n, np.array(o), np.array(a), lo, hi, v) for n, o, a, lo, hi, v in MECA500_JOINTS
    ]
    links = []
    for name, lo, hi in MECA500_LINK_BOXES:
        lo_a, hi_a = np.array(lo), np.array(hi)
        links.append(ConvexHull.box((lo_a + hi_a) / 2, hi_a - lo_a, [0.0, 0.0, 0.0], name=name))
    tb = np.eye(4)
    tb[:3, 3] = np.asarray(base_position, dtype=np.float64).reshape(3)
    return RobotModel(
        "meca500",
        joints,
        links,
        Payload(size, offset, payload_shape),
        T_world_base=tb,
        payload_rotation=np.eye(3),
        rest=rest,
        free_yaw=payload_shape == "cylinder" if free_yaw is None else free_yaw,
    )


__all__ = [
    "PAYLOAD_SHAPES",
    "IKResult",
    "IKSettings",
    "Joint",
    "Payload",
    "RobotError",
    "RobotModel",
    "dls_step",
    "ik_errors",
    "meca500",
    "solve_ik",
    "tilt_and_yaw",
]
