"""Interval arithmetic with outward rounding through the Lyapunov network (the certificate).

Every function returns bounds that hold for every point of its input boxes despite float64
rounding: each interval is widened outwards by :data:`ROUNDING` (relative) or
:data:`_TANH_PAD` (absolute, after tanh). Shapes are batch first: B boxes, d input dimensions.
The derivations (centre/radius and midpoint-radius forms, the rounding margins, the bounds of
tanh'' and of u/‖u‖): :see docs/guarantees.md#the-bounds-all-float64-with-outward-rounding.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from lyapunov_policy.numerics import FloatArray

#: Relative widening of every affine-layer interval (float64 rounding is ~1e-14 at width 128).
ROUNDING = 1e-12
#: Absolute widening of tanh and of 1 − h² (np.tanh is accurate to a few ulp of 1).
_TANH_PAD = 1e-15

Layers = list[tuple[FloatArray, FloatArray]]
#: Sound ranges (z_lo, z_hi) (B, n_k) of the pre-activations of every hidden layer.
Ranges = list[tuple[FloatArray, FloatArray]]


def _clip_range(lo: Any, hi: Any, ranges: Ranges | None, k: int) -> tuple[Any, Any]:
    """[lo, hi] ∩ ``ranges[k]`` (both hold every pre-activation value: so does their meet)."""
    if ranges is None:
        return lo, hi
    r_lo, r_hi = ranges[k]
    new_lo = np.maximum(lo, r_lo)
    return new_lo, np.maximum(np.minimum(hi, r_hi), new_lo)


# ---------------------------------------------------------------------------------------------
# Elementary intervals
# ---------------------------------------------------------------------------------------------


def _affine(c: FloatArray, r: FloatArray, w: FloatArray, b: FloatArray) -> tuple[Any, Any]:
    """Centre/radius of {x W + b : x ∈ [c − r, c + r]} (B, out), widened for rounding."""
    aw = np.abs(w)
    yc = c @ w + b
    yr = r @ aw
    yr += ROUNDING * (np.abs(c) @ aw + np.abs(b) + yr) + 1e-300
    return yc, yr


def _matvec_interval(lo: FloatArray, hi: FloatArray, w: FloatArray) -> tuple[Any, Any]:
    """Interval of g Wᵀ for g ∈ [lo, hi] (B, out) and W (in, out): (B, in), widened."""
    c = 0.5 * (lo + hi)
    r = 0.5 * (hi - lo)
    r = np.maximum(r, np.maximum(hi - c, c - lo))  # [c − r, c + r] ⊇ [lo, hi] despite rounding
    yc, yr = _affine(c, r, w.T, np.zeros(w.shape[0]))
    return yc - yr, yc + yr


def _product(
    a_lo: FloatArray, a_hi: FloatArray, s_lo: FloatArray, s_hi: FloatArray
) -> tuple[Any, Any]:
    """Interval of a·s for a ∈ [a_lo, a_hi], s ∈ [s_lo, s_hi] (any sign), widened."""
    p1, p2, p3, p4 = a_lo * s_lo, a_lo * s_hi, a_hi * s_lo, a_hi * s_hi
    lo = np.minimum(np.minimum(p1, p2), np.minimum(p3, p4))
    hi = np.maximum(np.maximum(p1, p2), np.maximum(p3, p4))
    return lo - ROUNDING * np.abs(lo), hi + ROUNDING * np.abs(hi)


def _add(a_lo: Any, a_hi: Any, b_lo: Any, b_hi: Any) -> tuple[Any, Any]:
    """Interval of a + b, rounded outwards."""
    lo, hi = a_lo + b_lo, a_hi + b_hi
    return lo - ROUNDING * (np.abs(a_lo) + np.abs(b_lo)), hi + ROUNDING * (
        np.abs(a_hi) + np.abs(b_hi)
    )


def _square(lo: Any, hi: Any) -> tuple[Any, Any]:
    """Interval of a² for a ∈ [lo, hi], rounded outwards."""
    sq_lo = np.where((lo <= 0) & (hi >= 0), 0.0, np.minimum(lo * lo, hi * hi))
    sq_hi = np.maximum(lo * lo, hi * hi)
    return sq_lo * (1 - ROUNDING), sq_hi * (1 + ROUNDING)


def _tanh_second(t_lo: Any, t_hi: Any) -> tuple[Any, Any]:
    """Interval of tanh''(z) = 2t³ − 2t (t = tanh z) over t ∈ [t_lo, t_hi] ⊆ [−1, 1]."""
    q_lo = 2.0 * t_lo * (t_lo * t_lo - 1.0)
    q_hi = 2.0 * t_hi * (t_hi * t_hi - 1.0)
    lo, hi = np.minimum(q_lo, q_hi), np.maximum(q_lo, q_hi)
    a = 1.0 / math.sqrt(3.0)
    at_pos = (t_lo <= a) & (t_hi >= a)  # minimum −4/(3√3) at t = 1/√3
    at_neg = (t_lo <= -a) & (t_hi >= -a)  # maximum +4/(3√3) at t = −1/√3
    ext = 4.0 / (3.0 * math.sqrt(3.0))
    lo = np.where(at_pos, -ext, lo)
    hi = np.where(at_neg, ext, hi)
    return lo - 1e-14, hi + 1e-14


def _norm_bounds(lo: FloatArray, hi: FloatArray) -> tuple[FloatArray, FloatArray]:
    """min and max of ‖u‖ (B,) over boxes [lo, hi] (B, d), rounded outwards."""
    near = np.clip(0.0, lo, hi)
    far = np.maximum(np.abs(lo), np.abs(hi))
    n_lo = np.sqrt(np.einsum("ij,ij->i", near, near)) * (1 - 1e-15)
    n_hi = np.sqrt(np.einsum("ij,ij->i", far, far)) * (1 + 1e-15)
    return n_lo, n_hi


def _unit_bounds(lo: FloatArray, hi: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Componentwise bounds (B, d) of u/‖u‖ over boxes [lo, hi] (B, d) that exclude 0.

    Each bound sits at a corner of (u_i, Σ_{j≠i} u_j²) (monotonicity, see the docs)."""
    sq_lo = np.where((lo <= 0) & (hi >= 0), 0.0, np.minimum(lo * lo, hi * hi))
    sq_hi = np.maximum(lo * lo, hi * hi)
    q_lo = sq_lo.sum(axis=1, keepdims=True) - sq_lo  # (B, d): Σ_{j≠i}
    q_hi = sq_hi.sum(axis=1, keepdims=True) - sq_hi
    q_lo = np.maximum(q_lo, 0.0)

    def f(a: FloatArray, q: FloatArray, fallback: float) -> FloatArray:
        den = np.sqrt(a * a + q)
        out = np.divide(a, den, out=np.full_like(a, fallback), where=den > 0)
        return np.asarray(out)

    e_lo = f(lo, np.where(lo >= 0, q_hi, q_lo), -1.0)
    e_hi = f(hi, np.where(hi >= 0, q_lo, q_hi), 1.0)
    pad = 1e-15
    return np.clip(e_lo - pad, -1.0, 1.0), np.clip(e_hi + pad, -1.0, 1.0)


