"""The B = 1 twin of the batched modulation, in plain Python floats (2D only).

A control loop queries one position at a time, where NumPy's per-call overhead would dominate;
:class:`SingleModulation` runs the same arithmetic as :func:`~lyapunov_policy.avoidance.matrix.
modulate` (with the step bound and the velocity limit) on Python floats, with
:meth:`~lyapunov_policy.scene.clearance.PlanarClearance.components_one` for the distances.
Each function here is named after its batched twin (``_escape_one`` ↔ ``_escape``, …); the
tests pin each pair (batch equals single over many random states).
"""

from __future__ import annotations

import math

from numpy.typing import NDArray

from lyapunov_policy.avoidance.matrix import MIN_ALIGNMENT, RHO_EPS, TINY
from lyapunov_policy.avoidance.settings import ModulationSettings
from lyapunov_policy.avoidance.step_bound import (
    BOUND_SLACK,
    BOUND_SWEEPS,
    MOVING_SWEEPS,
    STEP_FLOOR,
)
from lyapunov_policy.scene.clearance import PlanarClearance

#: One face of the step bound: (e = distance above the margin m, n_x, n_y, bounded).
Face = tuple[float, float, float, bool]


class SingleModulation:
    """The modulation of one 2D velocity, the twin of the batched
    :meth:`~lyapunov_policy.avoidance.modulation.ModulatedPolicy.modulate`.

    ``kernel`` the scene's planar clearance, ``references`` (J, 2) the obstacles' reference
    points (m), ``influence`` the resolved influence distance (m; None: eq. 15 alone),
    ``lower``/``upper`` (2,) the workspace box (m), ``velocity_limit`` (2,) m/s, ``dt`` the
    step bound's longest step (s).
    """

    def __init__(
        self,
        settings: ModulationSettings,
        kernel: PlanarClearance,
        references: NDArray,
        influence: float | None,
        lower: NDArray,
        upper: NDArray,
        velocity_limit: NDArray,
        dt: float,
    ) -> None:
        self.settings = settings
        self.kernel = kernel
        self.influence = influence
        self.dt = dt
        self._ref_x = references[:, 0].tolist()
        self._ref_y = references[:, 1].tolist()
        self._lower = lower.tolist()
        self._upper = upper.tolist()
        self._vlim = [float(v) for v in velocity_limit]

    def velocity(self, x0: float, x1: float, u0: float, u1: float) -> tuple[float, float]:
        """The modulated velocity (m/s) of the nominal (u0, u1) at the position (x0, x1)."""
        s = self.settings
        sdm, nx_l, ny_l, inv, dirs = self._factors(x0, x1)
        order = sorted(range(len(sdm)), key=sdm.__getitem__)  # nearest first, stable
        speed = nominal = math.hypot(u0, u1)
        for j in reversed(order):
            u0, u1 = self._factor_one(u0, u1, nx_l[j], ny_l[j], inv[j], sdm[j], dirs, j)
            speed = max(speed, math.hypot(u0, u1))
        if s.escape and order and sdm[order[0]] < 0.0:
            k = order[0]
            u0, u1 = _leave_one(u0, u1, nx_l[k], ny_l[k], s.escape_speed * nominal)
        if s.guard and len(order) > 1:
            u0, u1 = _guard_one(u0, u1, sdm, nx_l, ny_l, inv, speed)
        faces = self._faces(x0, x1, sdm, nx_l, ny_l)
        if faces:
            u0, u1 = _bound_one(u0, u1, faces, s.kappa, self.dt)
        if s.respect_velocity_limit:
            ratio = max(abs(u0) / self._vlim[0], abs(u1) / self._vlim[1])
            if ratio > 1.0:
                u0, u1 = u0 / ratio, u1 / ratio
        return u0, u1

    def _factors(
        self, x0: float, x1: float
    ) -> tuple[list[float], list[float], list[float], list[float], list[tuple[float, float]]]:
        """Per obstacle: sd − margin, the normal (n_x, n_y), 1/Γ (twin of
        :func:`~lyapunov_policy.avoidance.matrix.inverse_gamma`) and, for the reference basis,
        the unit direction (x − x_ref)/ρ."""
        s = self.settings
        margin, cap, influence = s.margin, s.max_inverse_gamma, self.influence
        reference = s.basis == "reference"
        sdm, nx_l, ny_l, inv, dirs = [], [], [], [], []
        contacts = self.kernel.components_one(x0, x1)
        for (d, nx, ny), cx, cy in zip(contacts, self._ref_x, self._ref_y, strict=True):
            rx, ry = x0 - cx, x1 - cy
            rho = math.sqrt(rx * rx + ry * ry)
            g = (rho - (d - margin)) / max(rho, RHO_EPS)
            g = 0.0 if g < 0.0 else (cap if g > cap else g)
            if influence is not None:
                t = (d - margin) / influence
                t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
                g *= 1.0 - t * t * (3.0 - 2.0 * t)
            sdm.append(d - margin)
            nx_l.append(nx)
            ny_l.append(ny)
            inv.append(g)
            if reference:
                rho = max(rho, RHO_EPS)
                dirs.append((rx / rho, ry / rho))
        return sdm, nx_l, ny_l, inv, dirs

    def _factor_one(
        self,
        u0: float,
        u1: float,
        nx: float,
        ny: float,
        g: float,
        sdm: float,
        dirs: list[tuple[float, float]],
        j: int,
    ) -> tuple[float, float]:
        """One factor M_j of the product, with the tail effect and the escape (the loop body
        of :func:`~lyapunov_policy.avoidance.matrix.modulate`)."""
        s = self.settings
        lam_e = 1.0 + g
        un = u0 * nx + u1 * ny
        if un >= 0.0 and (not s.tail_effect or sdm < 0.0):
            return u0, u1  # moving away: M_j = I
        lam_r = 1.0 - g
        rx, ry, a = nx, ny, un
        if dirs:
            rx, ry = dirs[j]
            nr = rx * nx + ry * ny
            if nr >= MIN_ALIGNMENT:
                a = un / nr
            else:
                rx, ry = nx, ny
        c = (lam_r - lam_e) * a
        i0, i1 = u0, u1
        u0, u1 = lam_e * u0 + c * rx, lam_e * u1 + c * ry
        if s.escape and sdm >= 0.0:
            need = s.escape_speed * min(g, 1.0) * -un
            if need > 0.0:
                u0, u1 = _escape_one(u0, u1, i0, i1, nx, ny, need)
        return u0, u1

    def _faces(
        self, x0: float, x1: float, sdm: list[float], nx_l: list[float], ny_l: list[float]
    ) -> list[Face]:
        """Twin of :func:`~lyapunov_policy.avoidance.step_bound.step_faces`."""
        s = self.settings
        faces: list[Face] = []
        if s.step_bound:
            faces += [(e, nx, ny, e >= 0.0) for e, nx, ny in zip(sdm, nx_l, ny_l, strict=True)]
        if s.limits:
            (lo0, lo1), (up0, up1) = self._lower, self._upper
            faces += [
                (x0 - lo0, 1.0, 0.0, True),
                (x1 - lo1, 0.0, 1.0, True),
                (up0 - x0, -1.0, 0.0, True),
                (up1 - x1, 0.0, -1.0, True),
            ]
        return faces


