"""A sound stability certificate over cells of the free workspace (issue 10, item 3).

:func:`certify` proves, cell by cell, the two conditions of a discrete-time Lyapunov function
for the *nominal* policy π(x) = −∇V/‖∇V‖ · speed(x) of a :class:`LyapunovPolicy`, integrated
with explicit Euler at the rollout step dt (the condition eq. 13 asks on the demonstrations,
here on every point of a cell):

    (P)  V(x) > 0,                                       for every x in the cell C;
    (D)  V(x + dt·π(x)) ≤ (1 − ε) V(x),                  for every x in the cell C.

Nothing is sampled: every bound is an interval computed in float64 with outward rounding.

* **Interval bound propagation** (:func:`interval_network`) pushes a box of u = (x − x_g)/s
  through φ's affine layers in centre/radius form and through tanh (monotone), and bounds the
  input gradient by the same pass run backwards. ‖u‖ and u/‖u‖ are bounded exactly over a box.
* **Second derivatives** (:func:`interval_network_hessian`): forward-mode propagation of
  intervals of h_k, ∂h_k/∂u and ∂²h_k/∂u² through the layers (tanh' = 1 − h², tanh'' =
  2h³ − 2h), in midpoint-radius arithmetic; the norm term adds (I − ûûᵀ)/‖u‖
  (:meth:`IntervalLyapunov.second_order`).
* **The cell bounds** (``bound="taylor"``, the default; :func:`_taylor_cells`). With c the
  centre of C, r its half widths, H_C ∋ ∇²V over C:
  ∇V(x) ∈ ∇V(c) ± |H_C|r (mean-value form), V(x) ∈ V(c) ± |∇V(c)|·r + ½[δᵀH_Cδ] (Taylor),
  both intersected with the IBP bounds. For the step x' = x + Δ(x), Δ = −dt σ(x) e(x),
  e = ∇V/‖∇V‖ and σ the effective speed, Taylor's theorem on the segment [x, x'] gives
  V(x') − V(x) = ∇V(x)·Δ(x) + ½ΔᵀH(ξ)Δ = −dt σ(x)‖∇V(x)‖ + ½ΔᵀH(ξ)Δ with ξ in the hull S of
  C and its segments, so

      V(x') − (1 − ε)V(x) ≤ −dt·σ_min·min_C ‖∇V‖ + ½·max_{H ∈ H_S, Δ ∈ Δ(C)} ΔᵀHΔ + ε·V_max(C).

  The first-order term pairs ∇V(x) with its own direction at the same x, so nothing is lost
  to the dependency between a gradient box and a direction box, and the only interval over the
  larger hull S is multiplied by (dt σ)². σ_min: the taper max_speed·min(1, ‖x − x_g‖/τ) and
  the per-axis limit scaling give σ ≥ min(max_speed·min(1, r_min/τ), min_i limit_i). The
  overestimation of these forms shrinks quadratically with the cell, that of plain IBP only
  linearly. ``bound="interval"`` keeps the first-order bound (:func:`_decrease_bound`:
  ∇V·Δ ≤ −dt σ min_{g ∈ G_j, e ∈ E} g·e on ``pieces`` pieces of the segment).
* A cell is *certified* when V_min(C) > 0 and the decrease bound is < 0. V is not
  differentiable at the goal, so a cell whose S holds the goal is never certified.

**Free cells.** The robot translates, so the signed distance sd(x) to each obstacle is
1-Lipschitz in x: a cell with centre c and half diagonal ρ_c is *free* (every point at least
d_safe from every obstacle) when sd(c) − ρ_c ≥ d_safe, *blocked* (no point is) when
sd(c) + ρ_c < d_safe; otherwise it is split, ``boundary_depth`` levels further than the other
cells (a *boundary* leaf at the end). The true free set F = {sd ≥ d_safe} therefore lies
between the free leaves and the free plus boundary leaves: ``certified_fraction`` (certified
/ free leaves, the "free cells") and ``certified_fraction_lower`` (certified / free plus
boundary leaves, a sound lower bound of the certified share of F) bracket it.

**Adaptive refinement.** The workspace is covered by a base grid; free cells that are neither
certified nor inside the goal ball, and boundary cells, are split into 2^d children, down to
``depth`` levels (``depth + boundary_depth`` for boundary cells) within ``max_cells`` and
``time_budget`` (when either is spent, the cells of that level stay leaves as they are). A free
cell whose centre violates (P) or (D) in a float64 point evaluation is *refuted* (the centre
is the counterexample; it is still split so that the refuted area is tight). A certified cell
whose reach box (below) leaves the limits or is not proven free is split as well, down to
``reach_depth`` (default ``depth``): its children inherit the proof, and their reach boxes
are tighter, which is what ρ depends on. A leaf inside the goal ball (radius
``goal_radius``, default the rollout tolerance), or an undecided leaf that meets it, is a
*goal* cell.

**Region of attraction.** Let ρ be the least lower bound of V over (a) every non-certified,
non-goal leaf that meets a certified cell's reach box C + [Δ_min, Δ_max], and (b) the parts of
those boxes that lie outside the workspace limits. Then R = {x in a certified cell : V(x) < ρ}
is forward invariant until it enters a goal cell: from x ∈ R, x' lies in the reach box with
V(x') ≤ (1 − ε)V(x) < ρ, so x' is inside the limits and not in any bad leaf, i.e. in a
certified or a goal cell. V falls by the factor (1 − ε) every step and is at least min V over
the certified cells > 0, so every Euler rollout of π from R reaches a goal cell in finitely
many steps, staying at least d_safe from every obstacle at every step (and between steps when
dt·max_speed ≤ d_safe). The stricter ``rho_sublevel`` (the least lower bound of V over *all*
bad leaves) gives {V < rho_sublevel} ∩ workspace ⊆ certified ∪ goal cells. "Meets" is
decided on a mask grid of the depth-``depth`` cells (coarser where that grid would exceed
:data:`MASK_CELLS`, in 3D) with every box rounded outwards.

**Assumptions.** The certificate is about the nominal policy (no modulation; in R it is not
needed), in exact arithmetic for the rollout itself (the rollout's float64 rounding is not
modelled), for a translating robot, and with the network weights as stored.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.errors import CertificateError
from lyapunov_policy.files import atomic_path
from lyapunov_policy.learning.lyapunov import LyapunovPolicy
from lyapunov_policy.policy import Policy
from lyapunov_policy.scene.scene import Scene
from lyapunov_policy.settings import build_settings, settings_dict

FloatArray = NDArray[np.float64]

#: Relative widening of every affine-layer interval (float64 rounding is ~1e-14 at width 128).
ROUNDING = 1e-12
#: Absolute widening of tanh and of 1 − h² (np.tanh is accurate to a few ulp of 1).
_TANH_PAD = 1e-15

#: Leaf statuses of a :class:`Certificate` (the codes are the indices).
STATUSES = ("certified", "refuted", "undecided", "goal", "boundary", "blocked")
CERTIFIED, REFUTED, UNDECIDED, GOAL, BOUNDARY, BLOCKED = range(6)
#: Most cells of the region-of-attraction mask (the level used drops below ``depth`` above it).
MASK_CELLS = 2**24
#: (V_lo, V_hi) of a cell without a certified parent: no information.
_NO_V = np.array([-np.inf, np.inf])
#: The cell bounds :func:`certify` can use (``CertifySettings.bound``).
BOUNDS = ("taylor", "interval")


@dataclass(frozen=True)
class CertifySettings:
    """Settings of :func:`certify` (keyword overrides, unknown keys raise)."""

    cell_size: float | None = None  # m, side of the base grid cells; None: scene.scale / 16
    depth: int = 6  # maximum number of 2^d splits of a base cell
    boundary_depth: int = 2  # further splits of cells that meet an obstacle's boundary
    reach_depth: int | None = None  # certified cells that may step out of F: split to it
    max_cells: int = 2_000_000  # budget of cells evaluated in all (the refinement stops there)
    time_budget: float | None = None  # s; no further split once spent (checked per level)
    dt: float | None = None  # s, the Euler step of the decrease; None: scene.evaluation.dt
    epsilon: float | None = None  # required relative decrease per step; None: the model's ε
    goal_radius: float | None = None  # m, excluded ball around the goal; None: the tolerance
    bound: str = "taylor"  # "taylor": second-order forms; "interval": first-order IBP only
    pieces: int = 4  # "interval" only: pieces of the Euler segment, each with a gradient box
    chunk: int = 512  # cells per batched interval pass (small: the arrays stay in cache)


def certify_settings(base: CertifySettings | None = None, **overrides: Any) -> CertifySettings:
    """Build and check :class:`CertifySettings`."""
    s = build_settings(CertifySettings, base, **overrides)
    checks = [
        (s.cell_size is None or s.cell_size > 0, f"cell_size must be > 0 m, got {s.cell_size}"),
        (0 <= s.depth <= 16, f"depth must be in [0, 16], got {s.depth}"),
        (0 <= s.boundary_depth <= 8, f"boundary_depth must be in [0, 8]: {s.boundary_depth}"),
        (s.reach_depth is None or s.reach_depth >= 0, "reach_depth must be >= 0 or None"),
        (s.max_cells >= 1, f"max_cells must be >= 1, got {s.max_cells}"),
        (s.time_budget is None or s.time_budget > 0, "time_budget must be > 0 s or None"),
        (s.dt is None or s.dt > 0, f"dt must be > 0 s, got {s.dt}"),
        (s.epsilon is None or 0 <= s.epsilon < 1, f"epsilon must be in [0, 1): {s.epsilon}"),
        (s.goal_radius is None or s.goal_radius >= 0, "goal_radius must be >= 0 m"),
        (s.chunk >= 1, f"chunk must be >= 1, got {s.chunk}"),
        (s.pieces >= 1, f"pieces must be >= 1, got {s.pieces}"),
        (s.bound in BOUNDS, f"bound must be one of {BOUNDS}, got {s.bound!r}"),
    ]
    for ok, msg in checks:
        if not ok:
            raise CertificateError(f"CertifySettings: {msg}")
    return s


# ---------------------------------------------------------------------------------------------
# Interval arithmetic through the network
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
    """Interval of a·s for a ∈ [a_lo, a_hi], s ∈ [s_lo, s_hi] with s_lo ≥ 0, widened."""
    p1, p2, p3, p4 = a_lo * s_lo, a_lo * s_hi, a_hi * s_lo, a_hi * s_hi
    lo = np.minimum(np.minimum(p1, p2), np.minimum(p3, p4))
    hi = np.maximum(np.maximum(p1, p2), np.maximum(p3, p4))
    return lo - ROUNDING * np.abs(lo), hi + ROUNDING * np.abs(hi)


def interval_network(
    layers: list[tuple[FloatArray, FloatArray]],
    u_lo: FloatArray,
    u_hi: FloatArray,
    gradient: bool = True,
) -> tuple[FloatArray, FloatArray, FloatArray | None, FloatArray | None]:
    """Sound bounds of φ (B,) and ∂φ/∂u (B, d) over boxes [u_lo, u_hi] (B, d).

    ``layers`` are [(W (in, out), b (out,))] float64 with tanh after every hidden layer and the
    last one linear (:meth:`LyapunovNet.layers`). Returns (φ_lo, φ_hi, ∂φ_lo, ∂φ_hi); the
    gradient bounds are None without ``gradient``. Every interval is widened outwards, so
    φ(u) ∈ [φ_lo, φ_hi] for every u in the box despite float64 rounding.
    """
    c = 0.5 * (u_lo + u_hi)
    r = np.maximum(u_hi - c, c - u_lo)
    hs: list[tuple[FloatArray, FloatArray]] = []
    for w, b in layers[:-1]:
        yc, yr = _affine(c, r, w, b)
        h_lo = np.clip(np.tanh(yc - yr) - _TANH_PAD, -1.0, 1.0)
        h_hi = np.clip(np.tanh(yc + yr) + _TANH_PAD, -1.0, 1.0)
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
    """Interval of tanh''(z) = 2t³ − 2t (t = tanh z) over t ∈ [t_lo, t_hi] ⊆ [−1, 1].

    The cubic's extrema are at the endpoints and at t = ±1/√3 where they lie inside."""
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