# ---------------------------------------------------------------------------------------------
# First order: φ and ∂φ/∂u (interval bound propagation)
# ---------------------------------------------------------------------------------------------


def interval_network(
    layers: Layers,
    u_lo: FloatArray,
    u_hi: FloatArray,
    gradient: bool = True,
    ranges: Ranges | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray | None, FloatArray | None]:
    """Sound bounds of φ (B,) and ∂φ/∂u (B, d) over boxes [u_lo, u_hi] (B, d).

    ``layers`` are [(W (in, out), b (out,))] float64 with tanh after every hidden layer and the
    last one linear (:meth:`LyapunovNet.layers`). Returns (φ_lo, φ_hi, ∂φ_lo, ∂φ_hi); the
    gradient bounds are None without ``gradient``. Every interval is widened outwards, so
    φ(u) ∈ [φ_lo, φ_hi] for every u in the box despite float64 rounding. ``ranges``: sound
    ranges (z_lo, z_hi) (B, n_k) of each hidden layer's pre-activations over the same boxes
    (:func:`~lyapunov_policy.guarantees.crown.linear_bounds`), intersected with the intervals.
    """
    c = 0.5 * (u_lo + u_hi)
    r = np.maximum(u_hi - c, c - u_lo)
    hs: list[tuple[FloatArray, FloatArray]] = []
    for k, (w, b) in enumerate(layers[:-1]):
        yc, yr = _affine(c, r, w, b)
        z_lo, z_hi = _clip_range(yc - yr, yc + yr, ranges, k)
        h_lo = np.clip(np.tanh(z_lo) - _TANH_PAD, -1.0, 1.0)
        h_hi = np.clip(np.tanh(z_hi) + _TANH_PAD, -1.0, 1.0)
        hs.append((h_lo, h_hi))
        c = 0.5 * (h_lo + h_hi)
        r = np.maximum(h_hi - c, c - h_lo)
    w_out, b_out = layers[-1]
    yc, yr = _affine(c, r, w_out, b_out)
    phi_lo, phi_hi = (yc - yr)[:, 0], (yc + yr)[:, 0]
    if not gradient:
        return phi_lo, phi_hi, None, None
    g_lo = np.broadcast_to(w_out[:, 0], hs[-1][0].shape)  # ∂φ/∂h_L (B, H_L)
    g_hi = g_lo
    for k in range(len(hs) - 1, -1, -1):
        h_lo, h_hi = hs[k]
        sq_hi = np.maximum(h_lo * h_lo, h_hi * h_hi)
        sq_lo = np.where((h_lo <= 0) & (h_hi >= 0), 0.0, np.minimum(h_lo * h_lo, h_hi * h_hi))
        s_lo = np.clip(1.0 - sq_hi - _TANH_PAD, 0.0, 1.0)  # 1 − h² (tanh' of the pre-activation)
        s_hi = np.clip(1.0 - sq_lo + _TANH_PAD, 0.0, 1.0)
        p_lo, p_hi = _product(g_lo, g_hi, s_lo, s_hi)  # ∂φ/∂pre_k
        g_lo, g_hi = _matvec_interval(p_lo, p_hi, layers[k][0])  # ∂φ/∂h_{k−1}
    return phi_lo, phi_hi, g_lo, g_hi


