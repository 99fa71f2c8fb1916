"""Compiled modulation of one velocity: the twin of the B = 1 library path.

:func:`modulate_one` is :meth:`~lyapunov_policy.avoidance.single.
SingleModulation.velocity` (and, in any dimension, the batched
:func:`~lyapunov_policy.avoidance.matrix.modulate` with the step faces of
:func:`~lyapunov_policy.avoidance.step_bound.step_faces` for one row), :func:`nominal_speed`
is :meth:`~lyapunov_policy.policy.SpeedProfile.apply` of one direction. Scalar settings come
packed in ``prm`` (:data:`PARAMS` names the slots), float64 throughout.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from lyapunov_policy.avoidance.matrix import MIN_ALIGNMENT, RHO_EPS, TINY
from lyapunov_policy.avoidance.step_bound import BOUND_SLACK, BOUND_SWEEPS, STEP_FLOOR
from lyapunov_policy.deploy.fast_jit import jit

#: The slots of ``prm``: 1.0/0.0 for flags; influence NaN for None (eq. 15 alone).
PARAMS = (
    "margin",
    "max_inverse_gamma",
    "influence",
    "escape_speed",
    "kappa",
    "dt",
    "reference_basis",
    "tail_effect",
    "guard",
    "escape",
    "limits",
    "step_bound",
    "respect_velocity_limit",
)


@jit()
def nominal_speed(
    x: Any, goal: Any, grad: Any, max_speed: float, taper: float, vlim: Any, out: Any
) -> None:
    """out (d,) = −∇V/‖∇V‖ · speed(x) with the per-axis limit ``vlim`` (d,) (empty: none):
    ``LyapunovPolicy.query`` then ``SpeedProfile.apply`` for one state."""  # pragma: no cover
    d = x.size
    n2 = 0.0
    r2 = 0.0
    for i in range(d):
        n2 += grad[i] * grad[i]
        r2 += (x[i] - goal[i]) ** 2
    n = math.sqrt(n2)
    speed = max_speed * min(1.0, math.sqrt(r2) / max(taper, 1e-12))
    for i in range(d):
        out[i] = grad[i] * (-1.0 / n) * speed if n > 0.0 else 0.0
    if vlim.size:
        ratio = 0.0
        for i in range(d):
            ratio = max(ratio, abs(out[i]) / vlim[i])
        if ratio > 1.0:
            for i in range(d):
                out[i] /= ratio


@jit()
def _stable_order(key: Any, order: Any) -> None:
    """order = argsort(key, kind="stable") (insertion sort: a few dozen entries)."""
    n = key.size  # pragma: no cover - compiled
    for i in range(n):
        order[i] = i
    for i in range(1, n):
        o = order[i]
        k = i - 1
        while k >= 0 and key[order[k]] > key[o]:
            order[k + 1] = order[k]
            k -= 1
        order[k + 1] = o


@jit()
def _tangent(nrm: Any, out: Any) -> None:
    """The first vector of ``_tangent_basis`` of the unit normal nrm (d,) into out (d,)."""
    d = nrm.size  # pragma: no cover - compiled
    if d == 2:
        out[0], out[1] = -nrm[1], nrm[0]
        return
    k = 0
    for i in range(1, d):
        if abs(nrm[i]) < abs(nrm[k]):
            k = i
    col = 1 if k == 0 else 0
    ww = 0.0
    for i in range(d):
        wi = (1.0 if i == k else 0.0) - nrm[i]
        ww += wi * wi
    wn = math.sqrt(ww)
    wc = ((1.0 if col == k else 0.0) - nrm[col]) / wn
    for i in range(d):
        wi = ((1.0 if i == k else 0.0) - nrm[i]) / wn
        out[i] = (1.0 if i == col else 0.0) - 2.0 * wi * wc


@jit()
def _escape(u: Any, u_in: Any, nrm: Any, need: float, tmp: Any) -> None:
    """Top up u's tangential part to ``need`` m/s in place (twin of ``_escape_one``)."""
    d = u.size  # pragma: no cover - compiled
    wn = 0.0
    for i in range(d):
        wn += u[i] * nrm[i]
    tn2, uu = 0.0, 0.0
    for i in range(d):
        tmp[i] = u[i] - wn * nrm[i]
        tn2 += tmp[i] * tmp[i]
        uu += u[i] * u[i]
    tn = math.sqrt(tn2)
    if tn >= need:
        return
    if tn <= TINY * max(math.sqrt(uu), need):
        inn, ii, tt = 0.0, 0.0, 0.0
        for i in range(d):
            inn += u_in[i] * nrm[i]
            ii += u_in[i] * u_in[i]
        for i in range(d):
            tmp[i] = u_in[i] - inn * nrm[i]
            tt += tmp[i] * tmp[i]
        if math.sqrt(tt) <= TINY * math.sqrt(ii):
            _tangent(nrm, tmp)
    norm = 0.0
    for i in range(d):
        norm += tmp[i] * tmp[i]
    norm = math.sqrt(norm)
    keep = max(tn, need)
    for i in range(d):
        u[i] = u[i] - (u[i] - wn * nrm[i]) + keep * tmp[i] / norm


