"""A sound stability certificate over cells of the free workspace (issue 10, item 3).

:func:`certify` proves, cell by cell, the two conditions of a discrete-time Lyapunov function
for the *nominal* policy π(x) = −∇V/‖∇V‖ · speed(x) of a :class:`LyapunovPolicy`, integrated
with explicit Euler at the rollout step dt (the condition eq. 13 asks on the demonstrations,
here on every point of a cell):

    (P)  V(x) > 0,                                       for every x in the cell C;
    (D)  V(x + dt·π(x)) ≤ (1 − ε) V(x),                  for every x in the cell C.

Nothing is sampled: every bound is an interval computed in float64 with outward rounding.

* **Interval bound propagation** (:func:`interval_network`) pushes a box of u = (x − x_g)/s
  through φ's affine layers in centre/radius form (c' = Wc + b, r' = |W| r, widened by a
  relative 1e-12 of |W||c| + |b| + |W| r for float rounding) and through tanh (monotone:
  [tanh(lo), tanh(hi)], widened by 1e-15). The input gradient ∂φ/∂u = W₁ diag(1 − h₁²) … W_L
  diag(1 − h_L²) w_out is bounded by the same pass run backwards, with interval products of
  the gradient intervals and the intervals of 1 − h² ∈ [0, 1]. ‖u‖ and u/‖u‖ are bounded
  exactly over a box (u/‖u‖ componentwise by monotonicity in u_i and in Σ_{j≠i} u_j²).
* **V over a cell** is the tighter of the IBP interval and the mean-value form
  V(c) ± Σ_i max|∂V/∂x_i|·r_i (r the half widths), with V(c) itself an IBP interval.
* **The step** is bounded by the mean-value theorem on the segment [x, x'] ⊂ B, the cell
  grown by e = dt·max speed on the cell: with G the interval of ∇V over B,
  V(x') − V(x) = ∇V(ξ)·h, h = −dt σ(x) ∇V(x)/‖∇V(x)‖, and both ∇V(ξ) and ∇V(x) lie in G, so

      V(x') − (1 − ε)V(x) ≤ −dt·σ_min·D_min/N_max + ε·V_max(C),

  with D_min = min_{a,b ∈ G} a·b (> 0 needed), N_max = max_{a ∈ G} ‖a‖, σ_min the least
  speed on C (the taper max_speed·min(1, ‖x − x_g‖/τ) and the per-axis limit scaling give
  σ ≥ min(max_speed·min(1, r_min/τ), min_i limit_i)), V_max the upper bound of V on C. A
  cell is *certified* when V_min(C) > 0 and this bound is < 0. V is not differentiable at the
  goal, so a cell whose B holds the goal is never certified by this argument.

**Free cells.** The robot translates, so the signed distance sd(x) to each obstacle is
1-Lipschitz in x: a cell with centre c and half diagonal ρ_c is *free* (every point at least
d_safe from every obstacle) when sd(c) − ρ_c ≥ d_safe, *blocked* (no point is) when
sd(c) + ρ_c < d_safe; otherwise it is split (a *boundary* cell at the depth limit).

**Adaptive refinement.** The workspace is covered by a base grid; free cells that are neither
certified nor inside the goal ball, and boundary cells, are split into 2^d children down to
``depth`` levels. A free cell whose centre violates (P) or (D) in a float64 point evaluation is
*refuted* (the centre is the counterexample; it is still split so that the refuted area is
tight). A leaf inside the goal ball (radius ``goal_radius``, default the rollout tolerance), or
an undecided leaf that meets it, is a *goal* cell.

**Region of attraction.** Let ρ be the least lower bound of V over (a) every non-certified,
non-goal leaf that meets a certified cell's grown box B, and (b) the parts of those boxes that
lie outside the workspace limits. Then R = {x in a certified cell : V(x) < ρ} is forward
invariant until it enters a goal cell: from x ∈ R, x' lies in B with V(x') ≤ (1 − ε)V(x) < ρ,
so x' is inside the limits and not in any bad leaf, i.e. in a certified or a goal cell. V
falls by the factor (1 − ε) every step and is at least min V over the certified cells > 0, so
every Euler rollout of π from R reaches a goal cell in finitely many steps, staying at least
d_safe from every obstacle at every step (and between steps when dt·max_speed ≤ d_safe). The
stricter ``rho_sublevel`` (the least lower bound of V over *all* bad leaves) gives
{V < rho_sublevel} ∩ workspace ⊆ certified ∪ goal cells.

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

from .errors import LyapunovPolicyError
from .io import atomic_path
from .lyapunov import LyapunovPolicy
from .modulation import ModulatedPolicy
from .policy import Policy
from .scene import Scene
from .settings import build_settings, settings_dict

FloatArray = NDArray[np.float64]

#: Relative widening of every affine-layer interval (float64 rounding is ~1e-14 at width 128).
ROUNDING = 1e-12
#: Absolute widening of tanh and of 1 − h² (np.tanh is accurate to a few ulp of 1).
_TANH_PAD = 1e-15

#: Leaf statuses of a :class:`Certificate` (the codes are the indices).
STATUSES = ("certified", "refuted", "undecided", "goal", "boundary", "blocked")
CERTIFIED, REFUTED, UNDECIDED, GOAL, BOUNDARY, BLOCKED = range(6)


class CertificateError(LyapunovPolicyError, ValueError):
    """Bad input to :func:`certify` (a policy without a network, bad settings)."""


@dataclass(frozen=True)
class CertifySettings:
    """Settings of :func:`certify` (keyword overrides, unknown keys raise)."""

    cell_size: float | None = None  # m, side of the base grid cells; None: scene.scale / 16
    depth: int = 6  # maximum number of 2^d splits of a base cell
    max_cells: int = 2_000_000  # budget of cells evaluated in all (the refinement stops there)
    dt: float | None = None  # s, the Euler step of the decrease; None: scene.evaluation.dt
    epsilon: float | None = None  # required relative decrease per step; None: the model's ε
    goal_radius: float | None = None  # m, excluded ball around the goal; None: the tolerance
    pieces: int = 4  # pieces of the Euler segment, each bounded by its own gradient box
    chunk: int = 4096  # cells per batched interval pass


def certify_settings(base: CertifySettings | None = None, **overrides: Any) -> CertifySettings:
    """Build and check :class:`CertifySettings`."""
    s = build_settings(CertifySettings, base, **overrides)
    checks = [
        (s.cell_size is None or s.cell_size > 0, f"cell_size must be > 0 m, got {s.cell_size}"),
        (0 <= s.depth <= 16, f"depth must be in [0, 16], got {s.depth}"),
        (s.max_cells >= 1, f"max_cells must be >= 1, got {s.max_cells}"),
        (s.dt is None or s.dt > 0, f"dt must be > 0 s, got {s.dt}"),
        (s.epsilon is None or 0 <= s.epsilon < 1, f"epsilon must be in [0, 1): {s.epsilon}"),
        (s.goal_radius is None or s.goal_radius >= 0, "goal_radius must be >= 0 m"),
        (s.chunk >= 1, f"chunk must be >= 1, got {s.chunk}"),
        (s.pieces >= 1, f"pieces must be >= 1, got {s.pieces}"),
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


class IntervalLyapunov:
    """Sound interval bounds of V and ∇V of a :class:`LyapunovNet` over boxes in x (m)."""

    def __init__(self, policy: LyapunovPolicy, chunk: int = 4096) -> None:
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
    inner = policy.policy if isinstance(policy, ModulatedPolicy) else policy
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


def _point_check(
    policy: LyapunovPolicy, x: FloatArray, dt: float, eps: float
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """(V(x) ≤ 0, V(x + dt π(x)) > (1 − ε) V(x)) (B,) each, float64 point evaluations."""
    v = policy._value(x)
    v1 = policy._value(x + dt * policy._velocity(x))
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
    Raises :class:`CertificateError` for a policy without a network or a 3D grid that is too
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
    unit = extent / (n_base * 2**s.depth)  # (d,) m, the side of a finest cell
    finest = n_base * 2**s.depth
    if int(np.prod(finest)) > 200_000_000:
        raise CertificateError(
            f"the finest grid {finest.tolist()} is too large; lower depth or raise cell_size"
        )
    ivl = IntervalLyapunov(nominal, s.chunk)
    dsafe = scene.safety_distance
    sd_pad = 1e-9 * scene.scale

    # Cells as integer corners on the finest grid and a level (size 2^(depth − level) units).
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in n_base], indexing="ij"), -1).reshape(-1, d)
    idx = idx * 2**s.depth
    keys = ("idx", "size", "status", "vlo", "vhi", "rlo", "rhi")
    leaves: dict[str, list[Any]] = {k: [] for k in keys}
    cex_pts: list[FloatArray] = []
    cex_kind: list[NDArray[np.str_]] = []
    evaluated = 0
    stopped_early = False
    from tqdm import tqdm

    bar = tqdm(total=s.depth + 1, desc="certify", unit="level", disable=not progress)
    for level in range(s.depth + 1):
        if idx.size == 0:
            break
        size = 2 ** (s.depth - level)
        x_lo = scene.lower + idx * unit
        x_hi = x_lo + size * unit
        n = len(idx)
        evaluated += n
        centre = 0.5 * (x_lo + x_hi)
        half_diag = 0.5 * float(np.linalg.norm(size * unit))
        sd = scene.min_distance(centre) if scene.obstacles else np.full(n, np.inf)
        free = sd - half_diag - sd_pad >= dsafe
        blocked = sd + half_diag + sd_pad < dsafe
        _, far = _norm_bounds(x_lo - scene.goal, x_hi - scene.goal)
        near, _ = _norm_bounds(x_lo - scene.goal, x_hi - scene.goal)
        in_goal = free & (far <= goal_radius)
        meets_goal = near <= goal_radius
        vb = ivl.value_bounds(x_lo, x_hi)
        v_lo, v_hi = vb.v_lo, vb.v_hi
        status = np.full(n, UNDECIDED)
        status[blocked] = BLOCKED
        status[~free & ~blocked] = BOUNDARY
        status[in_goal] = GOAL
        todo = free & ~in_goal & (v_lo > 0)  # (P) holds: try (D)
        step = _step_bounds(nominal, x_lo, x_hi, vb.g_lo, vb.g_hi, dt)
        reach_lo, reach_hi = x_lo + step[0], x_hi + step[1]
        todo_idx = np.flatnonzero(todo)
        dec = np.full(n, np.inf)
        dec[todo_idx] = _decrease_bound(
            ivl,
            nominal,
            x_lo[todo_idx],
            x_hi[todo_idx],
            tuple(a[todo_idx] for a in step),  # type: ignore[arg-type]
            v_hi[todo_idx],
            dt,
            eps,
            s.pieces,
        )
        status[todo & (dec < 0)] = CERTIFIED
        open_ = np.flatnonzero(status == UNDECIDED)
        far_from_goal = np.linalg.norm(centre[open_] - scene.goal, axis=1) > goal_radius
        check = open_[far_from_goal]
        nonpos, nodec = _point_check(nominal, centre[check], dt, eps)
        refuted = nonpos | nodec
        status[check[refuted]] = REFUTED
        split = (status == UNDECIDED) | (status == BOUNDARY) | (status == REFUTED)
        over_budget = evaluated + int(split.sum()) * 2**d > s.max_cells
        stopped_early = over_budget and level < s.depth
        last = level == s.depth or over_budget
        if last:
            status[(status == UNDECIDED) & meets_goal] = GOAL
            keep = np.ones(n, dtype=bool)
        else:
            keep = ~split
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
        if last:
            break
        half = size // 2
        offsets = np.array(list(itertools.product((0, half), repeat=d)))  # (2^d, d)
        idx = (idx[split][:, None, :] + offsets[None]).reshape(-1, d)
    bar.close()

    l_idx = np.concatenate(leaves["idx"])
    l_size = np.concatenate(leaves["size"])
    status = np.concatenate(leaves["status"]).astype(np.int64)
    v_lo = np.concatenate(leaves["vlo"])
    v_hi = np.concatenate(leaves["vhi"])
    reach = (np.concatenate(leaves["rlo"]), np.concatenate(leaves["rhi"]))
    lower = scene.lower + l_idx * unit
    upper = lower + l_size[:, None] * unit
    rho, rho_sub = _levels(ivl, scene, l_idx, l_size, status, v_lo, reach, unit, finest)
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
            "cells_evaluated": evaluated,
            "stopped_at_max_cells": stopped_early,
            "finest_cell": unit.tolist(),
            "base_grid": n_base.tolist(),
            "goal_reach_radius": _goal_reach(lower, upper, status, scene.goal),
        },
    )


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
    l_idx: NDArray[np.int64],
    l_size: NDArray[np.int64],
    status: NDArray[np.int64],
    v_lo: FloatArray,
    reach: tuple[FloatArray, FloatArray],
    unit: FloatArray,
    finest: NDArray[np.int64],
) -> tuple[float, float]:
    """(ρ, ρ_sublevel) of the module docstring from the leaves on the finest integer grid.

    ``reach`` (N, d) ×2: per leaf, a box that holds every successor x + dt·π(x) of the leaf.
    """
    cert = status == CERTIFIED
    bad = (status != CERTIFIED) & (status != GOAL)
    rho_sub = float(v_lo[bad].min()) if bad.any() else math.inf
    if not cert.any():
        return 0.0, 0.0
    d = l_idx.shape[1]
    r_lo, r_hi = reach[0][cert], reach[1][cert]
    # Cover of the certified cells' reach boxes on the finest grid (outwards to whole units).
    lo = np.clip(np.floor((r_lo - scene.lower) / unit).astype(np.int64), 0, finest)
    hi = np.clip(np.ceil((r_hi - scene.lower) / unit).astype(np.int64), 0, finest)
    diff = np.zeros(tuple(int(f) + 1 for f in finest), dtype=np.int32)
    for corner in itertools.product((0, 1), repeat=d):
        sign = (-1) ** sum(corner)
        at = tuple(np.where(np.array(corner)[:, None] == 1, hi.T, lo.T))
        np.add.at(diff, at, sign)
    cover = diff
    for ax in range(d):
        cover = np.cumsum(cover, axis=ax)
    cover = (cover[tuple(slice(0, int(f)) for f in finest)] > 0).astype(np.int64)
    # Integral image: does a bad leaf meet the cover?
    integral = np.zeros(tuple(int(f) + 1 for f in finest), dtype=np.int64)
    integral[tuple(slice(1, None) for _ in range(d))] = cover
    for ax in range(d):
        integral = np.cumsum(integral, axis=ax)
    b_lo = l_idx[bad]
    b_hi = l_idx[bad] + l_size[bad, None]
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
    "STATUSES",
    "Certificate",
    "CertificateError",
    "CertifySettings",
    "IntervalLyapunov",
    "certify",
    "certify_settings",
    "interval_network",
]