# ---------------------------------------------------------------------------------------------
# Second order: φ, ∂φ/∂u and ∂²φ/∂u² (forward mode, midpoint-radius)
# ---------------------------------------------------------------------------------------------


def _pairs(d: int) -> list[tuple[int, int]]:
    """The index pairs (i, j), i ≤ j, of a symmetric d × d matrix, row by row."""
    return [(i, j) for i in range(d) for j in range(i, d)]


def _mr_affine(c: FloatArray, r: FloatArray, w: FloatArray, aw: FloatArray, colsum: FloatArray):
    """Midpoint-radius image (c W, r |W| + rounding) of [c ± r] (..., n) under x ↦ x W.

    ``w`` (n, m), ``aw`` = |W|, ``colsum`` = Σ_k |W_k·| (m,); returns two (..., m) arrays."""
    n = w.shape[0]
    shape = (*c.shape[:-1], w.shape[1])
    c2 = c.reshape(-1, n)
    r2 = r.reshape(-1, n)
    yc = c2 @ w
    yr = r2 @ aw
    yr += ROUNDING * (np.abs(c2).max(axis=1, keepdims=True) * colsum + yr) + 1e-300
    return yc.reshape(shape), yr.reshape(shape)


#: Midpoint-radius intervals (centre, radius) of one quantity.
_MR = tuple[Any, Any]


