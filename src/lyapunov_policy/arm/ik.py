"""Inverse kinematics of a :class:`~lyapunov_policy.arm.robot.RobotModel`'s payload centre.

:func:`solve_ik` is damped least squares (Wampler / Nakamura) with joint clamping: a joint at
its limit that a step would push further is locked and the step solved again with the others.
The payload keeps its orientation (``robot.payload_rotation``), or only its tilt with a free
yaw (docs/shelf.md#how-the-tracker-gets-through-a-free-yaw-joint-clamping-the-link-guard).

Shapes are batch first: q (B, n) in rad, targets (B, 3) in m.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from lyapunov_policy.arm.robot import FloatArray, RobotModel
from lyapunov_policy.errors import RobotError
from lyapunov_policy.settings import Settings, build_settings


@dataclass(frozen=True)
class IKSettings(Settings):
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

    def validate(self) -> None:
        self.positive("damping", "tolerance", "orientation_tolerance", allow_zero=True)
        self.positive("posture_gain", "yaw_gain", "yaw_damping", allow_zero=True)
        self.positive("max_step")
        self.require(self.iterations >= 0, f"iterations must be >= 0, got {self.iterations}")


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
    if not holds_orientation(robot, settings):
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


def holds_orientation(robot: RobotModel, settings: IKSettings) -> bool:
    """Whether IK holds the payload's orientation: ``settings.orientation``, for an arm that
    can (``robot.hold_orientation``: 6 joints or more unless the model says otherwise)."""
    return bool(settings.orientation and robot.hold_orientation)


def solve_ik(
    robot: RobotModel,
    target: ArrayLike,
    q0: ArrayLike | None = None,
    settings: IKSettings | None = None,
    **overrides: Any,
) -> IKResult:
    """Joint configurations (B, n) that put the payload centre at ``target`` (B, 3) or (3,), m.

    ``q0`` is the warm start: (n,) for every target or (B, n), one per target (default: the
    robot's rest configuration). ``settings`` / ``overrides``: :class:`IKSettings`.

    Each iteration takes Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e (:func:`dls_step`) on the 6D error
    [position; rotation vector to ``robot.payload_rotation``] (``orientation=True``, the
    default), or on the position alone with a null-space pull toward ``robot.rest``
    (``orientation=False``). With ``free_yaw`` (default: ``robot.free_yaw``) the task is the
    position and the tilt, and the yaw is pulled back toward the held one in the task's null
    space. A joint at its limit that a step pushes further out is locked and the step solved
    again with the others (``clamp``). Steps are capped at ``max_step`` and q is clipped to the
    joint limits after every step, so the result always respects them; ``success`` says whether
    the tolerances were met (position and orientation; the tilt with a free yaw). A target out
    of reach leaves the closest configuration found. Raises
    :class:`~lyapunov_policy.errors.RobotError` for bad targets or warm starts.
    """
    s = (
        settings
        if settings is not None and not overrides
        else build_settings(IKSettings, settings, **overrides)
    )
    orient = holds_orientation(robot, s)
    free = _free_yaw(robot, s) and orient
    x = np.atleast_2d(np.asarray(target, dtype=np.float64))
    if x.ndim != 2 or x.shape[1] != 3 or not np.all(np.isfinite(x)):
        raise RobotError(f"IK targets must be finite with shape (B, 3), got {np.shape(target)}")
    q = _warm_start(robot, q0, len(x))
    rows = slice(3, 5) if free else slice(3, 6)
    yaw_before = np.full(len(x), np.inf)
    it = 0
    for it in range(1, s.iterations + 1):
        e = ik_errors(robot, q, x, orient, free)
        done = (np.linalg.norm(e[:, :3], axis=1) <= s.tolerance) & (
            np.linalg.norm(e[:, rows], axis=1) <= s.orientation_tolerance
        )
        if free:  # ... and the yaw has settled
            done &= np.abs(e[:, 5] - yaw_before) <= s.orientation_tolerance
            yaw_before = e[:, 5]
        if done.all():
            it -= 1
            break
        dq = _clamped_step(robot, q, e, s, free)
        dq[done] = 0.0
        q = robot.clip(q + dq)
    e = ik_errors(robot, q, x, orient, free)
    pe = np.linalg.norm(e[:, :3], axis=1)
    oe = np.linalg.norm(e[:, rows], axis=1)
    ok = (pe <= s.tolerance) & (oe <= s.orientation_tolerance)
    return IKResult(q, pe, oe, it, ok, e[:, 5] if free else np.zeros(len(x)))


def _warm_start(robot: RobotModel, q0: ArrayLike | None, count: int) -> FloatArray:
    """The (count, n) starting configurations of :func:`solve_ik`, within the joint limits."""
    if q0 is None:
        q = np.broadcast_to(robot.rest, (count, robot.n_joints)).copy()
    else:
        start = robot._q(q0)[0]  # (1, n): one warm start for every target, or (B, n): one each
        if len(start) not in (1, count):
            raise RobotError(
                f"IK warm starts q0 must have shape ({robot.n_joints},), (1, {robot.n_joints}) "
                f"or ({count}, {robot.n_joints}), got {np.shape(q0)}"
            )
        q = np.array(np.broadcast_to(start, (count, robot.n_joints)))
    return robot.clip(q)


def _clamped_step(
    robot: RobotModel, q: FloatArray, e: FloatArray, s: IKSettings, free: bool
) -> FloatArray:
    """One IK step (B, n) from q (B, n) against the errors e (B, 6), capped at ``max_step``."""
    dq = dls_step(robot, q, e, s, free)
    # Joints at a limit that the step pushes further out are locked and the step is solved
    # again without them (joint clamping): the others take up the task.
    locked = ((q <= robot.lower + 1e-9) & (dq < 0)) | ((q >= robot.upper - 1e-9) & (dq > 0))
    if s.clamp and locked.any():
        hit = np.flatnonzero(locked.any(axis=1))
        dq[hit] = dls_step(robot, q[hit], e[hit], s, free, locked[hit])
    big = np.max(np.abs(dq), axis=1, keepdims=True) / s.max_step
    return dq / np.maximum(big, 1.0)


__all__ = [
    "IKResult",
    "IKSettings",
    "dls_step",
    "holds_orientation",
    "ik_errors",
    "solve_ik",
    "tilt_and_yaw",
]