def _interval_matmul(lo: FloatArray, hi: FloatArray, w: FloatArray) -> tuple[Any, Any]:
    """Interval of a W for a ∈ [lo, hi] (..., n) and W (n, m): (..., m), widened."""
    c = 0.5 * (lo + hi)
    r = np.maximum(hi - c, c - lo)
    n = w.shape[0]
    yc, yr = _affine(c.reshape(-1, n), r.reshape(-1, n), w, np.zeros(w.shape[1]))
    shape = (*lo.shape[:-1], w.shape[1])
    return (yc - yr).reshape(shape), (yc + yr).reshape(shape)


def _pairs(d: int) -> list[tuple[int, int]]:
    """The index pairs (i, j), i ≤ j, of a symmetric d × d matrix, row by row."""
    return [(i, j) for i in range(d) for j in range(i, d)]


def _mr_affine(c: FloatArray, r: FloatArray, w: FloatArray, aw: FloatArray, colsum: FloatArray):
    """Midpoint-radius image of [c ± r] (..., n) under x ↦ x W (W (n, m), |W| = aw): (c W,
    r |W| + rounding). The float error of the products and sums is below n·2⁻⁵³ of
    |c||W| ≤ max|c|·Σ_k|W_k·|, covered by ROUNDING relative."""
    n = w.shape[0]
    shape = (*c.shape[:-1], w.shape[1])
    c2 = c.reshape(-1, n)
    r2 = r.reshape(-1, n)
    yc = c2 @ w
    yr = r2 @ aw
    yr += ROUNDING * (np.abs(c2).max(axis=1, keepdims=True) * colsum + yr) + 1e-300
    return yc.reshape(shape), yr.reshape(shape)