def _activation_derivatives(t_lo: FloatArray, t_hi: FloatArray) -> tuple[_MR, _MR]:
    """Midpoint-radius intervals of tanh' = 1 − h² and tanh'' over h ∈ [t_lo, t_hi] (B, n),
    each (B, 1, n) (broadcast over the derivative columns)."""
    sq_lo, sq_hi = _square(t_lo, t_hi)
    s_lo = np.clip(1.0 - sq_hi - _TANH_PAD, 0.0, 1.0)  # tanh'(z) = 1 − h² ≥ 0
    s_hi = np.clip(1.0 - sq_lo + _TANH_PAD, 0.0, 1.0)
    sc = (0.5 * (s_lo + s_hi))[:, None, :]
    sr = (0.5 * (s_hi - s_lo))[:, None, :] * (1 + ROUNDING) + 1e-300
    q_lo, q_hi = _tanh_second(t_lo, t_hi)
    qc = (0.5 * (q_lo + q_hi))[:, None, :]
    qr = (0.5 * (q_hi - q_lo))[:, None, :] * (1 + ROUNDING) + 1e-300
    return (sc, sr), (qc, qr)


def _first_layer_derivatives(
    w: FloatArray, aw: FloatArray, tanh1: _MR, tanh2: _MR, pi: Any, pj: Any
) -> tuple[Any, Any, Any, Any]:
    """(∂h_1 centre, radius, ∂²h_1 centre, radius) of the first hidden layer: ∂z_1/∂u_i =
    W_1[i] exactly and ∂²z_1 = 0, so ∂²h_1 = tanh'' W_i W_j; (1 or B, d or p, n) each."""
    (sc, sr), (qc, qr) = tanh1, tanh2
    jzc = w[None]  # (1, d, n)
    m = (w[pi] * w[pj])[None]  # (1, p, n)
    return sc * jzc, sr * aw[None], qc * m, qr * np.abs(m)


def _chain_derivatives(
    jac: _MR, hess: _MR, w: FloatArray, aw: FloatArray, colsum: FloatArray, tanh1: _MR,
    tanh2: _MR, pi: Any, pj: Any,
) -> tuple[Any, Any, Any, Any]:  # fmt: skip
    """(∂h_k centre, radius, ∂²h_k centre, radius) of a later hidden layer from the previous
    layer's ∂h (B, d, n_in) and ∂²h (B, p, n_in): ∂h = tanh'·∂z and ∂²h = tanh'·∂²z +
    tanh''·∂_iz ∂_jz, products [a ± α][b ± β] ⊆ [ab ± (|a|β + α|b| + αβ)]."""
    (sc, sr), (qc, qr) = tanh1, tanh2
    jzc, jzr = _mr_affine(jac[0], jac[1], w, aw, colsum)  # (B, d, n)
    tzc, tzr = _mr_affine(hess[0], hess[1], w, aw, colsum)  # (B, p, n)
    new_jc = sc * jzc
    new_jr = sc * jzr + sr * (np.abs(jzc) + jzr)
    ac, bc = jzc[:, pi], jzc[:, pj]
    ar, br = jzr[:, pi], jzr[:, pj]
    mc = ac * bc
    mr = np.abs(ac) * br + ar * (np.abs(bc) + br)
    new_tc = sc * tzc + qc * mc
    new_tr = sc * tzr + sr * (np.abs(tzc) + tzr) + np.abs(qc) * mr + qr * (np.abs(mc) + mr)
    return new_jc, new_jr, new_tc, new_tr