@jit()
def _bound(u: Any, e: Any, fn: Any, on: Any, kappa: float, dt: float, bb: Any, order: Any) -> None:
    """Twin of ``bound_step`` / ``_bound_one``: n_k·u ≥ −κ max(e_k − floor, 0)/dt on the
    faces ``on``; e (K,), fn (K, d); ``bb`` (K,) and ``order`` (K,) are work buffers."""
    n_f, d = fn.shape  # pragma: no cover - compiled
    viol = False
    for k in range(n_f):
        bb[k] = kappa * max(e[k] - STEP_FLOOR, 0.0) / dt
        un = 0.0
        for i in range(d):
            un += u[i] * fn[k, i]
        if on[k] and un < -bb[k]:
            viol = True
    if not viol:
        return
    key = e.copy()
    for k in range(n_f):
        key[k] = -bb[k] if on[k] else math.inf
    _stable_order(key, order)
    for _ in range(BOUND_SWEEPS):
        for r in range(n_f):
            k = order[r]
            un = 0.0
            for i in range(d):
                un += u[i] * fn[k, i]
            missing = -bb[k] - un
            if on[k] and missing > 0.0:
                for i in range(d):
                    u[i] += missing * fn[k, i]
    uu = 0.0
    for i in range(d):
        uu += u[i] * u[i]
    slack = BOUND_SLACK * math.sqrt(uu)
    scale = 1.0
    for k in range(n_f):
        un = 0.0
        for i in range(d):
            un += u[i] * fn[k, i]
        if on[k] and un < -bb[k] - slack:
            scale = min(scale, bb[k] / -un)
    for i in range(d):
        u[i] *= scale


