"""Sound bounds of V, ∇V and ∇²V over boxes, and the per-cell bounds of the certificate.

:class:`IntervalLyapunov` bounds V(x) = φ(u) − φ(0) + ‖u‖, u = (x − x_g)/s, of a
:class:`LyapunovPolicy` and its derivatives over boxes in x (m) with the network intervals of
:mod:`lyapunov_policy.guarantees.intervals`. The cell functions bound, over cells (B, d), V,
the Euler step Δ = dt·π(x) and the decrease V(x + Δ) − (1 − ε)V(x) of the nominal policy:
``"taylor"`` (:func:`_taylor_cells`, second-order forms) or ``"interval"``
(:func:`_interval_cells`, first-order IBP). Every bound is rounded outwards. The derivations:
:see docs/guarantees.md#the-bounds-all-float64-with-outward-rounding.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, get_args

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.guarantees.crown import linear_bounds
from lyapunov_policy.guarantees.intervals import (
    ROUNDING,
    _add,
    _norm_bounds,
    _product,
    _square,
    _unit_bounds,
    interval_network,
    interval_network_hessian,
)
from lyapunov_policy.learning.lyapunov import LyapunovPolicy
from lyapunov_policy.numerics import FloatArray

#: The cell bounds :func:`~lyapunov_policy.guarantees.certify.certify` can use.
BoundKind = Literal["taylor", "interval"]
BOUNDS: tuple[BoundKind, ...] = get_args(BoundKind)


# ---------------------------------------------------------------------------------------------
# V, ∇V and ∇²V over boxes
# ---------------------------------------------------------------------------------------------


@dataclass
class ValueBounds:
    """Bounds of V (B,) and ∇V (B, d) in 1/m over boxes in x; gradients NaN at the goal."""

    v_lo: FloatArray
    v_hi: FloatArray
    g_lo: FloatArray
    g_hi: FloatArray


@dataclass
class SecondOrderBounds(ValueBounds):
    """:class:`ValueBounds` plus bounds of the Hessian ∇²V (B, d, d) in 1/m² over the boxes
    (NaN where a box holds the goal)."""

    h_lo: FloatArray
    h_hi: FloatArray


class IntervalLyapunov:
    """Sound bounds of V, ∇V and ∇²V of a :class:`LyapunovPolicy` over boxes in x (m).

    The network's float64 weights are read once; ``chunk`` boxes go through each batched pass
    (small: the arrays stay in cache). ``linear``: the pre-activation ranges and φ of every
    box pass also get the forward linear-relaxation bounds of
    :func:`~lyapunov_policy.guarantees.crown.linear_bounds` (intersected: the tighter of the
    two per neuron and box).
    """

    def __init__(self, policy: LyapunovPolicy, chunk: int = 512, linear: bool = False) -> None:
        self.layers = policy.net.layers()
        self.linear = bool(linear)
        self.goal = np.asarray(policy.goal, dtype=np.float64)
        self.scale = float(policy.scale)
        self.chunk = int(chunk)
        zero = np.zeros((1, self.goal.size))
        lo, hi, _, _ = interval_network(self.layers, zero, zero, gradient=False)
        self.phi0 = (float(lo[0]), float(hi[0]))

    def _u_box(self, x_lo: FloatArray, x_hi: FloatArray) -> tuple[FloatArray, FloatArray]:
        lo = (x_lo - self.goal) / self.scale
        hi = (x_hi - self.goal) / self.scale
        pad = 1e-15 * (np.abs(lo) + np.abs(hi)) + 1e-300
        return lo - pad, hi + pad

    def _relaxed(self, u_lo: FloatArray, u_hi: FloatArray, linear: bool) -> tuple[Any, Any]:
        """(the linear bounds of φ or None, the pre-activation ranges or None) of the boxes."""
        if not (self.linear and linear):
            return None, None
        p_lo, p_hi, ranges = linear_bounds(self.layers, u_lo, u_hi)
        return (p_lo, p_hi), ranges

    def bounds(
        self, x_lo: FloatArray, x_hi: FloatArray, gradient: bool = True, linear: bool = True
    ) -> ValueBounds:
        """IBP bounds of V and ∇V over the boxes [x_lo, x_hi] (B, d) m (with the linear
        relaxations where the instance has them and ``linear``: off for points).

        Where a box contains the goal the gradient bounds are NaN (V is not differentiable
        there); V's bounds still hold (‖u‖ is bounded directly).
        """
        n, d = x_lo.shape
        v_lo, v_hi = np.empty(n), np.empty(n)
        g_lo, g_hi = np.full((n, d), np.nan), np.full((n, d), np.nan)
        for i in range(0, n, self.chunk):
            j = min(i + self.chunk, n)
            u_lo, u_hi = self._u_box(x_lo[i:j], x_hi[i:j])
            phi, ranges = self._relaxed(u_lo, u_hi, linear)
            p_lo, p_hi, d_lo, d_hi = interval_network(self.layers, u_lo, u_hi, gradient, ranges)
            if phi is not None:
                p_lo, p_hi = np.maximum(p_lo, phi[0]), np.minimum(p_hi, phi[1])
            r_lo, r_hi = _norm_bounds(u_lo, u_hi)
            lo = p_lo - self.phi0[1] + r_lo
            hi = p_hi - self.phi0[0] + r_hi
            v_lo[i:j] = lo - ROUNDING * np.abs(lo)
            v_hi[i:j] = hi + ROUNDING * np.abs(hi)
            if gradient and d_lo is not None and d_hi is not None:
                away = r_lo > 0
                e_lo, e_hi = _unit_bounds(u_lo[away], u_hi[away])
                a = (d_lo[away] + e_lo) / self.scale
                b = (d_hi[away] + e_hi) / self.scale
                g_lo[i:j][away] = a - ROUNDING * np.abs(a) - 1e-300
                g_hi[i:j][away] = b + ROUNDING * np.abs(b) + 1e-300
        return ValueBounds(v_lo, v_hi, g_lo, g_hi)

    def second_order(self, x_lo: FloatArray, x_hi: FloatArray) -> SecondOrderBounds:
        """Bounds of V (B,), ∇V (B, d) 1/m and ∇²V (B, d, d) 1/m² over boxes (B, d) m.

        Where a box holds the goal the derivative bounds are NaN (V's bounds still hold). The
        norm term's derivatives (û and (I − ûûᵀ)/‖u‖): :see docs/guarantees.md (bound 3).
        """
        n, d = x_lo.shape
        v_lo, v_hi = np.empty(n), np.empty(n)
        g_lo, g_hi = np.full((n, d), np.nan), np.full((n, d), np.nan)
        h_lo, h_hi = np.full((n, d, d), np.nan), np.full((n, d, d), np.nan)
        eye = np.eye(d, dtype=bool)
        for i in range(0, n, self.chunk):
            j = min(i + self.chunk, n)
            u_lo, u_hi = self._u_box(x_lo[i:j], x_hi[i:j])
            phi, ranges = self._relaxed(u_lo, u_hi, True)
            p_lo, p_hi, d_lo, d_hi, t_lo, t_hi = interval_network_hessian(
                self.layers, u_lo, u_hi, ranges
            )
            if phi is not None:
                p_lo, p_hi = np.maximum(p_lo, phi[0]), np.minimum(p_hi, phi[1])
            r_lo, r_hi = _norm_bounds(u_lo, u_hi)
            lo = p_lo - self.phi0[1] + r_lo
            hi = p_hi - self.phi0[0] + r_hi
            v_lo[i:j] = lo - ROUNDING * np.abs(lo)
            v_hi[i:j] = hi + ROUNDING * np.abs(hi)
            away = r_lo > 0
            if not away.any():
                continue
            e_lo, e_hi = _unit_bounds(u_lo[away], u_hi[away])  # û (m, d)
            a, b = _add(d_lo[away], d_hi[away], e_lo, e_hi)
            g_lo[i:j][away] = a / self.scale - ROUNDING * np.abs(a) / self.scale
            g_hi[i:j][away] = b / self.scale + ROUNDING * np.abs(b) / self.scale
            # (I − ûûᵀ): 1 − û_i² on the diagonal (in [0, 1]), −û_i û_j off it.
            o_lo, o_hi = _product(e_lo[:, :, None], e_hi[:, :, None], e_lo[:, None], e_hi[:, None])
            sq_lo, sq_hi = _square(e_lo, e_hi)
            o_lo[:, eye], o_hi[:, eye] = sq_lo, sq_hi
            m_lo = np.where(eye, np.clip(1.0 - o_hi, 0.0, 1.0), -o_hi)
            m_hi = np.where(eye, np.clip(1.0 - o_lo, 0.0, 1.0), -o_lo)
            inv_lo = (1.0 / r_hi[away] * (1 - 1e-15))[:, None, None]
            inv_hi = (1.0 / r_lo[away] * (1 + 1e-15))[:, None, None]
            n_lo, n_hi = _product(m_lo, m_hi, inv_lo, inv_hi)
            a, b = _add(t_lo[away], t_hi[away], n_lo, n_hi)
            s2 = self.scale * self.scale
            h_lo[i:j][away] = a / s2 - ROUNDING * np.abs(a) / s2
            h_hi[i:j][away] = b / s2 + ROUNDING * np.abs(b) / s2
        return SecondOrderBounds(v_lo, v_hi, g_lo, g_hi, h_lo, h_hi)

    def value_bounds(self, x_lo: FloatArray, x_hi: FloatArray) -> ValueBounds:
        """Bounds of V (B,) over boxes (the tighter of IBP and the mean-value form) and of ∇V
        (B, d) over the same boxes (NaN where a box holds the goal)."""
        b = self.bounds(x_lo, x_hi, gradient=True)
        c = 0.5 * (x_lo + x_hi)
        r = np.maximum(x_hi - c, c - x_lo)
        centre = self.bounds(c, c, gradient=False, linear=False)
        gmax = np.maximum(np.abs(b.g_lo), np.abs(b.g_hi))  # NaN where the box holds the goal
        spread = np.einsum("ij,ij->i", gmax, r) * (1 + 1e-12)
        ok = np.isfinite(spread)
        lo = np.where(ok, np.maximum(b.v_lo, centre.v_lo - spread), b.v_lo)
        hi = np.where(ok, np.minimum(b.v_hi, centre.v_hi + spread), b.v_hi)
        return ValueBounds(lo, hi, b.g_lo, b.g_hi)


# ---------------------------------------------------------------------------------------------
# The step, the speed and the first-order decrease
# ---------------------------------------------------------------------------------------------


def _speed_bounds(
    policy: LyapunovPolicy, x_lo: FloatArray, x_hi: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Least and largest speed ‖π(x)‖ (B,) m/s over boxes (B, d) where ∇V ≠ 0."""
    sp = policy.speed
    r_lo, r_hi = _norm_bounds(x_lo - policy.goal, x_hi - policy.goal)
    tau = max(sp.taper_radius, 1e-12)
    s_lo = sp.max_speed * np.minimum(1.0, r_lo / tau)
    s_hi = sp.max_speed * np.minimum(1.0, r_hi / tau)
    if sp.learned is not None:  # a learned fraction σ(x) ∈ [floor, 1] multiplies the speed
        s_lo = s_lo * sp.learned.floor
    if sp.velocity_limit is not None:
        # The limit scaling divides by max(1, speed·max_i |n_i|/lim_i) ≤ max(1, speed/min lim).
        s_lo = np.minimum(s_lo, min(sp.velocity_limit))
        s_hi = np.minimum(s_hi, float(np.linalg.norm(sp.velocity_limit)))
    return s_lo * (1 - 1e-12), s_hi * (1 + 1e-12)


def _step_bounds(
    policy: LyapunovPolicy,
    x_lo: FloatArray,
    x_hi: FloatArray,
    g_lo: FloatArray,
    g_hi: FloatArray,
    dt: float,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Bounds over boxes [x_lo, x_hi] (B, d) of the step Δ = dt·π(x) (m) and of e = ∇V/‖∇V‖.

    ``g_lo``/``g_hi`` (B, d): bounds of ∇V over the boxes. Where they contain 0 (or are NaN
    at the goal), e ∈ [−1, 1]^d and Δ ∈ dt·σ_max·[−1, 1]^d (bound 5 of the docs).
    Returns (Δ_lo, Δ_hi, e_lo, e_hi), each (B, d).
    """
    s_lo, s_hi = _speed_bounds(policy, x_lo, x_hi)
    ok = np.all(np.isfinite(g_lo) & np.isfinite(g_hi), axis=1)
    ok &= np.any((g_lo > 0) | (g_hi < 0), axis=1)  # 0 is not in the gradient box
    e_lo = np.full_like(x_lo, -1.0)
    e_hi = np.full_like(x_lo, 1.0)
    if ok.any():
        e_lo[ok], e_hi[ok] = _unit_bounds(g_lo[ok], g_hi[ok])
    a, b = s_lo[:, None], s_hi[:, None]
    d_lo = -dt * np.where(e_hi >= 0, b * e_hi, a * e_hi)  # min of −dt σ e_i
    d_hi = -dt * np.where(e_lo >= 0, a * e_lo, b * e_lo)  # max of −dt σ e_i
    pad = 1e-12 * (np.abs(x_lo) + np.abs(x_hi) + dt * b)
    return d_lo - pad, d_hi + pad, e_lo, e_hi


def _dot_lower(a_lo: Any, a_hi: Any, b_lo: Any, b_hi: Any) -> FloatArray:
    """min of a·b (B,) over a ∈ [a_lo, a_hi], b ∈ [b_lo, b_hi] (B, d), rounded down."""
    p = np.stack([a_lo * b_lo, a_lo * b_hi, a_hi * b_lo, a_hi * b_hi])
    lo = p.min(axis=0).sum(axis=1)
    return np.asarray(lo - 1e-12 * np.abs(p).max(axis=0).sum(axis=1))


def _decrease_bound(
    ivl: IntervalLyapunov,
    policy: LyapunovPolicy,
    x_lo: FloatArray,
    x_hi: FloatArray,
    step: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
    v_hi: FloatArray,
    dt: float,
    eps: float,
    pieces: int,
) -> FloatArray:
    """First-order upper bound (B,) of V(x + dt π(x)) − (1 − ε)V(x) over boxes (B, d).

    ``step``: :func:`_step_bounds` of the boxes; ``v_hi`` (B,) upper bounds of V on them. The
    Euler segment is cut into ``pieces`` pieces, each with an IBP gradient box; +inf where a
    piece's box holds the goal.

    :see docs/guarantees.md#the-bounds-all-float64-with-outward-rounding (bound 6)
    """
    d_lo, d_hi, e_lo, e_hi = step
    s_lo, s_hi = _speed_bounds(policy, x_lo, x_hi)
    total = np.zeros(len(x_lo))
    pad = 1e-15 * (np.abs(x_lo) + np.abs(x_hi) + np.abs(d_lo) + np.abs(d_hi))  # a few ulp
    for j in range(pieces):
        t0, t1 = j / pieces, (j + 1) / pieces
        b_lo = x_lo + np.minimum(t0 * d_lo, t1 * d_lo) - pad
        b_hi = x_hi + np.maximum(t0 * d_hi, t1 * d_hi) + pad
        g = ivl.bounds(b_lo, b_hi, gradient=True)
        dot = _dot_lower(g.g_lo, g.g_hi, e_lo, e_hi)  # NaN where the box holds the goal
        rise = -dt * np.where(dot >= 0, s_lo, s_hi) * dot
        total += (t1 - t0) * rise * np.where(rise > 0, 1 + 1e-12, 1 - 1e-12)
    bound = total + eps * v_hi * (1 + 1e-12)
    return np.where(np.isfinite(bound), bound, np.inf)


def _quadratic_range(h_lo: FloatArray, h_hi: FloatArray, r: FloatArray) -> tuple[Any, Any]:
    """Bounds (B,) of δᵀHδ over H ∈ [h_lo, h_hi] (B, d, d) symmetric and |δ_i| ≤ r_i (B, d).

    δ_i² ∈ [0, r_i²] and δ_iδ_j ∈ [−r_i r_j, r_i r_j], term by term, rounded outwards."""
    d = r.shape[1]
    eye = np.eye(d, dtype=bool)
    rr = r[:, :, None] * r[:, None, :]  # (B, d, d)
    hmax = np.maximum(np.abs(h_lo), np.abs(h_hi))
    hi = np.where(eye, np.maximum(h_hi, 0.0), hmax) * rr
    lo = np.where(eye, np.minimum(h_lo, 0.0), -hmax) * rr
    q_hi, q_lo = hi.sum(axis=(1, 2)), lo.sum(axis=(1, 2))
    return q_lo - 1e-12 * np.abs(lo).sum(axis=(1, 2)), q_hi + 1e-12 * hi.sum(axis=(1, 2))


def _step_curvature(
    h_lo: FloatArray, h_hi: FloatArray, d_lo: FloatArray, d_hi: FloatArray, length: FloatArray
) -> FloatArray:
    """Upper bound (B,) of ΔᵀHΔ over H ∈ [h_lo, h_hi] (B, d, d) and Δ ∈ [d_lo, d_hi] (B, d)
    with ‖Δ‖ ≤ ``length`` (B,): the smaller of the term-by-term interval bound and the
    Gershgorin bound of λ_max(H)⁺·length²."""
    d = d_lo.shape[1]
    total = np.zeros(len(d_lo))
    for i in range(d):
        for j in range(d):
            if i == j:
                m_lo, m_hi = _square(d_lo[:, i], d_hi[:, i])
            else:
                m_lo, m_hi = _product(d_lo[:, i], d_hi[:, i], d_lo[:, j], d_hi[:, j])
            _, p_hi = _product(h_lo[:, i, j], h_hi[:, i, j], m_lo, m_hi)
            total = total + p_hi
    total = total + 1e-12 * np.abs(total)
    eye = np.eye(d, dtype=bool)
    off = np.where(eye, 0.0, np.maximum(np.abs(h_lo), np.abs(h_hi))).sum(axis=2)
    lam = np.maximum(np.diagonal(h_hi, axis1=1, axis2=2) + off, 0.0).max(axis=1)
    gersh = lam * length * length * (1 + 1e-12)
    return np.asarray(np.minimum(total, gersh))


@dataclass
class _CellBounds:
    """Per cell: V bounds (B,), the decrease bound (B,) (+inf: not proven), the step box."""

    v_lo: FloatArray
    v_hi: FloatArray
    decrease: FloatArray
    step_lo: FloatArray
    step_hi: FloatArray


def _taylor_value(
    ivl: IntervalLyapunov, x_lo: FloatArray, x_hi: FloatArray
) -> tuple[NDArray[np.bool_], FloatArray, FloatArray, FloatArray, FloatArray]:
    """Second-order bounds of V (B,) and ∇V (B, d) over cells [x_lo, x_hi] (B, d) m.

    The mean-value and Taylor forms around the centre, intersected with the IBP bounds.
    Returns (ok, V_lo, V_hi, ∇V_lo, ∇V_hi); where the cell holds the goal (``ok`` False) only
    the IBP bound of V holds and ∇V is NaN.

    :see docs/guarantees.md#the-bounds-all-float64-with-outward-rounding (bound 4)
    """
    c = 0.5 * (x_lo + x_hi)
    r = np.maximum(x_hi - c, c - x_lo)
    cell = ivl.second_order(x_lo, x_hi)
    pt = ivl.bounds(c, c, gradient=True, linear=False)
    ok = np.all(np.isfinite(cell.g_lo) & np.isfinite(pt.g_lo), axis=1)
    g_lo, g_hi = cell.g_lo.copy(), cell.g_hi.copy()
    v_lo, v_hi = cell.v_lo.copy(), cell.v_hi.copy()
    if ok.any():
        h_lo, h_hi = cell.h_lo[ok], cell.h_hi[ok]
        hmax = np.maximum(np.abs(h_lo), np.abs(h_hi))
        ro = r[ok]
        spread = np.einsum("nij,nj->ni", hmax, ro) * (1 + 1e-12)
        g_lo[ok] = np.maximum(g_lo[ok], pt.g_lo[ok] - spread)
        g_hi[ok] = np.minimum(g_hi[ok], pt.g_hi[ok] + spread)
        gc = np.maximum(np.abs(pt.g_lo[ok]), np.abs(pt.g_hi[ok]))
        lin = np.einsum("ij,ij->i", gc, ro) * (1 + 1e-12)
        q_lo, q_hi = _quadratic_range(h_lo, h_hi, ro)
        t_lo = pt.v_lo[ok] - lin + 0.5 * q_lo
        t_hi = pt.v_hi[ok] + lin + 0.5 * q_hi
        gm = np.maximum(np.abs(g_lo[ok]), np.abs(g_hi[ok]))
        mv = np.einsum("ij,ij->i", gm, ro) * (1 + 1e-12)
        pad = 1e-12 * (np.abs(pt.v_lo[ok]) + lin + np.abs(q_lo) + np.abs(q_hi) + mv)
        v_lo[ok] = np.maximum(v_lo[ok], np.maximum(t_lo, pt.v_lo[ok] - mv) - pad)
        v_hi[ok] = np.minimum(v_hi[ok], np.minimum(t_hi, pt.v_hi[ok] + mv) + pad)
    return ok, v_lo, v_hi, g_lo, g_hi


def _taylor_cells(
    ivl: IntervalLyapunov,
    policy: LyapunovPolicy,
    x_lo: FloatArray,
    x_hi: FloatArray,
    dt: float,
    eps: float,
) -> _CellBounds:
    """Second-order (Taylor-form) bounds over cells [x_lo, x_hi] (B, d) m.

    V by :func:`_taylor_value`, the step box by :func:`_step_bounds`, and the decrease by
    Taylor's theorem on the Euler segment with the Hessian interval over the hull of the cell
    and its segments. The decrease bound is +inf where that hull holds the goal or (P) fails.

    :see docs/guarantees.md#the-bounds-all-float64-with-outward-rounding (bound 6)
    """
    n = len(x_lo)
    ok, v_lo, v_hi, g_lo, g_hi = _taylor_value(ivl, x_lo, x_hi)
    step = _step_bounds(policy, x_lo, x_hi, g_lo, g_hi, dt)
    d_lo, d_hi = step[0], step[1]
    s_lo, s_hi = _speed_bounds(policy, x_lo, x_hi)
    n_min = np.where(ok, _norm_bounds(np.nan_to_num(g_lo), np.nan_to_num(g_hi))[0], 0.0)
    first = -dt * s_lo * n_min * (1 - 1e-12)
    slack = eps * v_hi * (1 + 1e-12)
    decrease = np.full(n, np.inf)
    todo = np.flatnonzero(ok & (v_lo > 0) & (first + slack < 0))
    if len(todo):
        s_lo_box = x_lo[todo] + np.minimum(d_lo[todo], 0.0)
        s_hi_box = x_hi[todo] + np.maximum(d_hi[todo], 0.0)
        seg = ivl.second_order(s_lo_box, s_hi_box)
        length = dt * s_hi[todo]
        curv = _step_curvature(seg.h_lo, seg.h_hi, d_lo[todo], d_hi[todo], length)
        bound = first[todo] + 0.5 * curv + slack[todo]
        bound += 1e-12 * (np.abs(first[todo]) + np.abs(curv) + slack[todo])
        decrease[todo] = np.where(np.isfinite(bound), bound, np.inf)
    return _CellBounds(v_lo, v_hi, decrease, d_lo, d_hi)


def _interval_cells(
    ivl: IntervalLyapunov,
    policy: LyapunovPolicy,
    x_lo: FloatArray,
    x_hi: FloatArray,
    dt: float,
    eps: float,
    pieces: int,
) -> _CellBounds:
    """First-order bounds over cells (B, d): IBP and mean-value V, the decrease of
    :func:`_decrease_bound` on ``pieces`` pieces of the segment (+inf where (P) fails)."""
    vb = ivl.value_bounds(x_lo, x_hi)
    step = _step_bounds(policy, x_lo, x_hi, vb.g_lo, vb.g_hi, dt)
    todo = np.flatnonzero(vb.v_lo > 0)
    dec = np.full(len(x_lo), np.inf)
    dec[todo] = _decrease_bound(
        ivl,
        policy,
        x_lo[todo],
        x_hi[todo],
        (step[0][todo], step[1][todo], step[2][todo], step[3][todo]),
        vb.v_hi[todo],
        dt,
        eps,
        pieces,
    )
    return _CellBounds(vb.v_lo, vb.v_hi, dec, step[0], step[1])


def _cell_bounds(
    bound: BoundKind,
    ivl: IntervalLyapunov,
    policy: LyapunovPolicy,
    x_lo: FloatArray,
    x_hi: FloatArray,
    dt: float,
    eps: float,
    pieces: int,
) -> _CellBounds:
    """The cell bounds of ``bound`` ("taylor" or "interval") over cells (B, d)."""
    if bound == "taylor":
        return _taylor_cells(ivl, policy, x_lo, x_hi, dt, eps)
    return _interval_cells(ivl, policy, x_lo, x_hi, dt, eps, pieces)


def _point_check(
    policy: LyapunovPolicy, x: FloatArray, dt: float, eps: float
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """(V(x) ≤ 0, V(x + dt π(x)) > (1 − ε) V(x)) (B,) each, float64 point evaluations."""
    v = policy.batch_value(x)
    v1 = policy.batch_value(x + dt * policy.batch_velocity(x))
    return v <= 0, v1 > (1.0 - eps) * v


__all__ = ["BOUNDS", "IntervalLyapunov", "SecondOrderBounds", "ValueBounds"]