def _hessian_layer(
    k: int, w: FloatArray, b: FloatArray, h: _MR, jac: _MR, hess: _MR, pi: Any, pj: Any,
    ranges: Ranges | None = None,
) -> tuple[_MR, _MR, _MR]:  # fmt: skip
    """One hidden layer of the forward pass: the midpoint-radius intervals of h_k (B, n),
    ∂h_k/∂u (B, d, n) and ∂²h_k/∂u² (B, p, n) from those of layer k − 1 (h_0 = u; k = 0
    ignores ``jac`` and ``hess``). ``pi``/``pj`` (p,): the pairs of :func:`_pairs`."""
    n_box, d = h[0].shape[0], int(pj.max()) + 1
    aw = np.abs(w)
    colsum = aw.sum(axis=0)
    zc, zr = _mr_affine(h[0], h[1], w, aw, colsum)
    zc += b
    zr += ROUNDING * np.abs(b)
    z_lo, z_hi = _clip_range(zc - zr, zc + zr, ranges, k)
    t_lo = np.tanh(z_lo) - _TANH_PAD
    t_hi = np.tanh(z_hi) + _TANH_PAD
    np.clip(t_lo, -1.0, 1.0, out=t_lo)
    np.clip(t_hi, -1.0, 1.0, out=t_hi)
    tanh1, tanh2 = _activation_derivatives(t_lo, t_hi)
    if k == 0:
        new_jc, new_jr, new_tc, new_tr = _first_layer_derivatives(w, aw, tanh1, tanh2, pi, pj)
    else:
        new_jc, new_jr, new_tc, new_tr = _chain_derivatives(
            jac, hess, w, aw, colsum, tanh1, tanh2, pi, pj
        )
    jr = new_jr + ROUNDING * (np.abs(new_jc) + new_jr)
    tr = new_tr + ROUNDING * (np.abs(new_tc) + new_tr)
    jac_shape, hess_shape = (n_box, d, w.shape[1]), (n_box, len(pi), w.shape[1])
    jac = (np.broadcast_to(new_jc, jac_shape), np.broadcast_to(jr, jac_shape))
    hess = (np.broadcast_to(new_tc, hess_shape), np.broadcast_to(tr, hess_shape))
    hc = 0.5 * (t_lo + t_hi)
    return (hc, np.maximum(t_hi - hc, hc - t_lo)), jac, hess


def interval_network_hessian(
    layers: Layers, u_lo: FloatArray, u_hi: FloatArray, ranges: Ranges | None = None
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Sound bounds of φ (B,), ∂φ/∂u (B, d) and ∂²φ/∂u² (B, d, d) over boxes [u_lo, u_hi].

    ``layers`` as in :func:`interval_network`. Forward-mode propagation in midpoint-radius
    interval arithmetic, every radius widened for float64 rounding. Returns (φ_lo, φ_hi,
    ∂φ_lo, ∂φ_hi, ∂²φ_lo, ∂²φ_hi); the Hessian bounds are symmetric. ``ranges``: as in
    :func:`interval_network`.
    """
    n_box, d = u_lo.shape
    pairs = _pairs(d)
    pi = np.array([i for i, _ in pairs])
    pj = np.array([j for _, j in pairs])
    hc = 0.5 * (u_lo + u_hi)
    h: _MR = (hc, np.maximum(u_hi - hc, hc - u_lo))
    jac: _MR = (np.zeros(0), np.zeros(0))
    hess: _MR = (np.zeros(0), np.zeros(0))
    for k, (w, b) in enumerate(layers[:-1]):
        h, jac, hess = _hessian_layer(k, w, b, h, jac, hess, pi, pj, ranges)
    w_out, b_out = layers[-1]
    aw = np.abs(w_out)
    colsum = aw.sum(axis=0)
    yc, yr = _mr_affine(h[0], h[1], w_out, aw, colsum)
    yc += b_out
    yr += ROUNDING * np.abs(b_out)
    gc, gr = _mr_affine(jac[0], jac[1], w_out, aw, colsum)  # (B, d, 1)
    hess_c, hess_r = _mr_affine(hess[0], hess[1], w_out, aw, colsum)  # (B, p, 1)
    hess_lo, hess_hi = np.empty((n_box, d, d)), np.empty((n_box, d, d))
    for p, (i, j) in enumerate(pairs):
        hess_lo[:, i, j] = hess_lo[:, j, i] = hess_c[:, p, 0] - hess_r[:, p, 0]
        hess_hi[:, i, j] = hess_hi[:, j, i] = hess_c[:, p, 0] + hess_r[:, p, 0]
    return (
        (yc - yr)[:, 0],
        (yc + yr)[:, 0],
        gc[..., 0] - gr[..., 0],
        gc[..., 0] + gr[..., 0],
        hess_lo,
        hess_hi,
    )


__all__ = ["ROUNDING", "interval_network", "interval_network_hessian"]
