"""The tracker's IK step compiled: the twin of :func:`~lyapunov_policy.arm.ik.solve_ik` for B = 1.

:class:`FastIK` runs the damped least-squares iterations of ``solve_ik`` in the mode the
tracker uses (payload orientation held up to a free yaw, joint clamping) for one target and
one warm start, in numba: the forward kinematics of the serial chain
(:meth:`~lyapunov_policy.arm.robot.RobotModel.forward_kinematics`), the payload position and
its tilt and yaw (:func:`~lyapunov_policy.arm.ik.tilt_and_yaw`), the 5-row damped step with the
yaw pulled back along the exact null space (:func:`~lyapunov_policy.arm.ik.dls_step`), locked
joints re-solved, the step cap and the joint clipping, with the same convergence rule and
iteration count. ``tests/deploy/test_fast_arm.py`` pins it to ``solve_ik`` (1e-9 rad).

Frames and units as in :mod:`lyapunov_policy.arm.robot`: rad, m, world frame.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.arm.ik import IKSettings, holds_orientation
from lyapunov_policy.arm.robot import RobotModel
from lyapunov_policy.deploy.fast_jit import jit

FloatArray = NDArray[np.float64]

#: Layout of the settings vector of :func:`ik_track`.
IK_PARAMS = (
    "damping",
    "tolerance",
    "orientation_tolerance",
    "max_step",
    "yaw_gain",
    "yaw_damping",
    "clamp",
    "iterations",
)


@jit()
def _apply(t: FloatArray, local: FloatArray, out: FloatArray) -> None:
    """out (3,) = R local + p of the transform t (4, 4) (a point of a link frame, world)."""
    for r in range(3):
        out[r] = (t[r, 0] * local[0] + t[r, 1] * local[1] + t[r, 2] * local[2]) + t[r, 3]


@jit()
def payload_point(
    q: FloatArray,
    origins: FloatArray,
    axes: FloatArray,
    t_base: FloatArray,
    offset: FloatArray,
    tf: FloatArray,
    out: FloatArray,
) -> None:
    """The payload centre (3,) m at q (n,) into ``out`` (frames into ``tf`` (n + 1, 4, 4)):
    :meth:`~lyapunov_policy.arm.robot.RobotModel.payload_position`."""
    chain_frames(q, origins, axes, t_base, tf)
    _apply(tf[q.shape[0]], offset, out)


@jit()
def chain_frames(
    q: FloatArray, origins: FloatArray, axes: FloatArray, t_base: FloatArray, tf: FloatArray
) -> None:
    """T_world_link (n + 1, 4, 4) of q (n,) into ``tf``: joint origins (n, 3) and unit axes
    (n, 3) in the parent frames, ``t_base`` (4, 4) (URDF rule, Rodrigues rotations)."""
    n = q.shape[0]
    tf[0] = t_base
    rot = np.empty((3, 3))
    for i in range(n):
        ax, ay, az = axes[i, 0], axes[i, 1], axes[i, 2]
        s, c = math.sin(q[i]), math.cos(q[i])
        k = np.array([[0.0, -az, ay], [az, 0.0, -ax], [-ay, ax, 0.0]])
        kk = k @ k
        for r in range(3):
            for col in range(3):
                eye = 1.0 if r == col else 0.0
                rot[r, col] = (eye + s * k[r, col]) + (1.0 - c) * kk[r, col]
        prev = tf[i]
        cur = tf[i + 1]
        for r in range(4):
            for col in range(3):
                cur[r, col] = prev[r, 0] * rot[0, col] + prev[r, 1] * rot[1, col]
                cur[r, col] += prev[r, 2] * rot[2, col]
            cur[r, 3] = prev[r, 0] * origins[i, 0] + prev[r, 1] * origins[i, 1]
            cur[r, 3] += prev[r, 2] * origins[i, 2] + prev[r, 3]


@jit()
def flange_jacobian(tf: FloatArray, axes: FloatArray, offset: FloatArray, jac: FloatArray) -> None:
    """Geometric Jacobian (6, n) of the payload centre (``offset`` (3,) in the flange frame)
    into ``jac``, from the frames ``tf`` (n + 1, 4, 4): rows 0-2 linear, 3-5 angular."""
    n = axes.shape[0]
    p = np.empty(3)
    z = np.empty(3)
    _apply(tf[n], offset, p)
    for i in range(n):
        t = tf[i + 1]
        for r in range(3):
            z[r] = t[r, 0] * axes[i, 0] + t[r, 1] * axes[i, 1] + t[r, 2] * axes[i, 2]
        lx, ly, lz = p[0] - t[0, 3], p[1] - t[1, 3], p[2] - t[2, 3]
        jac[0, i] = z[1] * lz - z[2] * ly
        jac[1, i] = z[2] * lx - z[0] * lz
        jac[2, i] = z[0] * ly - z[1] * lx
        jac[3, i], jac[4, i], jac[5, i] = z[0], z[1], z[2]


@jit()
def free_yaw_errors(
    tf: FloatArray, offset: FloatArray, r_held: FloatArray, target: FloatArray, e: FloatArray
) -> None:
    """Task error (6,) into ``e``: [target − payload (m); tilt_x, tilt_y, yaw (rad)], the
    :func:`~lyapunov_policy.arm.ik.ik_errors` of the free-yaw mode."""
    r = np.ascontiguousarray(tf[tf.shape[0] - 1, :3, :3])
    p = np.empty(3)
    _apply(tf[tf.shape[0] - 1], offset, p)
    for i in range(3):
        e[i] = target[i] - p[i]
    a = r @ np.ascontiguousarray(r_held[2])  # where the axis held vertical points now
    s = math.sqrt(a[1] * a[1] + a[0] * a[0])
    angle = math.atan2(s, a[2])
    scale = angle / s if s > 1e-12 else 0.0
    tx, ty = a[1] * scale, -a[0] * scale
    # the tilt's rotation through its quaternion (scipy's Rotation.from_rotvec().as_matrix())
    th = math.sqrt(tx * tx + ty * ty)
    if th <= 1e-3:
        h = 0.5 - th * th / 48.0 + th**4 / 3840.0
    else:
        h = math.sin(th / 2.0) / th
    x, y, w = h * tx, h * ty, math.cos(th / 2.0)
    x2, y2, w2 = x * x, y * y, w * w
    rt = np.empty((3, 3))
    rt[0, 0], rt[0, 1], rt[0, 2] = x2 - y2 + w2, 2.0 * (x * y), 2.0 * (y * w)
    rt[1, 0], rt[1, 1], rt[1, 2] = 2.0 * (x * y), -x2 + y2 + w2, 2.0 * (-x * w)
    rt[2, 0], rt[2, 1], rt[2, 2] = 2.0 * (-y * w), 2.0 * (x * w), -x2 - y2 + w2
    untilted = rt @ r
    m00 = r_held[0, 0] * untilted[0, 0] + r_held[0, 1] * untilted[0, 1]
    m00 += r_held[0, 2] * untilted[0, 2]
    m10 = r_held[1, 0] * untilted[0, 0] + r_held[1, 1] * untilted[0, 1]
    m10 += r_held[1, 2] * untilted[0, 2]
    e[3], e[4], e[5] = tx, ty, math.atan2(m10, m00)


@jit()
def free_yaw_step(
    jac: FloatArray, e: FloatArray, locked: NDArray[np.bool_], prm: FloatArray, dq: FloatArray
) -> None:
    """The free-yaw damped least-squares step (n,) into ``dq`` (:func:`dls_step`): 5 task
    rows (position, tilt) with λ = prm[0], the yaw pulled back along their null space
    (gain prm[4], damping prm[5]); ``locked`` joints' columns dropped."""
    n = jac.shape[1]
    task = np.empty((5, n))
    jz = np.empty(n)
    for i in range(n):
        for r in range(5):
            task[r, i] = 0.0 if locked[i] else jac[r, i]
        jz[i] = 0.0 if locked[i] else jac[5, i]
    jjt = task @ task.T + prm[0] ** 2 * np.eye(5)
    pinv = np.linalg.solve(jjt, task)  # (5, n), its transpose is the damped pseudo-inverse
    for i in range(n):
        acc = 0.0
        for r in range(5):
            acc += pinv[r, i] * e[r]
        dq[i] = acc
    _, sv, vh = np.linalg.svd(task)  # vh (n, n)
    k = min(5, n)
    small = 1e-9 * max(sv[0], 1e-300)
    d = np.zeros(n)
    cc = 0.0
    for row in range(n):
        if row < k and sv[row] > small:
            continue
        c = 0.0
        for i in range(n):
            c += vh[row, i] * jz[i]
        cc += c * c
        for i in range(n):
            d[i] += c * vh[row, i]
    want = prm[4] * e[5] - jz @ dq
    g = want / (cc + prm[5] ** 2)
    for i in range(n):
        dq[i] += d[i] * g