def _leave_one(u0: float, u1: float, nx: float, ny: float, want: float) -> tuple[float, float]:
    """Twin of :func:`~lyapunov_policy.avoidance.matrix._leave`: an outward normal speed of at
    least ``want`` along (nx, ny), the normal of the obstacle the robot is deepest in."""
    missing = want - (u0 * nx + u1 * ny)
    if missing > 0.0:
        u0, u1 = u0 + missing * nx, u1 + missing * ny
    return u0, u1


def _guard_one(
    u0: float,
    u1: float,
    sdm: list[float],
    nx_l: list[float],
    ny_l: list[float],
    inv: list[float],
    speed: float,
) -> tuple[float, float]:
    """Twin of :func:`~lyapunov_policy.avoidance.matrix._guard`."""
    scale = 1.0
    for j in range(len(sdm)):
        if sdm[j] >= 0.0:
            un = u0 * nx_l[j] + u1 * ny_l[j]
            allowed = (1.0 - inv[j]) * speed
            if un < -allowed:
                scale = min(scale, allowed / -un)
    return u0 * scale, u1 * scale


def _escape_one(
    u0: float, u1: float, i0: float, i1: float, nx: float, ny: float, need: float
) -> tuple[float, float]:
    """Twin of :func:`~lyapunov_policy.avoidance.matrix._escape` for one 2D velocity
    (u0, u1), its input (i0, i1) and normal (nx, ny)."""
    wn = u0 * nx + u1 * ny
    t0, t1 = u0 - wn * nx, u1 - wn * ny
    tn = math.hypot(t0, t1)
    if tn >= need:
        return u0, u1
    if tn <= TINY * max(math.hypot(u0, u1), need):
        inn = i0 * nx + i1 * ny
        t0, t1 = i0 - inn * nx, i1 - inn * ny
        if math.hypot(t0, t1) <= TINY * math.hypot(i0, i1):
            t0, t1 = -ny, nx
    norm = math.hypot(t0, t1)
    keep = max(tn, need)
    return u0 - (u0 - wn * nx) + keep * t0 / norm, u1 - (u1 - wn * ny) + keep * t1 / norm


