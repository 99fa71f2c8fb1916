"""Linear relaxations through the tanh network (forward CROWN-style bounds) for the certificate.

Interval bound propagation (:mod:`~lyapunov_policy.guarantees.intervals`) forgets, layer after
layer, that every neuron depends on the same few inputs u ∈ ℝ^d; its pre-activation intervals
grow with the product of the weight norms. :func:`linear_bounds` keeps that dependency: each
neuron gets two linear functions of the input, ℓ(u) ≤ z(u) ≤ U(u) over the box, propagated
forward (d + 1 numbers per neuron and bound: in 2D and 3D as cheap as the forward-mode
gradient). Through an affine layer the forms are exact (W⁺ on the lower form, W⁻ on the upper
one); through tanh, with [l, u] the concrete range of z, tanh(z) ∈ [αz + β_lo, αz + β_hi] for any
slope α ≥ 0 (the chord slope here) with β_lo, β_hi the least and largest value of tanh(z) − αz
on [l, u] — exact: the endpoints and the critical points ±atanh(√(1 − α)). Their gap shrinks
with the square of the range, so on small cells the pre-activation bounds are nearly exact
where IBP's are not.

The concrete pre-activation ranges (intersected with IBP's) replace IBP's in the value, gradient
and Hessian passes of :mod:`~lyapunov_policy.guarantees.intervals` (tighter tanh' and tanh''
intervals), and the output form bounds φ itself. Every float operation is covered by a
relative margin of :data:`~lyapunov_policy.guarantees.intervals.ROUNDING` (≥ 10³ times the
float64 error of a width-256 dot product) put into the forms' constants: the bounds hold for
every u of the box despite rounding. :see docs/guarantees.md (bound 7).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lyapunov_policy.guarantees.intervals import _TANH_PAD, ROUNDING, Layers, _affine
from lyapunov_policy.numerics import FloatArray

#: Absolute margin of the tanh relaxation's offsets (tanh and the products are accurate to a
#: few ulp; the critical point's own rounding changes g = tanh(z) − αz only at second order).
_RELAX_PAD = 1e-14

Bounds = list[tuple[FloatArray, FloatArray]]


def _concretize(form: FloatArray, r: FloatArray, upper: bool) -> FloatArray:
    """min (or max with ``upper``) of f(u) = f₀ + Σ f_i (u_i − c_i) (B, n) over |u − c| ≤ r,
    rounded outwards. ``form`` (B, d + 1, n): the constant, then the d coefficients."""
    spread = np.einsum("bin,bi->bn", np.abs(form[:, 1:]), r)
    margin = ROUNDING * (np.abs(form[:, 0]) + spread) + 1e-300
    if upper:
        return np.asarray(form[:, 0] + spread + margin)
    return np.asarray(form[:, 0] - spread - margin)


def _affine_forms(
    lo: FloatArray, hi: FloatArray, w: FloatArray, b: FloatArray, r: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Linear bounds (B, d + 1, m) of x W + b given lo(u) ≤ x(u) ≤ hi(u) (B, d + 1, n)."""
    n_box, k, n = lo.shape
    wp, wn = np.maximum(w, 0.0), np.minimum(w, 0.0)
    lo2, hi2 = lo.reshape(-1, n), hi.reshape(-1, n)
    z_lo = (lo2 @ wp + hi2 @ wn).reshape(n_box, k, -1)
    z_hi = (hi2 @ wp + lo2 @ wn).reshape(n_box, k, -1)
    z_lo[:, 0] += b
    z_hi[:, 0] += b
    # The float error of every product and sum, as a bound over the box: into the constants.
    mag = np.abs(lo) + np.abs(hi)
    weight = mag[:, 0] + np.einsum("bin,bi->bn", mag[:, 1:], r)  # (B, n)
    err = ROUNDING * (weight @ np.abs(w) + np.abs(b)) + 1e-300
    z_lo[:, 0] -= err
    z_hi[:, 0] += err
    return z_lo, z_hi