def interval_network_hessian(
    layers: list[tuple[FloatArray, FloatArray]], u_lo: FloatArray, u_hi: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Sound bounds of φ (B,), ∂φ/∂u (B, d) and ∂²φ/∂u² (B, d, d) over boxes [u_lo, u_hi].

    Forward-mode propagation in midpoint-radius interval arithmetic: with z_k = h_{k−1} W_k +
    b_k and h_k = tanh(z_k), ∂h_k/∂u_i = (1 − h_k²) ∂z_k/∂u_i and ∂²h_k/∂u_i∂u_j =
    (1 − h_k²) ∂²z_k/∂u_i∂u_j + tanh''(z_k) (∂z_k/∂u_i)(∂z_k/∂u_j), tanh'' = 2h³ − 2h. The
    intervals of 1 − h² and tanh'' come from the IBP interval of h (monotone tanh, the
    cubic's extrema at ±1/√3); products use [a ± α][b ± β] ⊆ [ab ± (|a|β + α|b| + αβ)]; the
    first layer's derivatives are exact (∂z_1/∂u = W_1, ∂²z_1/∂u² = 0). Float rounding is
    covered by widening every radius by ROUNDING·(|c| + r) once per layer (a few operations
    per entry, each off by at most 2⁻⁵³ relative) and the affine maps as in
    :func:`_mr_affine`. Returns (φ_lo, φ_hi, ∂φ_lo, ∂φ_hi, ∂²φ_lo, ∂²φ_hi).
    """
    n_box, d = u_lo.shape
    pairs = _pairs(d)
    pi = np.array([i for i, _ in pairs])
    pj = np.array([j for _, j in pairs])
    hc = 0.5 * (u_lo + u_hi)
    hr = np.maximum(u_hi - hc, hc - u_lo)
    jc = jr = tc = tr = np.zeros(0)
    for k, (w, b) in enumerate(layers[:-1]):
        aw = np.abs(w)
        colsum = aw.sum(axis=0)
        zc, zr = _mr_affine(hc, hr, w, aw, colsum)
        zc += b
        zr += ROUNDING * np.abs(b)
        t_lo = np.tanh(zc - zr) - _TANH_PAD
        t_hi = np.tanh(zc + zr) + _TANH_PAD
        np.clip(t_lo, -1.0, 1.0, out=t_lo)
        np.clip(t_hi, -1.0, 1.0, out=t_hi)
        sq_lo, sq_hi = _square(t_lo, t_hi)
        s_lo = np.clip(1.0 - sq_hi - _TANH_PAD, 0.0, 1.0)  # tanh'(z) = 1 − h² ≥ 0
        s_hi = np.clip(1.0 - sq_lo + _TANH_PAD, 0.0, 1.0)
        sc = (0.5 * (s_lo + s_hi))[:, None, :]
        sr = (0.5 * (s_hi - s_lo))[:, None, :] * (1 + ROUNDING) + 1e-300
        q_lo, q_hi = _tanh_second(t_lo, t_hi)
        qc = (0.5 * (q_lo + q_hi))[:, None, :]
        qr = (0.5 * (q_hi - q_lo))[:, None, :] * (1 + ROUNDING) + 1e-300
        if k == 0:
            # ∂z_1/∂u_i = W_1[i] exactly; ∂²z_1 = 0: ∂²h = tanh'' W_i W_j.
            jzc = w[None]  # (1, d, n)
            new_jc = sc * jzc
            new_jr = sr * aw[None]
            m = (w[pi] * w[pj])[None]  # (1, p, n)
            new_tc = qc * m
            new_tr = qr * np.abs(m)
        else:
            jzc, jzr = _mr_affine(jc, jr, w, aw, colsum)  # (B, d, n)
            tzc, tzr = _mr_affine(tc, tr, w, aw, colsum)  # (B, p, n)
            new_jc = sc * jzc
            new_jr = sc * jzr + sr * (np.abs(jzc) + jzr)
            ac, bc = jzc[:, pi], jzc[:, pj]
            ar, br = jzr[:, pi], jzr[:, pj]
            mc = ac * bc
            mr = np.abs(ac) * br + ar * (np.abs(bc) + br)
            new_tc = sc * tzc + qc * mc
            new_tr = sc * tzr + sr * (np.abs(tzc) + tzr) + np.abs(qc) * mr + qr * (np.abs(mc) + mr)
        jc, tc = new_jc, new_tc
        jr = new_jr + ROUNDING * (np.abs(new_jc) + new_jr)
        tr = new_tr + ROUNDING * (np.abs(new_tc) + new_tr)
        jc = np.broadcast_to(jc, (n_box, d, w.shape[1]))
        jr = np.broadcast_to(jr, (n_box, d, w.shape[1]))
        tc = np.broadcast_to(tc, (n_box, len(pairs), w.shape[1]))
        tr = np.broadcast_to(tr, (n_box, len(pairs), w.shape[1]))
        hc = 0.5 * (t_lo + t_hi)
        hr = np.maximum(t_hi - hc, hc - t_lo)
    w_out, b_out = layers[-1]
    aw = np.abs(w_out)
    colsum = aw.sum(axis=0)
    yc, yr = _mr_affine(hc, hr, w_out, aw, colsum)
    yc += b_out
    yr += ROUNDING * np.abs(b_out)
    gc, gr = _mr_affine(jc, jr, w_out, aw, colsum)  # (B, d, 1)
    hess_c, hess_r = _mr_affine(tc, tr, w_out, aw, colsum)  # (B, p, 1)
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


def _norm_bounds(lo: FloatArray, hi: FloatArray) -> tuple[FloatArray, FloatArray]:
    """min and max of ‖u‖ (B,) over boxes [lo, hi] (B, d), rounded outwards."""
    near = np.clip(0.0, lo, hi)
    far = np.maximum(np.abs(lo), np.abs(hi))
    n_lo = np.sqrt(np.einsum("ij,ij->i", near, near)) * (1 - 1e-15)
    n_hi = np.sqrt(np.einsum("ij,ij->i", far, far)) * (1 + 1e-15)
    return n_lo, n_hi


def _unit_bounds(lo: FloatArray, hi: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Bounds of u/‖u‖ (B, d) over boxes (B, d) that do not contain 0.

    u_i/√(u_i² + q) with q = Σ_{j≠i} u_j² is increasing in u_i, and in q decreasing where
    u_i > 0 and increasing where u_i < 0, so each bound sits at a corner of (u_i, q).
    """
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
    """Sound interval bounds of V and ∇V of a :class:`LyapunovNet` over boxes in x (m)."""

    def __init__(self, policy: LyapunovPolicy, chunk: int = 512) -> None:
        self.layers = policy.net.layers()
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

    def bounds(self, x_lo: FloatArray, x_hi: FloatArray, gradient: bool = True) -> ValueBounds:
        """IBP bounds of V and ∇V over the boxes [x_lo, x_hi] (B, d) m.

        Where a box contains the goal the gradient bounds are NaN (V is not differentiable
        there); V's bounds still hold (‖u‖ is bounded directly).
        """
        n, d = x_lo.shape
        v_lo, v_hi = np.empty(n), np.empty(n)
        g_lo, g_hi = np.full((n, d), np.nan), np.full((n, d), np.nan)
        for i in range(0, n, self.chunk):
            j = min(i + self.chunk, n)
            u_lo, u_hi = self._u_box(x_lo[i:j], x_hi[i:j])
            p_lo, p_hi, d_lo, d_hi = interval_network(self.layers, u_lo, u_hi, gradient)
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

        φ's derivatives from :func:`interval_network_hessian`; the norm term ‖u‖ has gradient
        û = u/‖u‖ and Hessian (I − ûûᵀ)/‖u‖, bounded with :func:`_unit_bounds` and
        1/‖u‖ ∈ [1/‖u‖_max, 1/‖u‖_min]; x-derivatives are u-derivatives over s and s². Where a
        box holds the goal the derivative bounds are NaN.
        """
        n, d = x_lo.shape
        v_lo, v_hi = np.empty(n), np.empty(n)
        g_lo, g_hi = np.full((n, d), np.nan), np.full((n, d), np.nan)
        h_lo, h_hi = np.full((n, d, d), np.nan), np.full((n, d, d), np.nan)
        eye = np.eye(d, dtype=bool)
        for i in range(0, n, self.chunk):
            j = min(i + self.chunk, n)
            u_lo, u_hi = self._u_box(x_lo[i:j], x_hi[i:j])
            p_lo, p_hi, d_lo, d_hi, t_lo, t_hi = interval_network_hessian(self.layers, u_lo, u_hi)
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
        centre = self.bounds(c, c, gradient=False)
        gmax = np.maximum(np.abs(b.g_lo), np.abs(b.g_hi))  # NaN where the box holds the goal
        spread = np.einsum("ij,ij->i", gmax, r) * (1 + 1e-12)
        ok = np.isfinite(spread)
        lo = np.where(ok, np.maximum(b.v_lo, centre.v_lo - spread), b.v_lo)
        hi = np.where(ok, np.minimum(b.v_hi, centre.v_hi + spread), b.v_hi)
        return ValueBounds(lo, hi, b.g_lo, b.g_hi)


# ---------------------------------------------------------------------------------------------
# The certificate
# ---------------------------------------------------------------------------------------------


@dataclass(eq=False)
class Certificate:
    """Result of :func:`certify`: the leaf cells with their status and V bounds.

    ``lower``/``upper`` (N, d) m are the leaf boxes, ``status`` (N,) codes into
    :data:`STATUSES`, ``value_lower``/``value_upper`` (N,) sound bounds of V on each leaf.
    ``counterexamples`` (R, d) are the refuted leaves' centres, ``counterexample_kinds`` (R,)
    "nonpositive" or "no_decrease". ``rho``: the certified level of the region of attraction
    {x in a certified cell : V(x) < rho} (module docstring); ``rho_sublevel``: the level with
    {V < rho_sublevel} ∩ workspace ⊆ certified ∪ goal cells.
    """

    lower: FloatArray
    upper: FloatArray
    status: NDArray[np.int64]
    value_lower: FloatArray
    value_upper: FloatArray
    counterexamples: FloatArray
    counterexample_kinds: NDArray[np.str_]
    rho: float
    rho_sublevel: float
    goal: FloatArray
    scene_name: str
    settings: dict[str, Any]
    elapsed: float  # s
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def areas(self) -> FloatArray:
        """(N,) leaf volumes (m² in 2D)."""
        return np.asarray(np.prod(self.upper - self.lower, axis=1))

    def counts(self) -> dict[str, int]:
        """Number of leaves per status."""
        return {name: int(np.sum(self.status == k)) for k, name in enumerate(STATUSES)}

    def area_by_status(self) -> dict[str, float]:
        a = self.areas
        return {name: float(a[self.status == k].sum()) for k, name in enumerate(STATUSES)}

    @property
    def free_area(self) -> float:
        """Volume of the cells proven free (certified, refuted, undecided, goal)."""
        a = self.area_by_status()
        return a["certified"] + a["refuted"] + a["undecided"] + a["goal"]

    @property
    def certified_fraction(self) -> float:
        """Certified volume / volume proven free (the goal cells count as not certified)."""
        free = self.free_area
        return self.area_by_status()["certified"] / free if free > 0 else 0.0

    @property
    def certified_fraction_lower(self) -> float:
        """Certified volume / volume not proven blocked: a sound lower bound of the certified
        share of the true free set {sd ≥ d_safe} (boundary leaves count as free)."""
        a = self.area_by_status()
        total = self.free_area + a["boundary"]
        return a["certified"] / total if total > 0 else 0.0

    @property
    def region_of_attraction_area(self) -> float:
        """Volume of the certified leaves whose upper bound of V is below ``rho`` (a lower
        bound of the volume of the certified region of attraction)."""
        inside = (self.status == CERTIFIED) & (self.value_upper < self.rho)
        return float(self.areas[inside].sum())

    def summary(self) -> dict[str, Any]:
        """JSON-friendly counts, areas, fractions, ρ and timing."""
        free = self.free_area
        return {
            "scene": self.scene_name,
            "counts": self.counts(),
            "areas": self.area_by_status(),
            "free_area": free,
            "certified_fraction": self.certified_fraction,
            "certified_fraction_lower": self.certified_fraction_lower,
            "rho": self.rho,
            "rho_sublevel": self.rho_sublevel,
            "region_of_attraction_area": self.region_of_attraction_area,
            "region_of_attraction_fraction": (
                self.region_of_attraction_area / free if free > 0 else 0.0
            ),
            "counterexamples": len(self.counterexamples),
            "elapsed": self.elapsed,
            "settings": self.settings,
            "info": self.info,
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the summary, the leaves and the counterexamples as JSON, atomically."""
        data = self.summary()
        data["leaves"] = {
            "lower": self.lower.tolist(),
            "upper": self.upper.tolist(),
            "status": [STATUSES[k] for k in self.status],
            "value_lower": self.value_lower.tolist(),
            "value_upper": self.value_upper.tolist(),
        }
        data["counterexample_points"] = [
            {"kind": str(k), "location": p.tolist()}
            for k, p in zip(self.counterexample_kinds, self.counterexamples, strict=True)
        ]
        text = json.dumps(data, allow_nan=True)
        with atomic_path(path, suffix=".json") as tmp:
            tmp.write_text(text, encoding="utf-8")
        return Path(path)


def _nominal(policy: Policy) -> LyapunovPolicy:
    inner = policy.nominal
    if not isinstance(inner, LyapunovPolicy):
        raise CertificateError(
            f"certify needs a Lyapunov network policy (kind 'lyapunov'), got {policy.kind!r}"
        )
    return inner


def _speed_bounds(
    policy: LyapunovPolicy, x_lo: FloatArray, x_hi: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Least and largest speed ‖π(x)‖ (B,) m/s over boxes (B, d) where ∇V ≠ 0."""
    sp = policy.speed
    r_lo, r_hi = _norm_bounds(x_lo - policy.goal, x_hi - policy.goal)
    tau = max(sp.taper_radius, 1e-12)
    s_lo = sp.max_speed * np.minimum(1.0, r_lo / tau)
    s_hi = sp.max_speed * np.minimum(1.0, r_hi / tau)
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
    """Bounds over boxes [x_lo, x_hi] (B, d) of the step Δ = dt·π(x) and of e = ∇V/‖∇V‖.

    π_i = −σ e_i with e bounded componentwise from the gradient bounds [g_lo, g_hi] (B, d)
    over the box (:func:`_unit_bounds`) and σ ∈ [σ_min, σ_max]. Where the gradient bounds
    contain 0 (or are NaN at the goal), e ∈ [−1, 1]^d and Δ ∈ dt·σ_max·[−1, 1]^d.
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
    """Upper bound (B,) of V(x + dt π(x)) − (1 − ε)V(x) over boxes [x_lo, x_hi] (B, d).

    V(x + Δ) − V(x) = ∫₀¹ ∇V(x + tΔ)·Δ dt with Δ = −dt σ(x) e(x). The segment is cut into
    ``pieces`` pieces [t_j, t_{j+1}]; on piece j, x + tΔ lies in the box C + [t_j, t_{j+1}]·Δ
    where ∇V ∈ G_j (IBP), so ∇V(x + tΔ)·Δ = −dt σ (g·e) ≤ −dt σ_min D_j (D_j ≥ 0) or
    −dt σ_max D_j (D_j < 0), with D_j the least g·e over g ∈ G_j, e ∈ E_C. +inf where a piece
    box holds the goal (V is not differentiable there).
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

    ∇V(x) ∈ [∇V(c) ± |H_C|_max r] ∩ IBP(∇V, C) componentwise (mean-value theorem, H_C ∋ ∇²V
    over the cell, c the centre, r the half widths); V(x) ∈ V(c) ± Σ|∇V(c)|r + ½[min, max]
    δᵀH_Cδ (Taylor with the Lagrange remainder), intersected with the IBP bound and the
    mean-value bound V(c) ± Σ max|∇V| r. Returns (ok, V_lo, V_hi, ∇V_lo, ∇V_hi); where the
    cell holds the goal (``ok`` False) only the IBP bound of V holds and ∇V is NaN.
    """
    c = 0.5 * (x_lo + x_hi)
    r = np.maximum(x_hi - c, c - x_lo)
    cell = ivl.second_order(x_lo, x_hi)
    pt = ivl.bounds(c, c, gradient=True)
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

    With c the centre, r the half widths, H_C ∋ ∇²V over the cell and H_S ∋ ∇²V over the
    hull S of the cell and its Euler segments (both :meth:`IntervalLyapunov.second_order`):

    * ∇V(x) ∈ [∇V(c) ± |H_C|_max r] ∩ IBP(∇V, C) (the mean-value form, componentwise);
    * V(x) ∈ V(c) ± Σ|∇V(c)|r + ½[min, max] δᵀH_Cδ, intersected with the IBP and the
      mean-value bounds of V;
    * along x' = x + Δ(x), Δ = −dt σ(x) ∇V(x)/‖∇V(x)‖ (σ the effective speed, velocity limit
      included), Taylor's theorem with the Lagrange remainder on the segment gives
      V(x') = V(x) − dt σ(x) ‖∇V(x)‖ + ½ ΔᵀH(ξ)Δ, ξ ∈ S, hence

          V(x') − (1 − ε)V(x) ≤ −dt σ_min min_C ‖∇V‖ + ½ max_{H ∈ H_S, Δ} ΔᵀHΔ + ε V_max.

    The first-order term is exact in the direction (∇V(x)·Δ(x) = −dt σ ‖∇V(x)‖ at the same
    x), so no dependency between the gradient box and the direction box is lost, and the
    only interval over the (larger) segment hull is multiplied by (dt σ)². +inf where S holds
    the goal or (P) fails.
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


def _point_check(
    policy: LyapunovPolicy, x: FloatArray, dt: float, eps: float
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """(V(x) ≤ 0, V(x + dt π(x)) > (1 − ε) V(x)) (B,) each, float64 point evaluations."""
    v = policy.batch_value(x)
    v1 = policy.batch_value(x + dt * policy.batch_velocity(x))
    return v <= 0, v1 > (1.0 - eps) * v


def certify(
    policy: Policy,
    scene: Scene,
    settings: CertifySettings | None = None,
    progress: bool = False,
    **overrides: Any,
) -> Certificate:
    """Prove (P) V > 0 and (D) V(x + dt π(x)) ≤ (1 − ε)V(x) on cells of ``scene``'s free space.

    ``policy`` is a :class:`LyapunovPolicy` (a :class:`ModulatedPolicy` is certified through
    its nominal policy). See the module docstring for the soundness argument, the statuses and
    the certified region of attraction. ``settings``/``overrides``: :class:`CertifySettings`.
    Raises :class:`CertificateError` for a policy without a network or a base grid that is too
    fine for the region-of-attraction mask.
    """
    t0 = time.perf_counter()
    nominal = _nominal(policy)
    if nominal.dimension != scene.dimension:
        raise CertificateError(
            f"the policy is {nominal.dimension}D but scene {scene.name!r} is {scene.dimension}D"
        )
    s = certify_settings(settings, **overrides)
    dt = float(scene.evaluation.dt if s.dt is None else s.dt)
    eps = float(nominal.settings.epsilon if s.epsilon is None else s.epsilon)
    goal_radius = float(scene.evaluation.tolerance if s.goal_radius is None else s.goal_radius)
    d = scene.dimension
    extent = scene.upper - scene.lower
    base_size = scene.scale / 16.0 if s.cell_size is None else float(s.cell_size)
    n_base = np.maximum(1, np.ceil(extent / base_size - 1e-9)).astype(np.int64)  # (d,)
    levels = s.depth + s.boundary_depth  # boundary cells split further than the others
    unit = extent / (n_base * 2**levels)  # (d,) m, the side of a finest (boundary) cell
    # The region-of-attraction mask: the cells of level ``depth``, or of the deepest level
    # that keeps it within MASK_CELLS (3D); a coarser mask can only lower ρ.
    mask_level = s.depth
    while mask_level > 0 and int(np.prod(n_base * 2**mask_level)) > MASK_CELLS:
        mask_level -= 1
    mask_shape = n_base * 2**mask_level
    if int(np.prod(mask_shape)) > MASK_CELLS:
        raise CertificateError(
            f"the base grid {n_base.tolist()} is too fine for the region-of-attraction mask "
            f"({MASK_CELLS} cells); raise cell_size"
        )
    ivl = IntervalLyapunov(nominal, s.chunk)
    dsafe = scene.safety_distance
    sd_pad = 1e-9 * scene.scale

    # Cells as integer corners on the finest grid and a level (size 2^(levels − level) units).
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in n_base], indexing="ij"), -1).reshape(-1, d)
    idx = idx * 2**levels
    keys = ("idx", "size", "status", "vlo", "vhi", "rlo", "rhi")
    leaves: dict[str, list[Any]] = {k: [] for k in keys}
    cex_pts: list[FloatArray] = []
    cex_kind: list[NDArray[np.str_]] = []
    evaluated = 0
    stopped_early = out_of_time = False
    from tqdm import tqdm

    reach_depth = s.depth if s.reach_depth is None else min(s.reach_depth, s.depth)
    inherit = np.zeros(len(idx), dtype=bool)  # the parent was certified
    inherit_v = np.tile(_NO_V, (len(idx), 1))  # (N, 2): the parent's V bounds
    bar = tqdm(total=levels + 1, desc="certify", unit="level", disable=None if progress else True)
    for level in range(levels + 1):
        if idx.size == 0:
            break
        size = 2 ** (levels - level)
        x_lo = scene.lower + idx * unit
        x_hi = x_lo + size * unit
        n = len(idx)
        evaluated += n
        centre = 0.5 * (x_lo + x_hi)
        half_diag = 0.5 * float(np.linalg.norm(size * unit))
        sd = scene.min_distance(centre) if scene.obstacles else np.full(n, np.inf)
        free = sd - half_diag - sd_pad >= dsafe
        blocked = sd + half_diag + sd_pad < dsafe
        near, far = _norm_bounds(x_lo - scene.goal, x_hi - scene.goal)
        in_goal = free & (far <= goal_radius)
        # A child of a certified cell is certified (the proof covered it) and free.
        free |= inherit
        in_goal &= ~inherit
        status = np.full(n, UNDECIDED)
        status[blocked] = BLOCKED
        status[~free & ~blocked] = BOUNDARY
        status[in_goal] = GOAL
        v_lo, v_hi = np.full(n, np.nan), np.full(n, np.nan)
        reach_lo, reach_hi = x_lo.copy(), x_hi.copy()
        ev = np.flatnonzero(free & ~in_goal)  # the cells whose conditions are decided here
        if len(ev):
            cb = _cell_bounds(s.bound, ivl, nominal, x_lo[ev], x_hi[ev], dt, eps, s.pieces)
            v_lo[ev] = np.maximum(cb.v_lo, inherit_v[ev, 0])
            v_hi[ev] = np.minimum(cb.v_hi, inherit_v[ev, 1])
            reach_lo[ev] += cb.step_lo
            reach_hi[ev] += cb.step_hi
            status[ev[(cb.v_lo > 0) & (cb.decrease < 0)]] = CERTIFIED
        status[inherit] = CERTIFIED
        open_ = np.flatnonzero(status == UNDECIDED)
        check = open_[np.linalg.norm(centre[open_] - scene.goal, axis=1) > goal_radius]
        nonpos, nodec = _point_check(nominal, centre[check], dt, eps)
        status[check[nonpos | nodec]] = REFUTED
        decided = (status == UNDECIDED) | (status == REFUTED)
        split = (decided & (level < s.depth)) | ((status == BOUNDARY) & (level < levels))
        if level < reach_depth:
            # Certified cells whose reach box leaves the limits or is not proven free are split
            # too: smaller cells have tighter reach boxes, and ρ depends on what they meet.
            cert = np.flatnonzero(status == CERTIFIED)
            r_lo, r_hi = reach_lo[cert], reach_hi[cert]
            exits = np.any(r_lo < scene.lower, axis=1) | np.any(r_hi > scene.upper, axis=1)
            if scene.obstacles:
                r_hd = 0.5 * np.linalg.norm(r_hi - r_lo, axis=1)
                exits |= scene.min_distance(0.5 * (r_lo + r_hi)) - r_hd - sd_pad < dsafe
            split[cert[exits]] = True
        if split.any() and evaluated + int(split.sum()) * 2**d > s.max_cells:
            split[:] = False
            stopped_early = True
        if split.any() and s.time_budget is not None and time.perf_counter() - t0 > s.time_budget:
            split[:] = False
            out_of_time = True
        keep = ~split
        status[keep & (status == UNDECIDED) & (near <= goal_radius)] = GOAL
        bare = np.flatnonzero(keep & np.isnan(v_lo))  # leaves without V bounds yet
        if len(bare):
            _, v_lo[bare], v_hi[bare], _, _ = _taylor_value(ivl, x_lo[bare], x_hi[bare])
        ref_leaf = keep & (status == REFUTED)
        if ref_leaf.any():
            pos = np.flatnonzero(ref_leaf)
            kinds = np.where(nonpos[np.searchsorted(check, pos)], "nonpositive", "no_decrease")
            cex_pts.append(centre[pos])
            cex_kind.append(np.asarray(kinds, dtype=np.str_))
        leaves["idx"].append(idx[keep])
        leaves["size"].append(np.full(int(keep.sum()), size))
        leaves["status"].append(status[keep])
        leaves["vlo"].append(v_lo[keep])
        leaves["vhi"].append(v_hi[keep])
        leaves["rlo"].append(reach_lo[keep])
        leaves["rhi"].append(reach_hi[keep])
        bar.update(1)
        if not split.any():
            break
        half = size // 2
        offsets = np.array(list(itertools.product((0, half), repeat=d)))  # (2^d, d)
        idx = (idx[split][:, None, :] + offsets[None]).reshape(-1, d)
        inherit = np.repeat(status[split] == CERTIFIED, 2**d)
        inherit_v = np.repeat(
            np.where(inherit[:: 2**d, None], np.stack([v_lo[split], v_hi[split]], 1), _NO_V),
            2**d,
            axis=0,
        )
    bar.close()

    l_idx = np.concatenate(leaves["idx"])
    l_size = np.concatenate(leaves["size"])
    status = np.concatenate(leaves["status"]).astype(np.int64)
    v_lo = np.concatenate(leaves["vlo"])
    v_hi = np.concatenate(leaves["vhi"])
    reach = (np.concatenate(leaves["rlo"]), np.concatenate(leaves["rhi"]))
    lower = scene.lower + l_idx * unit
    upper = lower + l_size[:, None] * unit
    factor = 2 ** (levels - mask_level)  # finest units per mask cell
    m_lo = l_idx // factor
    m_hi = -(-(l_idx + l_size[:, None]) // factor)  # rounded outwards
    rho, rho_sub = _levels(ivl, scene, m_lo, m_hi, status, v_lo, reach, mask_shape)
    return Certificate(
        lower=lower,
        upper=upper,
        status=status,
        value_lower=v_lo,
        value_upper=v_hi,
        counterexamples=np.concatenate(cex_pts) if cex_pts else np.zeros((0, d)),
        counterexample_kinds=(np.concatenate(cex_kind) if cex_kind else np.zeros(0, dtype=np.str_)),
        rho=rho,
        rho_sublevel=rho_sub,
        goal=np.asarray(scene.goal, dtype=np.float64).copy(),
        scene_name=scene.name,
        settings=settings_dict(s) | {"dt": dt, "epsilon": eps, "goal_radius": goal_radius},
        elapsed=time.perf_counter() - t0,
        info={
            "condition": "discrete decrease V(x + dt·π(x)) <= (1 − ε)V(x) of the nominal policy",
            "bound": s.bound,
            "cells_evaluated": evaluated,
            "stopped_at_max_cells": stopped_early,
            "stopped_at_time_budget": out_of_time,
            "finest_cell": (unit * 2**s.boundary_depth).tolist(),
            "finest_boundary_cell": unit.tolist(),
            "base_grid": n_base.tolist(),
            "mask_grid": mask_shape.tolist(),
            "goal_reach_radius": _goal_reach(lower, upper, status, scene.goal),
        },
    )


def _cell_bounds(
    bound: str,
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


def _goal_reach(lower: FloatArray, upper: FloatArray, status: Any, goal: FloatArray) -> float:
    """Largest distance from the goal of a point of a goal cell (m), 0 without goal cells."""
    g = status == GOAL
    if not g.any():
        return 0.0
    _, far = _norm_bounds(lower[g] - goal, upper[g] - goal)
    return float(far.max())


def _levels(
    ivl: IntervalLyapunov,
    scene: Scene,
    m_lo: NDArray[np.int64],
    m_hi: NDArray[np.int64],
    status: NDArray[np.int64],
    v_lo: FloatArray,
    reach: tuple[FloatArray, FloatArray],
    mask_shape: NDArray[np.int64],
) -> tuple[float, float]:
    """(ρ, ρ_sublevel) of the module docstring on a mask grid of ``mask_shape`` cells.

    ``m_lo``/``m_hi`` (N, d): every leaf as the integer range [m_lo, m_hi) of mask cells that
    covers it; ``reach`` (N, d) ×2: per leaf, a box that holds every successor x + dt·π(x) of
    the leaf. Both are rounded outwards to whole mask cells, so "a bad leaf meets a reach box"
    is never missed (it may be reported for boxes that only come close: ρ is then lower).
    """
    cert = status == CERTIFIED
    bad = (status != CERTIFIED) & (status != GOAL)
    rho_sub = float(v_lo[bad].min()) if bad.any() else math.inf
    if not cert.any():
        return 0.0, 0.0
    d = m_lo.shape[1]
    unit = (scene.upper - scene.lower) / mask_shape
    r_lo, r_hi = reach[0][cert], reach[1][cert]
    # Cover of the certified cells' reach boxes on the mask grid (outwards to whole cells).
    lo = np.clip(np.floor((r_lo - scene.lower) / unit).astype(np.int64), 0, mask_shape)
    hi = np.clip(np.ceil((r_hi - scene.lower) / unit).astype(np.int64), 0, mask_shape)
    diff = np.zeros(tuple(int(f) + 1 for f in mask_shape), dtype=np.int32)
    for corner in itertools.product((0, 1), repeat=d):
        sign = (-1) ** sum(corner)
        at = tuple(np.where(np.array(corner)[:, None] == 1, hi.T, lo.T))
        np.add.at(diff, at, sign)
    cover = diff
    for ax in range(d):
        cover = np.cumsum(cover, axis=ax)
    cover = (cover[tuple(slice(0, int(f)) for f in mask_shape)] > 0).astype(np.int64)
    # Integral image: does a bad leaf meet the cover?
    integral = np.zeros(tuple(int(f) + 1 for f in mask_shape), dtype=np.int64)
    integral[tuple(slice(1, None) for _ in range(d))] = cover
    for ax in range(d):
        integral = np.cumsum(integral, axis=ax)
    b_lo = m_lo[bad]
    b_hi = m_hi[bad]
    total = np.zeros(len(b_lo), dtype=np.int64)
    for corner in itertools.product((0, 1), repeat=d):
        sign = (-1) ** (d - sum(corner))
        at = tuple(np.where(np.array(corner)[:, None] == 1, b_hi.T, b_lo.T))
        total += sign * integral[at]
    near_bad = total > 0
    rho = float(v_lo[bad][near_bad].min()) if near_bad.any() else math.inf
    # Reach boxes that leave the workspace: V must be at least ρ on the part outside.
    slabs_lo, slabs_hi = [], []
    for ax in range(d):
        out = r_lo[:, ax] < scene.lower[ax]
        if out.any():
            a, b = r_lo[out].copy(), r_hi[out].copy()
            b[:, ax] = scene.lower[ax]
            slabs_lo.append(a)
            slabs_hi.append(b)
        out = r_hi[:, ax] > scene.upper[ax]
        if out.any():
            a, b = r_lo[out].copy(), r_hi[out].copy()
            a[:, ax] = scene.upper[ax]
            slabs_lo.append(a)
            slabs_hi.append(b)
    if slabs_lo:
        s_lo = ivl.value_bounds(np.concatenate(slabs_lo), np.concatenate(slabs_hi)).v_lo
        rho = min(rho, float(s_lo.min()))
    rho_sub = min(rho_sub, rho)
    return max(rho, 0.0), max(rho_sub, 0.0)


__all__ = [
    "BOUNDS",
    "STATUSES",
    "Certificate",
    "CertificateError",
    "CertifySettings",
    "IntervalLyapunov",
    "SecondOrderBounds",
    "certify",
    "certify_settings",
    "interval_network",
    "interval_network_hessian",
]