def _bound_one(
    u0: float,
    u1: float,
    faces: list[Face],
    kappa: float,
    dt: float,
    speeds: list[float] | None = None,
) -> tuple[float, float]:
    """Twin of :func:`~lyapunov_policy.avoidance.step_bound.bound_step` for one 2D velocity
    (m/s); ``faces`` as (e, n_x, n_y, bounded), ``speeds`` the faces' normal speeds n·v (m/s)
    towards the robot, or None for static faces (the twin's ``bound.speeds is None``: fewer
    sweeps, no speed offset)."""
    b = [kappa * max(e - STEP_FLOOR, 0.0) / dt for e, _, _, _ in faces]
    if speeds is not None:
        b = [bk - sp for bk, sp in zip(b, speeds, strict=True)]
    if not any(
        on and u0 * nx + u1 * ny < -bk for (_, nx, ny, on), bk in zip(faces, b, strict=True)
    ):
        return u0, u1
    order = sorted(range(len(faces)), key=lambda k: -b[k] if faces[k][3] else math.inf)
    for _ in range(BOUND_SWEEPS if speeds is None else MOVING_SWEEPS):
        for k in order:
            _, nx, ny, on = faces[k]
            missing = -b[k] - (u0 * nx + u1 * ny)
            if on and missing > 0.0:
                u0, u1 = u0 + missing * nx, u1 + missing * ny
    slack = BOUND_SLACK * math.hypot(u0, u1)
    scale = 1.0
    for (_, nx, ny, on), bk in zip(faces, b, strict=True):
        un = u0 * nx + u1 * ny
        # Scaling cannot meet a face that approaches faster than allowed (bk < 0: moving only).
        if on and un < -bk - slack and bk >= 0.0:
            scale = min(scale, bk / -un)
    return u0 * scale, u1 * scale


# --------------------------------------------------------------------------------------------
# Moving obstacles: the twin of modulate(..., obstacle_velocity) and MovingObstacles.contacts
# --------------------------------------------------------------------------------------------


class ObstacleMotion:
    """The moving obstacles' state for :meth:`SingleModulation.velocity_moving`, in plain floats:
    per obstacle its moved vertices [(x, y)], pivot, linear velocity and angular velocity, the
    robot's vertices, and the tie tolerances of
    :class:`~lyapunov_policy.avoidance.moving.MovingObstacles` (its twin)."""

    def __init__(
        self,
        points: NDArray,
        counts: list[int],
        pivots: NDArray,
        linear: NDArray,
        angular: NDArray,
        robot: NDArray,
        ties: tuple[float, float],
    ) -> None:
        self.points = [
            [tuple(p) for p in pts[:n]] for pts, n in zip(points.tolist(), counts, strict=True)
        ]
        self.pivots = [tuple(p) for p in pivots.tolist()]
        self.linear = [tuple(v) for v in linear.tolist()]
        self.angular = [float(w) for w in angular[:, 0]]
        self.robot = [tuple(p) for p in robot.tolist()]
        self.obs_tie, self.robot_tie = ties

    def velocity(
        self, j: int, x0: float, x1: float, sd: float, nx: float, ny: float
    ) -> tuple[float, float]:
        """Velocity (m/s) of obstacle j's material point nearest to the robot at (x0, x1)."""
        ox, oy, o_unique = _support_one(self.points[j], nx, ny, self.obs_tie)
        rx, ry, r_unique = _support_one(self.robot, -nx, -ny, self.robot_tie)
        bx, by = x0 - sd * nx + rx, x1 - sd * ny + ry
        if o_unique:
            cx, cy = ox, oy
        elif r_unique:
            cx, cy = bx, by
        else:
            cx, cy = 0.5 * (ox + bx), 0.5 * (oy + by)
        (px, py), (vx, vy), w = self.pivots[j], self.linear[j], self.angular[j]
        return vx - w * (cy - py), vy + w * (cx - px)


