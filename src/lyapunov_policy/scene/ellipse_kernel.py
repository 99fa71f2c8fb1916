"""The exact signed distance of a point to a 2D C-space obstacle with an ellipse in it
(:class:`EllipseTerms`): the batched NumPy evaluation and its compiled per-point twin (numba,
where installed), with the same seeds and the same bracketed Newton refinement. The
mathematics is in :mod:`~lyapunov_policy.scene.ellipse` (docs/scenes.md#ellipses).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

_numba: Any
try:
    import numba as _numba
except ImportError:  # pragma: no cover - exercised where numba is absent
    _numba = None

#: Angle samples of the seeding grid (per full turn).
GRID = 256
#: Iterations of the bracketed Newton refinement (it converges in ~5; bisection steps halve).
ITERATIONS = 30


@dataclass
class EllipseTerms:
    """The exact signed distance of points x to ``C = E ⊕ E₂ ⊕ K ⊕ B(r)`` in 2D, E the
    ellipse ``{centre + A z}``, E₂ an optional second one ``{A₂ z}`` (an ellipse robot against
    an ellipse obstacle), K = conv(``points``) (world, (m, 2)): sd(x) = max over unit u of
    ``u·(x − centre) − ‖Aᵀu‖ − ‖A₂ᵀu‖ − max_i p_i·u − r``
    (:mod:`~lyapunov_policy.scene.ellipse`)."""

    points: FloatArray  # (m, 2)
    radius: float
    centre: FloatArray  # (2,)
    matrix: FloatArray  # (2, 2) A
    matrix2: FloatArray | None = None  # (2, 2) A₂ or None

    def __post_init__(self) -> None:
        normals = _edge_normals(self.points)
        grid = np.arange(GRID) * (2.0 * np.pi / GRID)
        kinks = np.unique(np.round(np.arctan2(normals[:, 1], normals[:, 0]), 15))
        self._angles = grid
        self._kinks = kinks
        self._h = 2.0 * np.pi / GRID
        u = _dirs(np.concatenate([grid, kinks]))
        self._u = u  # (G + k, 2)
        self._u_t = u.T.copy()
        pu = u @ self.points.T  # (G + k, m)
        self._active = np.argmax(pu[:GRID], axis=1)  # (G,) active core point per grid angle
        self._const = u @ self.centre + np.linalg.norm(u @ self.matrix, axis=1) + pu.max(axis=1)
        if self.matrix2 is not None:
            self._const = self._const + np.linalg.norm(u @ self.matrix2, axis=1)
        self._const = self._const + self.radius
        self._two = self.matrix2 is not None
        self._a2 = np.zeros((2, 2)) if self.matrix2 is None else np.asarray(self.matrix2)

    def boundary(self, count: int = 256) -> FloatArray:
        """(count, 2) points on the exact boundary of C, counter-clockwise (support points)."""
        u = _dirs(np.arange(count) * (2.0 * np.pi / count))
        w = u @ self.matrix
        pe = (w / np.linalg.norm(w, axis=1, keepdims=True)) @ self.matrix.T
        pk = self.points[np.argmax(u @ self.points.T, axis=1)]
        if self.matrix2 is not None:
            w2 = u @ self.matrix2
            pk = pk + (w2 / np.linalg.norm(w2, axis=1, keepdims=True)) @ self.matrix2.T
        return self.centre + pe + pk + self.radius * u

    def full(self, x: FloatArray, u: FloatArray) -> FloatArray:
        """φ at x (B, 2) for directions u (B, S, 2): (B, S)."""
        xc = x - self.centre
        lin = np.einsum("bd,bsd->bs", xc, u)
        au = np.linalg.norm(np.einsum("bsd,de->bse", u, self.matrix), axis=2)
        hk = np.max(np.einsum("bsd,md->bsm", u, self.points), axis=2)
        if self.matrix2 is not None:
            hk = hk + np.linalg.norm(np.einsum("bsd,de->bse", u, self.matrix2), axis=2)
        return lin - au - hk - self.radius

    def evaluate(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Signed distances (B,) m and unit normals (B, 2) (from the ellipse side to x): the
        compiled loop where numba is installed, else :meth:`evaluate_numpy` (twins)."""
        if _COMPILED is None:
            return self.evaluate_numpy(x)
        xs = np.ascontiguousarray(x, dtype=np.float64)
        sd, normal = np.empty(len(xs)), np.empty((len(xs), 2))
        _COMPILED(xs, self._u, self._const, self._active, self._angles, self._h, self.points,
                  self.centre, self.matrix, self.radius, ITERATIONS, sd, normal, self._a2,
                  self._two)  # fmt: skip
        return sd, normal

    def evaluate_numpy(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """:meth:`evaluate` in NumPy, batched over the rows of x (B, 2)."""
        b = len(x)
        vals = x @ self._u_t - self._const  # (B, G + k) exact φ at every sample and kink
        g = vals[:, :GRID]
        local = (g >= np.roll(g, 1, axis=1)) & (g > np.roll(g, -1, axis=1))
        masked = np.where(local, g, -np.inf)
        seeds = np.argpartition(-masked, 1, axis=1)[:, :2]  # (B, 2) the two best local maxima
        valid = np.isfinite(np.take_along_axis(masked, seeds, axis=1))
        seeds = np.where(valid, seeds, np.argmax(g, axis=1)[:, None])
        # Per seed: the active point at the seed and at both neighbours (3 pieces).
        nb = np.stack([seeds - 1, seeds, (seeds + 1) % GRID], axis=2) % GRID  # (B, 2, 3)
        piece = self._active[nb].reshape(b, -1)  # (B, 6)
        centre = np.repeat(self._angles[seeds], 3, axis=1)  # (B, 6)
        theta = self._refine(x, piece, centre - self._h, centre + self._h)
        u = _dirs(theta)  # (B, 6, 2)
        cand = self.full(x, u)  # (B, 6)
        best_k = np.argmax(vals, axis=1)
        best = vals[np.arange(b), best_k]
        k = np.argmax(cand, axis=1)
        refined = cand[np.arange(b), k]
        use = refined > best
        sd = np.where(use, refined, best)
        normal = np.where(use[:, None], u[np.arange(b), k], self._u[best_k])
        return sd, normal

    def _refine(self, x: FloatArray, piece: NDArray[np.intp], lo: FloatArray, hi: FloatArray
                ) -> FloatArray:  # fmt: skip
        """The maximiser of the smooth piece φ_i (i = ``piece``) on [lo, hi] (B, S) by Newton's
        method on φ_i' kept inside a shrinking bracket (bisection where Newton leaves it)."""
        y = x[:, None, :] - self.centre - self.points[piece]  # (B, S, 2)
        at = self.matrix.T

        def slope(th: FloatArray) -> tuple[FloatArray, FloatArray]:
            c, s = np.cos(th), np.sin(th)
            w0 = at[0, 0] * c + at[0, 1] * s
            w1 = at[1, 0] * c + at[1, 1] * s
            v0 = -at[0, 0] * s + at[0, 1] * c
            v1 = -at[1, 0] * s + at[1, 1] * c
            f = np.sqrt(w0 * w0 + w1 * w1)
            ww = w0 * v0 + w1 * v1
            d1 = -y[..., 0] * s + y[..., 1] * c - ww / f
            f2 = (v0 * v0 + v1 * v1 - f * f) / f - ww * ww / (f * f * f)
            d2 = -(y[..., 0] * c + y[..., 1] * s) - f2
            if self._two:  # the second ellipse's ‖A₂ᵀu‖: its first and second derivatives
                e1, e2 = _norm_slope_numpy(self._a2, c, s)
                d1, d2 = d1 - e1, d2 - e2
            return d1, d2

        lo0, hi0 = lo, hi
        d_lo, _ = slope(lo)
        d_hi, _ = slope(hi)
        th = 0.5 * (lo + hi)
        for _ in range(ITERATIONS):
            d1, d2 = slope(th)
            up = d1 > 0.0
            lo = np.where(up, th, lo)
            hi = np.where(up, hi, th)
            with np.errstate(divide="ignore", invalid="ignore"):
                step = th - d1 / d2
            ok = (d2 < 0.0) & (step > lo) & (step < hi)
            th = np.where(ok, step, 0.5 * (lo + hi))
        # A piece increasing (decreasing) over the whole bracket peaks at its end.
        return np.where(d_hi >= 0.0, hi0, np.where(d_lo <= 0.0, lo0, th))


def _point_terms(
    x0: float, x1: float, u: Any, const: Any, active: Any, angles: Any, h: float,
    pts: Any, c: Any, a: Any, r: float, iterations: int, a2: Any, two: bool,
) -> tuple[float, float, float]:  # fmt: skip
    """:meth:`EllipseTerms.evaluate_numpy` for one point in scalar arithmetic (numba):
    (sd, n_x, n_y)."""  # pragma: no cover
    grid = angles.shape[0]
    n_all = u.shape[0]
    vals = np.empty(n_all)
    best, bk = -math.inf, 0
    for g in range(n_all):
        v = x0 * u[g, 0] + x1 * u[g, 1] - const[g]
        vals[g] = v
        if v > best:
            best, bk = v, g
    nx, ny = u[bk, 0], u[bk, 1]
    s1, s2, v1, v2, gbest, gk = -1, -1, -math.inf, -math.inf, -math.inf, 0
    for g in range(grid):
        v = vals[g]
        if v > gbest:
            gbest, gk = v, g
        if v >= vals[(g - 1) % grid] and v > vals[(g + 1) % grid]:
            if v > v1:
                s2, v2, s1, v1 = s1, v1, g, v
            elif v > v2:
                s2, v2 = g, v
    if s1 < 0:
        s1 = gk
    if s2 < 0:
        s2 = gk
    for seed in (s1, s2):
        for off in (-1, 0, 1):
            i = active[(seed + off) % grid]
            if off == 1 and i == active[seed]:
                continue  # the same piece again (duplicates give the same candidate)
            if off == 0 and i == active[(seed - 1) % grid]:
                continue
            y0 = x0 - c[0] - pts[i, 0]
            y1 = x1 - c[1] - pts[i, 1]
            th = _refine_one(y0, y1, a, angles[seed] - h, angles[seed] + h, iterations, a2, two)
            ct, st = math.cos(th), math.sin(th)
            w0 = a[0, 0] * ct + a[1, 0] * st
            w1 = a[0, 1] * ct + a[1, 1] * st
            hk = -math.inf
            for m in range(pts.shape[0]):
                hk = max(hk, pts[m, 0] * ct + pts[m, 1] * st)
            if two:
                q0 = a2[0, 0] * ct + a2[1, 0] * st
                q1 = a2[0, 1] * ct + a2[1, 1] * st
                hk += math.sqrt(q0 * q0 + q1 * q1)
            val = (x0 - c[0]) * ct + (x1 - c[1]) * st - math.sqrt(w0 * w0 + w1 * w1) - hk - r
            if val > best:
                best, nx, ny = val, ct, st
    return best, nx, ny


def _refine_one(
    y0: float, y1: float, a: Any, lo: float, hi: float, iterations: int, a2: Any, two: bool
) -> float:
    """:meth:`EllipseTerms._refine` for one piece (numba)."""  # pragma: no cover
    lo0, hi0 = lo, hi
    d_lo = _slope_pair(y0, y1, a, lo, a2, two)[0]
    d_hi = _slope_pair(y0, y1, a, hi, a2, two)[0]
    th = 0.5 * (lo + hi)
    for _ in range(iterations):
        d1, d2 = _slope_pair(y0, y1, a, th, a2, two)
        if d1 > 0.0:
            lo = th
        else:
            hi = th
        step = th - d1 / d2 if d2 != 0.0 else math.nan
        if d2 < 0.0 and lo < step < hi:
            done = abs(step - th) <= 1e-15 * max(1.0, abs(th))  # converged: stop early
            th = step
            if done:
                break
        else:
            th = 0.5 * (lo + hi)
    if d_hi >= 0.0:
        return hi0
    if d_lo <= 0.0:
        return lo0
    return th


def _slope(y0: float, y1: float, a: Any, th: float) -> tuple[float, float]:
    """φ_i' and φ_i'' at θ (numba twin of the NumPy ``slope``)."""  # pragma: no cover
    c, s = math.cos(th), math.sin(th)
    w0 = a[0, 0] * c + a[1, 0] * s
    w1 = a[0, 1] * c + a[1, 1] * s
    v0 = -a[0, 0] * s + a[1, 0] * c
    v1 = -a[0, 1] * s + a[1, 1] * c
    f = math.sqrt(w0 * w0 + w1 * w1)
    ww = w0 * v0 + w1 * v1
    d1 = -y0 * s + y1 * c - ww / f
    f2 = (v0 * v0 + v1 * v1 - f * f) / f - ww * ww / (f * f * f)
    return d1, -(y0 * c + y1 * s) - f2


def _norm_slope(a: Any, c: Any, s: Any) -> tuple[Any, Any]:
    """The first and second derivatives in θ of ``‖Aᵀu(θ)‖``, u = (cos θ, sin θ) given as
    c, s (floats or arrays; numba and NumPy)."""  # pragma: no cover
    w0 = a[0, 0] * c + a[1, 0] * s
    w1 = a[0, 1] * c + a[1, 1] * s
    v0 = -a[0, 0] * s + a[1, 0] * c
    v1 = -a[0, 1] * s + a[1, 1] * c
    f = np.sqrt(w0 * w0 + w1 * w1)
    ww = w0 * v0 + w1 * v1
    return ww / f, (v0 * v0 + v1 * v1 - f * f) / f - ww * ww / (f * f * f)


def _slope_pair(y0: float, y1: float, a: Any, th: float, a2: Any, two: bool) -> tuple[float, float]:
    """:func:`_slope` less the derivatives of a second ellipse's ‖A₂ᵀu‖ where ``two``."""
    # pragma: no cover
    d1, d2 = _slope(y0, y1, a, th)
    if two:
        e1, e2 = _norm_slope(a2, math.cos(th), math.sin(th))
        return d1 - e1, d2 - e2
    return d1, d2


def _batch_terms(
    x: Any, u: Any, const: Any, active: Any, angles: Any, h: float, pts: Any,
    c: Any, a: Any, r: float, iterations: int, sd: Any, normal: Any, a2: Any, two: bool,
) -> None:  # fmt: skip
    """:func:`_point_terms` for every row of x (B, 2) into sd (B,), normal (B, 2)."""
    # pragma: no cover
    for b in range(x.shape[0]):
        sd[b], normal[b, 0], normal[b, 1] = _point_terms(
            x[b, 0], x[b, 1], u, const, active, angles, h, pts, c, a, r, iterations, a2, two
        )


_norm_slope_numpy = _norm_slope  # the NumPy path's copy (arrays of angles)

_COMPILED: Any = None
if _numba is not None:
    _jit = _numba.njit(cache=True, nogil=True)
    _slope = _jit(_slope)
    _norm_slope = _jit(_norm_slope)
    _slope_pair = _jit(_slope_pair)
    _refine_one = _jit(_refine_one)
    _point_terms = _jit(_point_terms)
    _COMPILED = _jit(_batch_terms)


def _edge_normals(points: FloatArray) -> FloatArray:
    """(k, 2) outward unit edge normals of conv(points) (2D): a polygon's edges, a segment's
    two sides, none for a point (then φ is smooth everywhere)."""
    from scipy.spatial import ConvexHull as _Qhull
    from scipy.spatial import QhullError

    span = float(np.ptp(points, axis=0).max()) if len(points) > 1 else 0.0
    if span == 0.0:
        return np.zeros((0, 2))
    if len(points) >= 3:
        try:
            eq = _Qhull(points).equations
            return eq[:, :2] / np.linalg.norm(eq[:, :2], axis=1, keepdims=True)
        except QhullError:
            pass
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre)
    n = np.array([vt[0, 1], -vt[0, 0]])
    return np.stack([n, -n])


def _dirs(theta: NDArray[np.floating[Any]]) -> FloatArray:
    return np.stack([np.cos(theta), np.sin(theta)], axis=-1)