# One compiled kernel of ~130 lines on purpose: it is the hot path of a control cycle, and
# every extra compiled call costs about 1 µs of the 20 µs budget (docs/ARCHITECTURE.md).
@jit()
def modulate_one(
    x: Any,
    u: Any,
    sd: Any,
    normals: Any,
    refs: Any,
    prm: Any,
    vlim: Any,
    lower: Any,
    upper: Any,
    work: Any,
    order: Any,
) -> None:
    """Modulate the nominal velocity u (d,) m/s at x (d,) in place: ``sd`` (J,), ``normals``
    (J, d), reference points ``refs`` (J, d), settings ``prm`` (:data:`PARAMS`), limits
    ``vlim``/``lower``/``upper`` (d,). ``work`` (≥ (J + 2d + 8) · (d + 3),) float64 and
    ``order`` (J + 2d,) int64 are scratch space."""  # pragma: no cover - compiled
    n_obs, d = normals.shape
    margin, cap, influence = prm[0], prm[1], prm[2]
    esc_speed, kappa, dt = prm[3], prm[4], prm[5]
    reference, tail, guard = prm[6] > 0.5, prm[7] > 0.5, prm[8] > 0.5
    escape, limits, step_bound, respect = prm[9] > 0.5, prm[10] > 0.5, prm[11] > 0.5, prm[12]
    n_faces = (n_obs if step_bound else 0) + (2 * d if limits else 0)
    sdm = work[:n_obs]
    inv = work[n_obs : 2 * n_obs]
    dirs = work[2 * n_obs : 2 * n_obs + n_obs * d].reshape(n_obs, d)
    at = 2 * n_obs + n_obs * d
    u_in = work[at : at + d]
    tmp = work[at + d : at + 2 * d]
    fe = work[at + 2 * d : at + 2 * d + n_faces]
    bb = work[at + 2 * d + n_faces : at + 2 * d + 2 * n_faces]
    at += 2 * d + 2 * n_faces
    fn = work[at : at + n_faces * d].reshape(n_faces, d)
    for j in range(n_obs):
        rho2 = 0.0
        for i in range(d):
            dirs[j, i] = x[i] - refs[j, i]
            rho2 += dirs[j, i] ** 2
        rho = math.sqrt(rho2)
        s_m = sd[j] - margin
        g = (rho - s_m) / max(rho, RHO_EPS)
        g = 0.0 if g < 0.0 else (cap if g > cap else g)
        if not math.isnan(influence):
            t = s_m / influence
            t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
            g *= 1.0 - t * t * (3.0 - 2.0 * t)
        sdm[j], inv[j] = s_m, g
        for i in range(d):
            dirs[j, i] /= max(rho, RHO_EPS)
    _stable_order(sdm, order[:n_obs])
    nominal = 0.0
    for i in range(d):
        nominal += u[i] * u[i]
    nominal = speed = math.sqrt(nominal)
    for rank in range(n_obs - 1, -1, -1):
        j = order[rank]
        g = inv[j]
        un = 0.0
        for i in range(d):
            un += u[i] * normals[j, i]
        if un >= 0.0 and (not tail or sdm[j] < 0.0):
            continue  # moving away: M_j = I
        lam_e, lam_r = 1.0 + g, 1.0 - g
        a = un
        use_dir = False
        if reference:
            nr = 0.0
            for i in range(d):
                nr += dirs[j, i] * normals[j, i]
            if nr >= MIN_ALIGNMENT:
                a, use_dir = un / nr, True
        c = (lam_r - lam_e) * a
        for i in range(d):
            u_in[i] = u[i]
            u[i] = lam_e * u[i] + c * (dirs[j, i] if use_dir else normals[j, i])
        if escape and sdm[j] >= 0.0:
            need = esc_speed * min(g, 1.0) * -un
            if need > 0.0:
                _escape(u, u_in, normals[j], need, tmp)
        uu = 0.0
        for i in range(d):
            uu += u[i] * u[i]
        speed = max(speed, math.sqrt(uu))
    if escape and n_obs and sdm[order[0]] < 0.0:
        k = order[0]
        un = 0.0
        for i in range(d):
            un += u[i] * normals[k, i]
        missing = esc_speed * nominal - un
        if missing > 0.0:
            for i in range(d):
                u[i] += missing * normals[k, i]
    if guard and n_obs > 1:
        scale = 1.0
        for j in range(n_obs):
            if sdm[j] >= 0.0:
                un = 0.0
                for i in range(d):
                    un += u[i] * normals[j, i]
                allowed = (1.0 - inv[j]) * speed
                if un < -allowed:
                    scale = min(scale, allowed / -un)
        for i in range(d):
            u[i] *= scale
    if n_faces:
        on = np.ones(n_faces, dtype=np.bool_)
        f = 0
        if step_bound:
            for j in range(n_obs):
                fe[f] = sdm[j]
                on[f] = sdm[j] >= 0.0
                for i in range(d):
                    fn[f, i] = normals[j, i]
                f += 1
        if limits:
            for k in range(2 * d):
                for i in range(d):
                    fn[f, i] = 0.0
                axis = k % d
                fn[f, axis] = 1.0 if k < d else -1.0
                fe[f] = x[axis] - lower[axis] if k < d else upper[axis] - x[axis]
                f += 1
        _bound(u, fe, fn, on, kappa, dt, bb, order[:n_faces])
    if respect > 0.5:
        ratio = 0.0
        for i in range(d):
            ratio = max(ratio, abs(u[i]) / vlim[i])
        if ratio > 1.0:
            for i in range(d):
                u[i] /= ratio