def _support_one(
    points: list[tuple[float, ...]], dx: float, dy: float, tie: float
) -> tuple[float, float, bool]:
    """Twin of :func:`~lyapunov_policy.avoidance.moving._support` for one direction."""
    best = max(p[0] * dx + p[1] * dy for p in points)
    sx = sy = 0.0
    count = 0
    for p in points:
        if p[0] * dx + p[1] * dy >= best - tie:
            sx, sy, count = sx + p[0], sy + p[1], count + 1
    return sx / count, sy / count, count == 1


def velocity_moving(
    sm: SingleModulation, motion: ObstacleMotion, x0: float, x1: float, u0: float, u1: float
) -> tuple[float, float]:
    """The twin of the batched modulation relative to moving obstacles
    (:func:`~lyapunov_policy.avoidance.matrix.modulate` with ``obstacle_velocity``, the
    step bound with face speeds and the velocity limit towards the nearest obstacle's
    velocity) for one 2D position; the guard of ``PAPER`` stays in the world frame."""
    s = sm.settings
    sdm, nx_l, ny_l, inv, dirs = sm._factors(x0, x1)
    order = sorted(range(len(sdm)), key=sdm.__getitem__)
    vel = [motion.velocity(j, x0, x1, sdm[j] + s.margin, nx_l[j], ny_l[j]) for j in range(len(sdm))]
    speed = nominal = math.hypot(u0, u1)
    for j in reversed(order):
        vx, vy = vel[j]
        w0, w1 = sm._factor_one(u0 - vx, u1 - vy, nx_l[j], ny_l[j], inv[j], sdm[j], dirs, j)
        u0, u1 = w0 + vx, w1 + vy
        speed = max(speed, math.hypot(u0, u1))
    anchor = vel[order[0]] if order else (0.0, 0.0)
    if s.escape and order and sdm[order[0]] < 0.0:
        k, (vx, vy) = order[0], anchor
        w0, w1 = _leave_one(u0 - vx, u1 - vy, nx_l[k], ny_l[k], s.escape_speed * nominal)
        u0, u1 = w0 + vx, w1 + vy
    if s.guard and len(order) > 1:
        u0, u1 = _guard_one(u0, u1, sdm, nx_l, ny_l, inv, speed)
    faces = sm._faces(x0, x1, sdm, nx_l, ny_l)
    speeds = [nx * v[0] + ny * v[1] for nx, ny, v in zip(nx_l, ny_l, vel, strict=True)]
    speeds = speeds if s.step_bound else []
    speeds += [0.0] * (len(faces) - len(speeds))
    if faces:
        u0, u1 = _bound_one(u0, u1, faces, s.kappa, sm.dt, speeds)
    if s.respect_velocity_limit:
        u0, u1 = _limit_towards_one(u0, u1, anchor, sm._vlim, faces, speeds, s.kappa, sm.dt)
    return u0, u1


def _limit_towards_one(
    u0: float,
    u1: float,
    anchor: tuple[float, float],
    vlim: list[float],
    faces: list[Face],
    speeds: list[float],
    kappa: float,
    dt: float,
) -> tuple[float, float]:
    """Twin of :func:`~lyapunov_policy.avoidance.matrix._limit_towards`."""
    if abs(u0) <= vlim[0] and abs(u1) <= vlim[1]:
        return u0, u1
    a0 = min(max(anchor[0], -vlim[0]), vlim[0])
    a1 = min(max(anchor[1], -vlim[1]), vlim[1])
    if faces:
        a0, a1 = _bound_one(a0, a1, faces, kappa, dt, speeds)
    alpha = 1.0
    for ui, ai, li in ((u0, a0, vlim[0]), (u1, a1, vlim[1])):
        if abs(ui) > li:
            alpha = min(alpha, min(max((math.copysign(li, ui) - ai) / (ui - ai), 0.0), 1.0))
    return a0 + alpha * (u0 - a0), a1 + alpha * (u1 - a1)
