"""The modulation matrix of eq. 15 applied to velocities: 1/Γ, the ordered product, the escape.

For one obstacle M = E D E⁻¹, E = [r, e₁, …, e_{d−1}], D = diag(λ_r, λ_e, …, λ_e),
λ_r = 1 − 1/Γ, λ_e = 1 + 1/Γ, Γ = ρ / (ρ − sd) (eq. 15): :func:`inverse_gamma` computes 1/Γ,
:func:`modulate` applies the product over obstacles (nearest last) to nominal velocities
without ever forming M, and :func:`modulation_matrix` builds M explicitly for analysis and
tests. The derivations, properties and measurements are in ``docs/modulation.md``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.avoidance.settings import ModulationSettings
from lyapunov_policy.avoidance.step_bound import StepBound, bound_step

FloatArray = NDArray[np.float64]

#: Below this, a reference distance ρ counts as zero (the references coincide), m.
RHO_EPS = 1e-12
#: ``basis="reference"`` falls back to the normal where n·r is below this (deep inside only:
#: outside, n·r >= (sd + depth of x_ref in the obstacle) / ρ > 0).
MIN_ALIGNMENT = 1e-2
#: Below this share of the speed a tangential velocity has no usable direction (escape).
TINY = 1e-9


def inverse_gamma(
    sd: FloatArray,
    rho: FloatArray,
    margin: float = 0.0,
    cap: float = 100.0,
    influence: float | None = None,
) -> FloatArray:
    """1/Γ (B, J) = (ρ − (sd − margin)) / ρ (eq. 15 inverted), clipped to [0, cap].

    ``sd`` (B, J) signed distances and ``rho`` (B, J) reference distances, m. Computing 1/Γ
    instead of Γ keeps everything finite (far away 1/Γ → 0, coinciding references hit the
    cap). With ``influence`` (m) 1/Γ is faded out by a smoothstep between sd − margin = 0 and
    ``influence`` (``docs/modulation.md#clamps``, ``#influence-distance``).
    """
    sd_m = sd - margin
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = (rho - sd_m) / np.maximum(rho, RHO_EPS)
    inv = np.clip(inv, 0.0, cap)
    if influence is not None:
        t = np.clip(sd_m / influence, 0.0, 1.0)
        inv *= 1.0 - t * t * (3.0 - 2.0 * t)
    return inv


def modulate(
    velocity: FloatArray,
    sd: FloatArray,
    normals: FloatArray,
    inv_gamma: FloatArray,
    settings: ModulationSettings,
    velocity_limit: FloatArray | None = None,
    directions: FloatArray | None = None,
    bound: StepBound | None = None,
    obstacle_velocity: FloatArray | None = None,
) -> FloatArray:
    """Modulated velocities (B, d) of nominal ``velocity`` (B, d), m/s.

    ``sd`` (B, J) signed distances in m, ``normals`` (B, J, d) unit normals n (obstacle to
    robot), ``inv_gamma`` (B, J) = 1/Γ from :func:`inverse_gamma`, ``directions`` (B, J, d)
    the unit first basis vectors r of E (None: r = n), ``velocity_limit`` (d,) m/s, ``bound``
    the faces of the step bound (None: none).

    Each factor is M_j = λ_e I + (λ_r − λ_e) r nᵀ / (nᵀ r) (= E D E⁻¹), applied from the
    farthest obstacle to the nearest, without the tail effect unless asked; then the escape,
    the guard, the step bound (:func:`~lyapunov_policy.avoidance.step_bound.bound_step`) and
    the velocity limit, in that order (``docs/modulation.md#several-obstacles``,
    ``#the-stuck-free-variant-the-default``). The B = 1 twin is
    :class:`~lyapunov_policy.avoidance.single.SingleModulation`.

    ``obstacle_velocity`` (B, J, d) m/s, the velocity of each obstacle's material point nearest
    to the robot (None: the obstacles stand still): each factor then acts on the velocity
    relative to its obstacle, u ← v_j + M_j (u − v_j), the tail effect, escape and leaving
    judged in that frame, and the velocity limit scales towards the nearest obstacle's
    velocity instead of towards 0 (``docs/modulation.md#moving-obstacles``). The guard
    (``PAPER``) stays in the world frame.
    """
    u = np.array(velocity, dtype=np.float64)  # (B, d), updated in place
    b, n_obs = sd.shape
    rows = np.arange(b)
    sd_m = sd - settings.margin  # (B, J): distance to the grown obstacle
    order = np.argsort(sd_m, axis=1, kind="stable")  # (B, J), nearest first
    lam_r_all = 1.0 - inv_gamma  # (B, J)
    lam_e_all = 1.0 + inv_gamma
    nominal_speed = np.sqrt(np.einsum("bd,bd->b", u, u))  # (B,) ‖π(x)‖, m/s
    speed = nominal_speed.copy()  # (B,) largest speed along the chain
    for rank in range(n_obs - 1, -1, -1):
        j = order[:, rank]
        n = normals[rows, j]  # (B, d)
        vj = None if obstacle_velocity is None else obstacle_velocity[rows, j]  # (B, d)
        if vj is not None:
            u -= vj  # into obstacle j's frame
        lam_r, lam_e = lam_r_all[rows, j], lam_e_all[rows, j]
        un = np.einsum("bd,bd->b", u, n)  # (B,) normal component, > 0: moving away
        away = un >= 0.0
        if settings.tail_effect:
            away &= sd_m[rows, j] < 0.0  # never turn an outward motion inward while inside
        lam_r = np.where(away, 1.0, lam_r)  # moving away: M_j = I
        lam_e = np.where(away, 1.0, lam_e)
        if settings.escape:  # the rows the factor slows down towards the obstacle, outside
            outside = (~away) & (sd_m[rows, j] >= 0.0)
            removed = np.where(outside, np.minimum(1.0 - lam_r, 1.0) * -un, 0.0)  # (B,) m/s
            slowed = np.flatnonzero(removed > 0.0)
            u_in = u[slowed]  # (S, d) the velocity before the factor
        _factor(u, un, n, lam_r, lam_e, None if directions is None else directions[rows, j])
        if settings.escape and slowed.size:
            _escape(u, u_in, n, settings.escape_speed * removed, slowed)
        if vj is not None:
            u += vj
        if n_obs > 1:
            np.maximum(speed, np.sqrt(np.einsum("bd,bd->b", u, u)), out=speed)
    nearest_v = None if obstacle_velocity is None else obstacle_velocity[rows, order[:, 0]]
    if settings.escape and n_obs:
        if nearest_v is not None:
            u -= nearest_v
        _leave(u, sd_m, normals, order[:, 0], settings.escape_speed * nominal_speed)
        if nearest_v is not None:
            u += nearest_v
    if settings.guard and n_obs > 1:
        _guard(u, sd_m, normals, lam_r_all, speed)
    if bound is not None:
        bound_step(u, bound)
    if nearest_v is not None:
        return _limit_towards(u, velocity_limit, settings, nearest_v, bound)
    return _limit(u, velocity_limit, settings)


def _factor(
    u: FloatArray,
    un: FloatArray,
    n: FloatArray,
    lam_r: FloatArray,
    lam_e: FloatArray,
    r: FloatArray | None,
) -> None:
    """u ← M_j u in place, M_j = λ_e I + (λ_r − λ_e) r nᵀ / (nᵀ r) for u (B, d) with normal
    component un (B,), normals n (B, d), the factor's λ's (B,) and first basis vectors r
    (B, d) (None: r = n; where n·r is below MIN_ALIGNMENT, r = n too)."""
    u *= lam_e[:, None]
    if r is None:
        u += ((lam_r - lam_e) * un)[:, None] * n
        return
    nr = np.einsum("bd,bd->b", r, n)  # (B,) > 0 outside
    ok = nr >= MIN_ALIGNMENT
    r = np.where(ok[:, None], r, n)
    a = un / np.where(ok, nr, 1.0)  # r-coordinate of u in the basis E
    u += ((lam_r - lam_e) * a)[:, None] * r


def _escape(
    u: FloatArray, u_in: FloatArray, n: FloatArray, need: FloatArray, rows: NDArray[np.intp]
) -> None:
    """Top up the tangential part of u (B, d) (tangent to the plane of n (B, d)) to ``need``
    (B,) m/s, in place, in the given ``rows`` (S,); u_in (S, d) is the velocity of those rows
    before the factor.

    The direction is u's own tangential part, else u_in's, else the first vector of the
    tangent basis of n (2D: n turned by +90°); it depends on x only
    (``docs/modulation.md#what-gets-a-robot-stuck-and-the-choice-made-here``, item 1).
    """
    w, nn, want = u[rows], n[rows], need[rows]
    wt = w - np.einsum("bd,bd->b", w, nn)[:, None] * nn  # (S, d) tangential part
    tn = np.sqrt(np.einsum("bd,bd->b", wt, wt))
    short = tn < want
    if not short.any():
        return
    idx, w, nn, want, wt, tn = rows[short], w[short], nn[short], want[short], wt[short], tn[short]
    u_in = u_in[short]
    scale = np.maximum(np.sqrt(np.einsum("bd,bd->b", w, w)), want)
    direction = wt.copy()
    flat = tn <= TINY * scale  # no usable direction of its own
    if flat.any():
        ui = u_in[flat]
        ut = ui - np.einsum("bd,bd->b", ui, nn[flat])[:, None] * nn[flat]
        un_t = np.sqrt(np.einsum("bd,bd->b", ut, ut))
        none = un_t <= TINY * np.sqrt(np.einsum("bd,bd->b", ui, ui))
        fixed = _tangent_basis(nn[flat])[:, :, 0]
        direction[flat] = np.where(none[:, None], fixed, ut)
    direction /= np.sqrt(np.einsum("bd,bd->b", direction, direction))[:, None]
    # keep what is there (along its own direction) and add the rest along ``direction``
    u[idx] = w - wt + np.maximum(tn, want)[:, None] * direction


def _leave(
    u: FloatArray,
    sd_m: FloatArray,
    normals: FloatArray,
    deepest: NDArray[np.intp],
    want: FloatArray,
) -> None:
    """Inside the grown obstacle the robot is deepest in (``deepest`` (B,) its index, where
    sd_m (B, J) < 0), give u (B, d) an outward normal speed of at least ``want`` (B,) m/s, in
    place: eq. 15 alone pushes out at (sd/ρ)·|n·π|, which is slow near the surface (the robot
    would creep out over ever smaller steps) and zero where π is tangent to the face."""
    rows = np.flatnonzero(sd_m[np.arange(len(u)), deepest] < 0.0)
    if rows.size == 0:
        return
    n = normals[rows, deepest[rows]]  # (R, d)
    missing = want[rows] - np.einsum("bd,bd->b", u[rows], n)
    u[rows] += np.maximum(missing, 0.0)[:, None] * n


def _guard(
    u: FloatArray, sd_m: FloatArray, normals: FloatArray, lam_r: FloatArray, speed: FloatArray
) -> None:
    """Scale u (B, d) in place so that n_j·u ≥ −λ_r,j · speed for every obstacle j outside
    (``sd_m`` (B, J) ≥ 0), ``speed`` (B,) the largest speed along the product
    (``docs/modulation.md#several-obstacles``)."""
    un = np.einsum("bjd,bd->bj", normals, u)  # (B, J)
    allowed = lam_r * speed[:, None]  # (B, J), ≥ 0 outside
    bad = (sd_m >= 0.0) & (un < -allowed)
    if not bad.any():
        return
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(bad, allowed / -un, np.inf)
    scale = np.minimum(ratio.min(axis=1), 1.0)  # (B,)
    u *= scale[:, None]


def _limit(
    u: FloatArray, velocity_limit: FloatArray | None, settings: ModulationSettings
) -> FloatArray:
    if velocity_limit is None or not settings.respect_velocity_limit:
        return u
    ratio = np.max(np.abs(u) / velocity_limit, axis=1)  # (B,)
    return u / np.maximum(ratio, 1.0)[:, None]


def _limit_towards(
    u: FloatArray,
    velocity_limit: FloatArray | None,
    settings: ModulationSettings,
    anchor: FloatArray,
    bound: StepBound | None = None,
) -> FloatArray:
    """The velocity limit for moving obstacles: u (B, d) is pulled towards ``anchor`` (B, d)
    (the nearest obstacle's velocity, clipped into the limits and put through the step bound
    itself), u ← a + α (u − a) with the largest α in [0, 1] that meets the limit. The anchor
    meets the nearest obstacle's bound (and, after the bound, the others where it can), and
    the bounds are half-spaces, so this keeps them where scaling towards 0 would not (an
    approaching obstacle needs a velocity away from it)."""
    if velocity_limit is None or not settings.respect_velocity_limit:
        return u
    over = np.abs(u) > velocity_limit  # (B, d)
    rows = np.flatnonzero(over.any(axis=1))
    if rows.size == 0:
        return u
    a = np.clip(anchor[rows], -velocity_limit, velocity_limit)
    if bound is not None:
        bound_step(a, _rows_of(bound, rows))
    ur = u[rows]
    with np.errstate(divide="ignore", invalid="ignore"):
        alpha = (np.sign(ur) * velocity_limit - a) / (ur - a)  # (R, d) where the axis is over
    alpha = np.where(over[rows], np.clip(alpha, 0.0, 1.0), 1.0).min(axis=1)
    out = u.copy()
    out[rows] = a + alpha[:, None] * (ur - a)
    return out


def _rows_of(bound: StepBound, rows: NDArray[np.intp]) -> StepBound:
    """The step bound of the given rows only."""
    return StepBound(
        bound.distances[rows],
        bound.normals[rows],
        bound.bounded[rows],
        bound.dt,
        bound.kappa,
        None if bound.speeds is None else bound.speeds[rows],
    )


def modulation_matrix(
    normals: FloatArray,
    inv_gamma: FloatArray,
    sd: FloatArray,
    directions: FloatArray | None = None,
) -> FloatArray:
    """The combined matrix M (B, d, d) = M_nearest ⋯ M_farthest, without tail effect removal,
    guard or velocity limit (for analysis and tests; :func:`modulate` is what the policy uses).
    Arguments as in :func:`modulate`; each M_j is built as E D E⁻¹ with an explicit inverse.
    """
    b, n_obs, d = normals.shape
    m = np.broadcast_to(np.eye(d), (b, d, d)).copy()
    rows = np.arange(b)
    order = np.argsort(sd, axis=1, kind="stable")
    for rank in range(n_obs - 1, -1, -1):
        j = order[:, rank]
        n = normals[rows, j]
        r = n if directions is None else directions[rows, j]
        lam_r, lam_e = 1.0 - inv_gamma[rows, j], 1.0 + inv_gamma[rows, j]
        e = np.concatenate([r[:, :, None], _tangent_basis(n)], axis=2)  # (B, d, d) E
        dd = np.concatenate([lam_r[:, None], np.repeat(lam_e[:, None], d - 1, axis=1)], axis=1)
        mj = (e * dd[:, None, :]) @ np.linalg.inv(e)
        m = mj @ m
    return m


def _tangent_basis(n: FloatArray) -> FloatArray:
    """(B, d, d−1) orthonormal bases of the planes orthogonal to unit normals n (B, d).

    Only used to build M explicitly; :func:`modulate` never needs one (D is λ_e on the whole
    tangent plane), so no basis can flip discontinuously in the policy itself.
    """
    d = n.shape[1]
    if d == 2:
        return np.stack([-n[:, 1], n[:, 0]], axis=1)[:, :, None]  # r rotated by 90°
    # Householder reflection that maps e_k (the axis least aligned with n) to n: its other
    # columns are orthonormal and orthogonal to n.
    k = np.argmin(np.abs(n), axis=1)
    ek = np.eye(d)[k]
    w = ek - n
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    h = np.eye(d) - 2.0 * w[:, :, None] * w[:, None, :]  # (B, d, d), h e_k = n
    cols = np.array([[i for i in range(d) if i != kk] for kk in range(d)])[k]  # (B, d−1)
    return np.take_along_axis(h, cols[:, None, :], axis=2)
