"""The step bound: no Euler step crosses into an obstacle or out of the workspace box.

:func:`step_faces` collects the faces a state is bounded by (each obstacle it is outside of,
and the 2d faces of the box), :func:`bound_step` enforces n_k·ẋ ≥ −κ (e_k − floor)/dt on each
(``docs/modulation.md#the-step-bound-no-tunnelling-between-steps``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.avoidance.settings import ModulationSettings

FloatArray = NDArray[np.float64]

#: The step bound keeps every distance at least this far above the margin, m: it absorbs the
#: rounding of x + dt·ẋ (~1e-16 m a step), which would otherwise let a robot sliding along a
#: face with sd → margin read sd = margin − 1e-17.
STEP_FLOOR = 1e-9
#: Rounding slack of the step bound's final check, relative to the speed (m/s per m/s).
BOUND_SLACK = 1e-12
#: Sweeps of cyclic projection in :func:`bound_step` before its final (always feasible) scaling.
BOUND_SWEEPS = 3
#: Sweeps with moving faces: no scaling can help there (an approaching face needs a velocity
#: away from it), so the projections must find the intersection of the half-spaces themselves
#: (e.g. sliding sideways between a descending obstacle and the floor).
MOVING_SWEEPS = 30


@dataclass(frozen=True)
class StepBound:
    """The faces that :func:`bound_step` bounds: obstacles and workspace limits alike.

    ``distances`` (B, K) m above the margin (sd − margin for an obstacle, x_i − lower_i and
    upper_i − x_i for the limits), ``normals`` (B, K, d) unit normals pointing away from the
    face (towards the free side), ``bounded`` (B, K) which faces count (an obstacle the robot
    is inside does not: its modulation pushes the robot out), ``dt`` the longest step in s,
    ``kappa`` the share of the distance one step may close, ``speeds`` (B, K) m/s the speed
    n_k·v_k at which each face itself moves along its normal (None: every face stands still;
    a moving obstacle's bound holds in its frame: n·ẋ ≥ n·v − b).
    """

    distances: FloatArray
    normals: FloatArray
    bounded: NDArray[np.bool_]
    dt: float
    kappa: float
    speeds: FloatArray | None = None


def bound_step(u: FloatArray, bound: StepBound) -> None:
    """Enforce n_k·u ≥ −b_k, b_k = κ·max(e_k − floor, 0)/dt, on u (B, d) m/s in place, for
    every bounded face k (e_k = ``bound.distances``, floor = :data:`STEP_FLOOR`).

    For convex faces no Euler step of length ≤ dt from outside a face's margin then ends — or
    passes — inside it. Only the normal components change: a violated bound gets its missing
    normal speed added (a few cyclic sweeps, the tightest face last), and what is still
    violated after them (concave corners) is met by scaling u down
    (``docs/modulation.md#the-step-bound-no-tunnelling-between-steps``: the guarantee, its
    assumptions, and why the normal component only). The B = 1 twin is
    :func:`~lyapunov_policy.avoidance.single._bound_one`.
    """
    e, nrm, on = bound.distances, bound.normals, bound.bounded
    b = bound.kappa * np.maximum(e - STEP_FLOOR, 0.0) / bound.dt  # (B, K) m/s
    if bound.speeds is not None:
        b = b - bound.speeds  # the face approaches at n·v: the robot must make up for it
    un = np.einsum("bkd,bd->bk", nrm, u)  # (B, K)
    rows = np.flatnonzero(np.any(on & (un < -b), axis=1))
    if rows.size == 0:
        return
    v, nn, bb, act = u[rows], nrm[rows], b[rows], on[rows]
    r = np.arange(len(rows))
    order = np.argsort(np.where(act, -bb, np.inf), axis=1, kind="stable")  # tightest last
    k_faces = e.shape[1]
    for _ in range(BOUND_SWEEPS if bound.speeds is None else MOVING_SWEEPS):
        for rank in range(k_faces):
            k = order[:, rank]
            n = nn[r, k]  # (R, d)
            missing = -bb[r, k] - np.einsum("bd,bd->b", v, n)
            v += np.where(act[r, k] & (missing > 0.0), missing, 0.0)[:, None] * n
    un = np.einsum("bkd,bd->bk", nn, v)
    slack = BOUND_SLACK * np.sqrt(np.einsum("bd,bd->b", v, v))[:, None]
    bad = act & (un < -bb - slack)
    if bound.speeds is not None:
        bad &= bb >= 0.0  # scaling cannot meet a face that approaches faster than allowed
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(bad, bb / -un, np.inf)
    v *= np.minimum(ratio.min(axis=1), 1.0)[:, None]
    u[rows] = v


def step_faces(
    x: FloatArray,
    sd: FloatArray,
    normals: FloatArray,
    settings: ModulationSettings,
    lower: FloatArray,
    upper: FloatArray,
    dt: float,
    obstacle_speeds: FloatArray | None = None,
) -> StepBound | None:
    """The faces the step bound acts on at x (B, d) (None: neither ``step_bound`` nor
    ``limits`` is on): the obstacles (distances sd − margin (B, J), normals (B, J, d),
    bounded while outside) and the 2d faces of the box [lower, upper] (always bounded, so a
    run outside cannot go on); ``dt`` the longest step in s; ``obstacle_speeds`` (B, J) m/s
    the normal speed n_j·v_j of each obstacle's nearest point (None: obstacles stand still)."""
    s = settings
    dist, nrm, on, speeds = [], [], [], []
    if s.step_bound and sd.shape[1]:
        e = sd - s.margin
        dist.append(e)
        nrm.append(normals)
        on.append(e >= 0.0)
        if obstacle_speeds is not None:
            speeds.append(obstacle_speeds)
    if s.limits:
        d = x.shape[1]
        limit_normals = np.concatenate([np.eye(d), -np.eye(d)])  # (2d, d) into the box
        e = np.concatenate([x - lower, upper - x], axis=1)  # (B, 2d)
        dist.append(e)
        nrm.append(np.broadcast_to(limit_normals, (len(x), *limit_normals.shape)))
        on.append(np.ones(e.shape, dtype=bool))
        if obstacle_speeds is not None:
            speeds.append(np.zeros(e.shape))
    if not dist:
        return None
    return StepBound(
        np.concatenate(dist, axis=1),
        np.concatenate(nrm, axis=1),
        np.concatenate(on, axis=1),
        dt,
        s.kappa,
        np.concatenate(speeds, axis=1) if speeds else None,
    )