@jit()
def ik_track(
    q0: FloatArray,
    target: FloatArray,
    origins: FloatArray,
    axes: FloatArray,
    t_base: FloatArray,
    offset: FloatArray,
    r_held: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    prm: FloatArray,
    tf: FloatArray,
    q: FloatArray,
) -> int:
    """:func:`solve_ik` (free yaw, B = 1) from ``q0`` (n,) to ``target`` (3,) m: q (n,) into
    ``q``; returns the iterations taken (its ``IKResult.iterations``). ``prm``: the values of
    :data:`IK_PARAMS`; ``tf`` (n + 1, 4, 4) is scratch (the frames of the last q tried)."""
    n = q0.shape[0]
    for i in range(n):
        q[i] = min(max(q0[i], lower[i]), upper[i])
    e = np.empty(6)
    jac = np.empty((6, n))
    dq = np.empty(n)
    locked = np.zeros(n, dtype=np.bool_)
    yaw_before = np.inf
    it = 0
    for it in range(1, int(prm[7]) + 1):
        chain_frames(q, origins, axes, t_base, tf)
        free_yaw_errors(tf, offset, r_held, target, e)
        pos = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
        tilt = math.sqrt(e[3] * e[3] + e[4] * e[4])
        done = pos <= prm[1] and tilt <= prm[2] and abs(e[5] - yaw_before) <= prm[2]
        yaw_before = e[5]
        if done:
            it -= 1
            break
        flange_jacobian(tf, axes, offset, jac)
        locked[:] = False
        free_yaw_step(jac, e, locked, prm, dq)
        hit = False
        for i in range(n):
            out = (q[i] <= lower[i] + 1e-9 and dq[i] < 0) or (q[i] >= upper[i] - 1e-9 and dq[i] > 0)
            locked[i] = out
            hit = hit or out
        if hit and prm[6] != 0.0:
            free_yaw_step(jac, e, locked, prm, dq)
        big = 0.0
        for i in range(n):
            big = max(big, abs(dq[i]))
        scale = max(big / prm[3], 1.0)
        for i in range(n):
            q[i] = min(max(q[i] + dq[i] / scale, lower[i]), upper[i])
    return it