def tanh_relaxation(l: FloatArray, u: FloatArray) -> tuple[Any, Any, Any]:
    """(α, β_lo, β_hi) (B, n) with αz + β_lo ≤ tanh(z) ≤ αz + β_hi for every z ∈ [l, u].

    α is the chord slope (the derivative at the midpoint on tiny ranges), clipped to [0, 1];
    the offsets are the extremes of g(z) = tanh(z) − αz over [l, u], at the endpoints or where
    tanh'(z) = α, widened by :data:`_RELAX_PAD`. Sound for any α in [0, 1]."""
    width = u - l
    mid = 0.5 * (l + u)
    t_l, t_u = np.tanh(l), np.tanh(u)
    chord = np.divide(t_u - t_l, width, out=np.zeros_like(width), where=width > 1e-8)
    alpha = np.clip(np.where(width > 1e-8, chord, 1.0 - np.tanh(mid) ** 2), 0.0, 1.0)
    crit = np.arctanh(np.sqrt(np.clip(1.0 - alpha, 0.0, 1.0 - 1e-16)))  # tanh'(±crit) = α
    g_lo = np.minimum(t_l - alpha * l, t_u - alpha * u)
    g_hi = np.maximum(t_l - alpha * l, t_u - alpha * u)
    for z in (crit, -crit):
        inside = (z > l) & (z < u)
        g = np.tanh(z) - alpha * z
        g_lo = np.where(inside, np.minimum(g_lo, g), g_lo)
        g_hi = np.where(inside, np.maximum(g_hi, g), g_hi)
    pad = _RELAX_PAD * (1.0 + alpha * np.maximum(np.abs(l), np.abs(u)))
    return alpha, g_lo - pad, g_hi + pad


def linear_bounds(
    layers: Layers, u_lo: FloatArray, u_hi: FloatArray
) -> tuple[FloatArray, FloatArray, Bounds]:
    """Forward linear-relaxation bounds over boxes [u_lo, u_hi] (B, d): (φ_lo, φ_hi) (B,) and
    the concrete pre-activation ranges [(z_lo, z_hi)] (B, n_k) of every hidden layer.

    Each range is intersected with the interval (IBP) range of the same pre-activation, run
    alongside from the intersected ranges of the layer before (both are sound, so is their
    intersection), before it is relaxed."""
    c = 0.5 * (u_lo + u_hi)
    r = np.maximum(u_hi - c, c - u_lo)
    hc, hr = c, r  # the interval (IBP) box of the layer's input
    n_box, d = c.shape
    form = np.concatenate([c[:, None, :], np.broadcast_to(np.eye(d), (n_box, d, d))], axis=1)
    lo, hi = form, form  # x(u) = u exactly
    ranges: Bounds = []
    for w, b in layers[:-1]:
        z_lo, z_hi = _affine_forms(lo, hi, w, b, r)
        yc, yr = _affine(hc, hr, w, b)
        l_ = np.maximum(_concretize(z_lo, r, upper=False), yc - yr)
        u_ = np.minimum(_concretize(z_hi, r, upper=True), yc + yr)
        u_ = np.maximum(u_, l_)
        ranges.append((l_, u_))
        t_lo = np.clip(np.tanh(l_) - _TANH_PAD, -1.0, 1.0)
        t_hi = np.clip(np.tanh(u_) + _TANH_PAD, -1.0, 1.0)
        hc = 0.5 * (t_lo + t_hi)
        hr = np.maximum(t_hi - hc, hc - t_lo)
        alpha, b_lo, b_hi = tanh_relaxation(l_, u_)
        a = alpha[:, None, :]
        lo, hi = a * z_lo, a * z_hi
        # α·form is rounded: its error over the box goes into the constant with the offset.
        err_lo = ROUNDING * (np.abs(lo[:, 0]) + np.abs(b_lo))
        err_lo += ROUNDING * np.einsum("bin,bi->bn", np.abs(lo[:, 1:]), r)
        err_hi = ROUNDING * (np.abs(hi[:, 0]) + np.abs(b_hi))
        err_hi += ROUNDING * np.einsum("bin,bi->bn", np.abs(hi[:, 1:]), r)
        lo[:, 0] += b_lo - err_lo - 1e-300
        hi[:, 0] += b_hi + err_hi + 1e-300
    w_out, b_out = layers[-1]
    f_lo, f_hi = _affine_forms(lo, hi, w_out, b_out, r)
    return _concretize(f_lo, r, False)[:, 0], _concretize(f_hi, r, True)[:, 0], ranges


__all__ = ["linear_bounds", "tanh_relaxation"]
