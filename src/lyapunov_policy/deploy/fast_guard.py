"""The link guard compiled around its coal queries: the twin of
:class:`~lyapunov_policy.arm.guard.LinkGuard` for B = 1.

:class:`FastGuard` keeps ``LinkGuard``'s maths (the velocity damper of every (link, obstacle)
pair closer than the activation distance, the min-norm projection) and changes only which pairs
reach coal. The library asks coal about every pair whose axis-aligned boxes come within the
activation distance; here a compiled screen first takes that same box test and then a tighter
lower bound on the distance (the largest gap between the two hulls' projections on their face
normals and on the cross products of those: every unit axis gives a lower bound), and only the
pairs that bound leaves within ``activation + margin`` go to coal, through the library's own
:meth:`~lyapunov_policy.arm.clearance.RobotClearance.contacts`. The pairs screened out are
those the library drops after asking coal (distance >= activation), so the result is the
same; ``tests/deploy/test_fast_arm.py`` pins it to ``LinkGuard`` (1e-9).

Frames and units as in :mod:`lyapunov_policy.arm.robot`: rad, m, world frame.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.arm.guard import LinkGuard
from lyapunov_policy.deploy.fast_ik import chain_frames
from lyapunov_policy.deploy.fast_jit import jit

FloatArray = NDArray[np.float64]

#: Slack (m) of the screen: a pair whose bound is under activation + MARGIN goes to coal, so
#: coal's own tolerance can never put a screened-out pair under the activation distance.
MARGIN = 1e-5


def _directions(normals: FloatArray) -> FloatArray:
    """The distinct directions (k, 3) among unit ``normals`` (m, 3), up to sign."""
    out: list[FloatArray] = []
    for n in normals:
        if all(abs(abs(float(n @ u)) - 1.0) > 1e-9 for u in out):
            out.append(n / np.linalg.norm(n))
    return np.array(out).reshape(-1, 3)


def _padded(rows: list[FloatArray]) -> tuple[FloatArray, NDArray[np.int64]]:
    """Arrays (K, max, 3) of the (m_k, 3) ``rows`` (padding repeats the first row) and m_k."""
    width = max(len(r) for r in rows)
    out = np.empty((len(rows), width, 3))
    for i, r in enumerate(rows):
        out[i] = r[0]
        out[i, : len(r)] = r
    return out, np.array([len(r) for r in rows], dtype=np.int64)


@jit()
def _gap(u: FloatArray, wa: FloatArray, na: int, wb: FloatArray, nb: int) -> float:
    """The gap (m) between the projections on unit u (3,) of the points wa[:na] and wb[:nb]
    (negative where they overlap): a lower bound on the distance of their hulls."""
    lo_a, hi_a, lo_b, hi_b = np.inf, -np.inf, np.inf, -np.inf
    for i in range(na):
        s = u[0] * wa[i, 0] + u[1] * wa[i, 1] + u[2] * wa[i, 2]
        lo_a, hi_a = min(lo_a, s), max(hi_a, s)
    for i in range(nb):
        s = u[0] * wb[i, 0] + u[1] * wb[i, 1] + u[2] * wb[i, 2]
        lo_b, hi_b = min(lo_b, s), max(hi_b, s)
    return max(lo_b - hi_a, lo_a - hi_b)


@jit()
def _lower_bound(
    wa: FloatArray,
    na: int,
    ua: FloatArray,
    nua: int,
    wb: FloatArray,
    nb: int,
    ub: FloatArray,
    nub: int,
) -> float:
    """A lower bound (m) on the distance of the hulls of wa[:na] and wb[:nb] (world points)
    from their face directions ua[:nua], ub[:nub] (unit, world) and their cross products."""
    best = -np.inf
    for i in range(nua):
        best = max(best, _gap(ua[i], wa, na, wb, nb))
    for i in range(nub):
        best = max(best, _gap(ub[i], wa, na, wb, nb))
    u = np.empty(3)
    for i in range(nua):
        for j in range(nub):
            a, b = ua[i], ub[j]
            u[0] = a[1] * b[2] - a[2] * b[1]
            u[1] = a[2] * b[0] - a[0] * b[2]
            u[2] = a[0] * b[1] - a[1] * b[0]
            s = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
            if s > 1e-6:
                u /= s
                best = max(best, _gap(u, wa, na, wb, nb))
    return best


@jit()
def guard_screen(
    q: FloatArray,
    origins: FloatArray,
    axes: FloatArray,
    t_base: FloatArray,
    link_v: FloatArray,
    link_nv: NDArray[np.int64],
    link_u: FloatArray,
    link_nu: NDArray[np.int64],
    obs_v: FloatArray,
    obs_nv: NDArray[np.int64],
    obs_u: FloatArray,
    obs_nu: NDArray[np.int64],
    obs_lo: FloatArray,
    obs_hi: FloatArray,
    activation: float,
    tf: FloatArray,
    joint_axes: FloatArray,
    cand: NDArray[np.bool_],
) -> int:
    """Frames ``tf`` (n + 1, 4, 4) and world joint axes (n, 3) at q (n,), and ``cand`` (n, J):
    the (link, obstacle) pairs that may come within ``activation`` (m), of those whose boxes do
    (``LinkGuard``'s screen) the ones the projection bound leaves under activation + MARGIN.
    Links are hulls ``link_v`` (n, V, 3) (link frames, ``link_nv`` used rows) with face
    directions ``link_u`` (n, U, 3); obstacles ``obs_v`` (J, M, 3) (world) with ``obs_u``
    and boxes [obs_lo, obs_hi] (J, 3). Returns the number of candidate pairs."""
    n, n_obs = link_v.shape[0], obs_v.shape[0]
    chain_frames(q, origins, axes, t_base, tf)
    w = np.empty((link_v.shape[1], 3))
    u = np.empty((link_u.shape[1], 3))
    lo, hi = np.empty(3), np.empty(3)
    count = 0
    for k in range(n):
        t = tf[k + 1]
        for r in range(3):
            joint_axes[k, r] = t[r, 0] * axes[k, 0] + t[r, 1] * axes[k, 1] + t[r, 2] * axes[k, 2]
        nv = link_nv[k]
        for i in range(nv):
            v = link_v[k, i]
            for r in range(3):
                w[i, r] = (v[0] * t[r, 0] + v[1] * t[r, 1] + v[2] * t[r, 2]) + t[r, 3]
        for r in range(3):
            lo[r], hi[r] = w[0, r], w[0, r]
            for i in range(1, nv):
                lo[r], hi[r] = min(lo[r], w[i, r]), max(hi[r], w[i, r])
        for i in range(link_nu[k]):
            v = link_u[k, i]
            for r in range(3):
                u[i, r] = v[0] * t[r, 0] + v[1] * t[r, 1] + v[2] * t[r, 2]
        for j in range(n_obs):
            cand[k, j] = False
            g2 = 0.0
            for r in range(3):
                g = max(max(obs_lo[j, r] - hi[r], lo[r] - obs_hi[j, r]), 0.0)
                g2 += g * g
            if not math.sqrt(g2) < activation:
                continue
            bound = _lower_bound(w, nv, u, link_nu[k], obs_v[j], obs_nv[j], obs_u[j], obs_nu[j])
            if bound < activation + MARGIN:
                cand[k, j] = True
                count += 1
    return count


@jit()
def _project(step: FloatArray, a: FloatArray, beta: FloatArray) -> bool:
    """``LinkGuard``'s projection in place: the smallest change of ``step`` (n,) that meets
    a·step >= β on the rows it breaks (a (m, n), β (m,)), repeated while newly broken rows
    join; returns whether any row was broken at first."""
    m = a.shape[0]
    viol = a @ step
    active = np.empty(m, dtype=np.bool_)
    for i in range(m):
        active[i] = viol[i] < beta[i] - 1e-12
    changed = active.any()
    for _ in range(m):
        if not active.any():
            break
        idx = np.flatnonzero(active)
        av = np.ascontiguousarray(a[idx])
        rhs = beta[idx] - av @ step
        x = np.linalg.solve(av @ av.T + 1e-12 * np.eye(len(idx)), rhs)
        step += av.T @ x
        viol = a @ step
        for i in range(m):
            active[i] = active[i] or viol[i] < beta[i] - 1e-9
    return bool(changed)


@jit()
def damp_and_project(
    step: FloatArray,
    tf: FloatArray,
    joint_axes: FloatArray,
    links: NDArray[np.int64],
    dist: FloatArray,
    points: FloatArray,
    normals: FloatArray,
    activation: float,
    distance: float,
    gain: float,
) -> bool:
    """``step`` (n,) corrected in place to meet the dampers of the pairs (link index into
    links 1..n, signed distance (m), witness point on the link (3,), unit normal from the
    obstacle (3,)) closer than ``activation``: nᵀ J_p Δq >= −gain (d − distance). Returns
    whether the step changed (``LinkGuard``'s ``changed``)."""
    n = step.shape[0]
    rows = np.zeros((len(links), n))
    beta = np.empty(len(links))
    count = 0
    for c in range(len(links)):
        if dist[c] >= activation:
            continue
        nx, ny, nz = normals[c, 0], normals[c, 1], normals[c, 2]
        for m in range(links[c] + 1):
            lx = points[c, 0] - tf[m + 1, 0, 3]
            ly = points[c, 1] - tf[m + 1, 1, 3]
            lz = points[c, 2] - tf[m + 1, 2, 3]
            cx, cy, cz = ly * nz - lz * ny, lz * nx - lx * nz, lx * ny - ly * nx
            z = joint_axes[m]
            rows[count, m] = z[0] * cx + z[1] * cy + z[2] * cz
        beta[count] = -gain * (dist[c] - distance)
        count += 1
    if count == 0:
        return False
    return _project(step, rows[:count], beta[:count])


class FastGuard:
    """``guard(q (n,) rad, dq (n,) rad) -> (dq (n,), changed)``: ``LinkGuard`` for one state,
    with the compiled screen in front of coal (see the module). Built from the library
    ``guard`` whose distance, activation, gain and obstacles it takes. The returned step is
    the guard's own buffer, overwritten by the next call."""

    def __init__(self, guard: LinkGuard) -> None:
        robot = guard.robot
        self.guard = guard
        self.origins = np.array([j.origin for j in robot.joints], dtype=np.float64)  # (n, 3) m
        self.axes = np.array([j.axis for j in robot.joints], dtype=np.float64)  # (n, 3) unit
        self.t_base = np.ascontiguousarray(robot.T_world_base, dtype=np.float64)
        links = robot.links[1:]  # the guarded hulls, links 1..n
        self.link_v, self.link_nv = _padded([h.vertices for h in links])
        self.link_u, self.link_nu = _padded([_directions(h.facet_normals) for h in links])
        obstacles = [guard.clearance.scene.obstacles[j].hull for j in guard.keep]
        if obstacles:
            self.obs_v, self.obs_nv = _padded([h.world_vertices for h in obstacles])
            self.obs_u, self.obs_nu = _padded(
                [_directions(h.facet_normals @ h.rotation.T) for h in obstacles]
            )
        else:
            self.obs_v, self.obs_nv = np.zeros((0, 1, 3)), np.zeros(0, dtype=np.int64)
            self.obs_u, self.obs_nu = np.zeros((0, 1, 3)), np.zeros(0, dtype=np.int64)
        self.obs_lo = np.ascontiguousarray(guard.lo)
        self.obs_hi = np.ascontiguousarray(guard.hi)
        n = robot.n_joints
        self.tf = np.zeros((n + 1, 4, 4))  # frames at the last q, (n + 1, 4, 4)
        self.joint_axes = np.zeros((n, 3))  # world joint axes at the last q
        self.cand = np.zeros((n, len(obstacles)), dtype=np.bool_)  # (n, J) pairs sent to coal
        self.step = np.zeros(n)
        self.coal_pairs = 0  # pairs the last call sent to coal
        self(robot.rest, np.zeros(n))  # warm-up (compiles once)

    def __call__(self, q: FloatArray, dq: FloatArray) -> tuple[FloatArray, bool]:
        step = self.step
        step[:] = dq
        g = self.guard
        count = guard_screen(
            q,
            self.origins,
            self.axes,
            self.t_base,
            self.link_v,
            self.link_nv,
            self.link_u,
            self.link_nu,
            self.obs_v,
            self.obs_nv,
            self.obs_u,
            self.obs_nu,
            self.obs_lo,
            self.obs_hi,
            g.activation,
            self.tf,
            self.joint_axes,
            self.cand,
        )
        self.coal_pairs = count
        if count == 0:
            return step, False
        # coal gets the library's own frames: its EPA answer for a penetrating pair moves by
        # micrometres under a change of the pose in the last bit (the screen's frames are
        # equal to these to rounding, ~1e-16)
        tf = g.robot.forward_kinematics(q[None])  # (1, n + 1, 4, 4)
        ks, js = np.nonzero(self.cand)
        found = g.clearance.contacts(tf, (np.zeros(len(ks), np.intp), ks, g.keep[js]))
        changed = damp_and_project(
            step,
            tf[0],
            self.joint_axes,
            ks.astype(np.int64),
            np.array([c.distance for c in found]),
            np.array([c.point_a for c in found]).reshape(-1, 3),
            np.array([c.normal for c in found]).reshape(-1, 3),
            g.activation,
            g.distance,
            g.gain,
        )
        return step, bool(changed)


__all__ = ["MARGIN", "FastGuard", "damp_and_project", "guard_screen"]