class FastIK:
    """``ik(target (3,) m, q0 (n,) rad) -> q (n,) rad``: :func:`solve_ik` for one target in
    the tracker's mode, compiled. ``settings`` as for ``solve_ik`` (its free-yaw mode: the
    orientation held, the yaw free by ``settings.free_yaw`` or ``robot.free_yaw``).
    :meth:`supports` says whether a robot and settings are in that mode. The returned array is
    the solver's own buffer, overwritten by the next call."""

    def __init__(self, robot: RobotModel, settings: IKSettings) -> None:
        if not self.supports(robot, settings):
            raise ValueError("FastIK compiles the free-yaw, orientation-holding mode only")
        self.origins = np.array([j.origin for j in robot.joints], dtype=np.float64)  # (n, 3) m
        self.axes = np.array([j.axis for j in robot.joints], dtype=np.float64)  # (n, 3) unit
        self.t_base = np.ascontiguousarray(robot.T_world_base, dtype=np.float64)
        self.offset = np.ascontiguousarray(robot.payload.offset, dtype=np.float64)
        self.r_held = np.ascontiguousarray(robot.payload_rotation, dtype=np.float64)
        self.lower = robot.lower.astype(np.float64)
        self.upper = robot.upper.astype(np.float64)
        s = settings
        self.prm = np.array(
            [
                s.damping,
                s.tolerance,
                s.orientation_tolerance,
                s.max_step,
                s.yaw_gain,
                s.yaw_damping,
                float(s.clamp),
                float(s.iterations),
            ]
        )
        n = robot.n_joints
        self.tf = np.zeros((n + 1, 4, 4))  # (n + 1, 4, 4) scratch frames
        self.q = np.zeros(n)
        self.iterations = 0
        self(self.payload_position(robot.rest), robot.rest)  # warm-up (compiles once)

    @staticmethod
    def supports(robot: RobotModel, settings: IKSettings) -> bool:
        # The compiled kernel holds the tilt (free-yaw IK): only for arms that hold orientation.
        free = robot.free_yaw if settings.free_yaw is None else settings.free_yaw
        return bool(free and holds_orientation(robot, settings))

    def payload_position(self, q: FloatArray) -> FloatArray:
        """The payload centre (3,) m at joints q (n,) rad (a new array)."""
        out = np.empty(3)
        payload_point(q, self.origins, self.axes, self.t_base, self.offset, self.tf, out)
        return out

    def __call__(self, target: FloatArray, q0: FloatArray) -> FloatArray:
        self.iterations = ik_track(
            q0,
            target,
            self.origins,
            self.axes,
            self.t_base,
            self.offset,
            self.r_held,
            self.lower,
            self.upper,
            self.prm,
            self.tf,
            self.q,
        )
        return self.q


__all__ = ["IK_PARAMS", "FastIK", "chain_frames", "flange_jacobian", "ik_track", "payload_point"]
