"""Exact 2D ellipse obstacles: the shape (:class:`EllipseHull`) and its exact clearance terms.

An ellipse ``E = {c + A z : ‖z‖ <= 1}`` (``A = R(angle)·diag(a, b)``) has the support function
``h_E(u) = c·u + ‖Aᵀu‖``. A robot ``R`` (a polytope, or a rounded core ``R_c ⊕ B(r)``) that
translates meets E at x iff x lies in ``C = E ⊕ (−R)``, and the signed distance of the point x
to the convex set C is, outside and inside alike,

    sd(x) = max over unit u of  φ(u) = u·(x − c) − ‖Aᵀu‖ − max_i (p_i·u) − r,

with ``p_i = −R·r_i`` the negated, rotated robot core points; the maximiser is the outward unit
normal (from the obstacle to the robot). :class:`EllipseTerms` solves that 1D problem exactly
(docs/scenes.md#ellipses): φ is smooth between the *kink* directions (the edge normals of
``conv(p_i)``, evaluated exactly), and on each smooth piece it is ``φ_i(θ) = y_i·u − ‖Aᵀu‖ − r``
with one active point; dense angle samples give the seeds, a bracketed Newton iteration on
``φ_i'`` refines them to rounding. Every candidate is scored with the full φ, so each is a
valid lower bound and the best one is the signed distance.

``vertices`` is a fine circumscribed outline (the unit ball's 64-gon mapped by A: it contains
the ellipse), for the consumers that need a polytope (reference points, drawing of C-space,
the arm): conservative there, exact everywhere the kernels are used.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy import limits
from lyapunov_policy.errors import GeometryError
from lyapunov_policy.scene.hull import ConvexHull, prism_half_height, real_array, rotation_matrix
from lyapunov_policy.scene.shapes import ball_outline, core_of, radius_of

FloatArray = NDArray[np.float64]

_numba: Any
try:
    import numba as _numba
except ImportError:  # pragma: no cover - exercised where numba is absent
    _numba = None

#: Largest ratio of an ellipse's semi-axes (longer / shorter); a thinner one is a segment-like
#: sliver better described by a capsule or a box.
MAX_ASPECT = 1000.0
#: Angle samples of the seeding grid (per full turn).
GRID = 256
#: Iterations of the bracketed Newton refinement (it converges in ~5; bisection steps halve).
ITERATIONS = 30


def check_semi_axes(semi_axes: ArrayLike, center: FloatArray, name: str) -> FloatArray:
    """(2,) semi-axes as floats; GeometryError naming the ellipse for a wrong count, a NaN /
    infinite / non-positive value, a semi-axis too small for the coordinates or an aspect ratio
    above :data:`MAX_ASPECT`."""
    s = real_array(semi_axes, f"ellipse {name!r}: semi_axes").ravel()
    if s.size != 2:
        raise GeometryError(f"ellipse {name!r}: semi_axes must have 2 entries, got {s.size}")
    if not np.all(np.isfinite(s)):
        raise GeometryError(f"ellipse {name!r}: semi_axes must be finite, got {s.tolist()}")
    if np.any(s <= 0.0):
        raise GeometryError(f"ellipse {name!r}: semi_axes must be > 0, got {s.tolist()}")
    magnitude = max(float(np.abs(center).max()), float(s.max()))
    if s.min() < limits.MIN_COORDINATE_WIDTH * magnitude:
        raise GeometryError(
            f"ellipse {name!r}: semi-axis {s.min():.3g} m is too small for its coordinates of "
            f"{magnitude:.3g} m (below the limit of {limits.MIN_COORDINATE_WIDTH:g} of them: "
            "float64 cannot resolve it)"
        )
    if s.max() > MAX_ASPECT * s.min():
        raise GeometryError(
            f"ellipse {name!r}: semi_axes {s.tolist()} are too thin (aspect ratio "
            f"{s.max() / s.min():.3g} above the limit of {MAX_ASPECT:g}); describe such a "
            "sliver as a capsule or a box"
        )
    return s


@dataclass(frozen=True, eq=False)
class EllipseHull(ConvexHull):
    """A 2D ellipse with semi-axes ``semi_axes`` (a, b) along the hull frame's x and y, placed
    by ``position`` (its centre) and ``rotation``. ``vertices`` is the circumscribed outline
    (see the module docstring); :attr:`matrix` is the exact shape. Build with :meth:`ellipse`."""

    semi_axes: FloatArray = field(default_factory=lambda: np.zeros(0))  # (2,) m

    def __post_init__(self) -> None:
        s = check_semi_axes(self.semi_axes, np.zeros(2), self.name)
        object.__setattr__(self, "semi_axes", s)
        super().__post_init__()
        if self.dimension != 2:
            raise GeometryError(f"ellipse {self.name!r}: an ellipse is 2D")

    @classmethod
    def ellipse(
        cls, center: ArrayLike, semi_axes: ArrayLike, angle: float = 0.0, name: str = ""
    ) -> EllipseHull:
        """The ellipse around ``center`` (2,) with ``semi_axes`` (a, b) m, its a-axis turned
        ``angle`` rad counter-clockwise from the world x axis."""
        c = real_array(center, f"ellipse {name!r}: center").ravel()
        if c.size != 2 or not np.all(np.isfinite(c)):
            raise GeometryError(f"ellipse {name!r}: center must be 2 finite numbers")
        s = check_semi_axes(semi_axes, c, name)
        th = float(angle)
        if not np.isfinite(th):
            raise GeometryError(f"ellipse {name!r}: angle must be finite, got {angle!r}")
        outline = ball_outline(2) * s
        return cls(outline, name=name, position=c, rotation=rotation_matrix([th], 2),
                   reference=np.zeros(2), semi_axes=s)  # fmt: skip

    def with_reference(self, name: str, reference: ArrayLike) -> EllipseHull:
        """The same ellipse under ``name`` with another ``reference`` point (hull frame)."""
        ref = np.asarray(reference, dtype=np.float64)
        return EllipseHull(
            self.vertices, name=name, position=self.position, rotation=self.rotation,
            reference=ref, semi_axes=self.semi_axes,
        )  # fmt: skip

    @property
    def matrix(self) -> FloatArray:
        """(2, 2) A = rotation·diag(a, b), world frame: the ellipse is {centre + A z : |z| <= 1}."""
        return self.rotation * self.semi_axes[None, :]

    def support(self, directions: ArrayLike) -> FloatArray:
        """(B,) support function h(n) = n·c + ‖Aᵀn‖ for world directions (B, 2)."""
        n = np.atleast_2d(np.asarray(directions, dtype=np.float64))
        return n @ self.position + np.linalg.norm(n @ self.matrix, axis=1)

    def contains(self, points: ArrayLike, margin: float = 0.0) -> NDArray[np.bool_]:
        """(B,) whether world points (B, 2) lie inside the exact ellipse grown by ``margin``."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        if margin == 0.0:
            z = ((p - self.position) @ self.rotation) / self.semi_axes
            return np.einsum("bd,bd->b", z, z) <= 1.0
        terms = EllipseTerms(np.zeros((1, 2)), 0.0, self.position, self.matrix)
        return terms.evaluate(p)[0] <= margin

    def boundary(self, count: int = 256) -> FloatArray:
        """(count, 2) points on the exact boundary, world frame, counter-clockwise."""
        a = np.arange(count) * (2.0 * np.pi / count)
        z = np.stack([np.cos(a), np.sin(a)], axis=1)
        return z @ self.matrix.T + self.position

    # -- coal ------------------------------------------------------------------------------
    def check_coal_limits(self) -> None:
        """Always fine: coal gets its ``Ellipsoid`` primitive, not the outline."""

    @property
    def coal_reliable(self) -> bool:
        """Whether coal's GJK/EPA answers this ellipse to its usual accuracy (see
        :attr:`ConvexHull.coal_reliable`; its width is the shorter axis)."""
        a, b = float(self.semi_axes.max()), float(self.semi_axes.min())
        return 2 * b >= limits.COAL_MIN_WIDTH and b >= limits.COAL_MIN_ASPECT * a

    def coal_geometry(self) -> Any:
        """Coal's ``Ellipsoid`` with the semi-axes (a, b) and a third axis of twice the prism
        half-height of the 2D hulls: its slice z = 0 is the ellipse and every other slice is a
        smaller copy inside it, so against the z-prisms of 2D hulls its distance and (planar)
        penetration are the planar ones."""
        geom = self._coal.get("geometry")
        if geom is None:
            import coal

            cz = 2.0 * prism_half_height(max(self.diameter, 1.0))
            geom = coal.Ellipsoid(float(self.semi_axes[0]), float(self.semi_axes[1]), cz)
            self._coal["geometry"] = geom
        return geom


def is_ellipse(hull: ConvexHull) -> bool:
    """Whether ``hull`` is an exact ellipse."""
    return isinstance(hull, EllipseHull)


@dataclass
class EllipseTerms:
    """The exact signed distance of points x to ``C = E ⊕ K ⊕ B(r)`` in 2D, E the ellipse
    ``{centre + A z}``, K = conv(``points``) (world, (m, 2)): sd(x) = max over unit u of
    ``u·(x − centre) − ‖Aᵀu‖ − max_i p_i·u − r`` (module docstring)."""

    points: FloatArray  # (m, 2)
    radius: float
    centre: FloatArray  # (2,)
    matrix: FloatArray  # (2, 2) A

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
        self._const = self._const + self.radius

    def boundary(self, count: int = 256) -> FloatArray:
        """(count, 2) points on the exact boundary of C, counter-clockwise (support points)."""
        u = _dirs(np.arange(count) * (2.0 * np.pi / count))
        w = u @ self.matrix
        pe = (w / np.linalg.norm(w, axis=1, keepdims=True)) @ self.matrix.T
        pk = self.points[np.argmax(u @ self.points.T, axis=1)]
        return self.centre + pe + pk + self.radius * u

    def full(self, x: FloatArray, u: FloatArray) -> FloatArray:
        """φ at x (B, 2) for directions u (B, S, 2): (B, S)."""
        xc = x - self.centre
        lin = np.einsum("bd,bsd->bs", xc, u)
        au = np.linalg.norm(np.einsum("bsd,de->bse", u, self.matrix), axis=2)
        hk = np.max(np.einsum("bsd,md->bsm", u, self.points), axis=2)
        return lin - au - hk - self.radius

    def evaluate(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Signed distances (B,) m and unit normals (B, 2) (from the ellipse side to x): the
        compiled loop where numba is installed, else :meth:`evaluate_numpy` (twins)."""
        if _COMPILED is None:
            return self.evaluate_numpy(x)
        xs = np.ascontiguousarray(x, dtype=np.float64)
        sd, normal = np.empty(len(xs)), np.empty((len(xs), 2))
        _COMPILED(xs, self._u, self._const, self._active, self._angles, self._h, self.points,
                  self.centre, self.matrix, self.radius, ITERATIONS, sd, normal)  # fmt: skip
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
    pts: Any, c: Any, a: Any, r: float, iterations: int,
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
            th = _refine_one(y0, y1, a, angles[seed] - h, angles[seed] + h, iterations)
            ct, st = math.cos(th), math.sin(th)
            w0 = a[0, 0] * ct + a[1, 0] * st
            w1 = a[0, 1] * ct + a[1, 1] * st
            hk = -math.inf
            for m in range(pts.shape[0]):
                hk = max(hk, pts[m, 0] * ct + pts[m, 1] * st)
            val = (x0 - c[0]) * ct + (x1 - c[1]) * st - math.sqrt(w0 * w0 + w1 * w1) - hk - r
            if val > best:
                best, nx, ny = val, ct, st
    return best, nx, ny


def _refine_one(y0: float, y1: float, a: Any, lo: float, hi: float, iterations: int) -> float:
    """:meth:`EllipseTerms._refine` for one piece (numba)."""  # pragma: no cover
    lo0, hi0 = lo, hi
    d_lo = _slope(y0, y1, a, lo)[0]
    d_hi = _slope(y0, y1, a, hi)[0]
    th = 0.5 * (lo + hi)
    for _ in range(iterations):
        d1, d2 = _slope(y0, y1, a, th)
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


def _batch_terms(
    x: Any, u: Any, const: Any, active: Any, angles: Any, h: float, pts: Any,
    c: Any, a: Any, r: float, iterations: int, sd: Any, normal: Any,
) -> None:  # fmt: skip
    """:func:`_point_terms` for every row of x (B, 2) into sd (B,), normal (B, 2)."""
    # pragma: no cover
    for b in range(x.shape[0]):
        sd[b], normal[b, 0], normal[b, 1] = _point_terms(
            x[b, 0], x[b, 1], u, const, active, angles, h, pts, c, a, r, iterations
        )


_COMPILED: Any = None
if _numba is not None:
    _jit = _numba.njit(cache=True, nogil=True)
    _slope = _jit(_slope)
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


def ellipse_terms(robot: ConvexHull, obstacle: ConvexHull) -> EllipseTerms:
    """The exact terms of the C-space obstacle ``obstacle ⊕ (−robot)`` of an ellipse obstacle
    (world frame) and a polytope or rounded robot; GeometryError for an ellipse robot."""
    if is_ellipse(robot):
        raise GeometryError(
            f"robot {robot.name!r}: an ellipse robot hull is not available; describe the "
            "robot by vertices, a box, a circle or a capsule"
        )
    assert isinstance(obstacle, EllipseHull)
    pts = -(core_of(robot) @ robot.rotation.T)
    return EllipseTerms(pts, radius_of(robot), obstacle.position.copy(), obstacle.matrix)


class EllipseColumns:
    """The exact columns of the ellipse obstacles of a kernel: :meth:`apply` overwrites the
    (outline-based) distances and normals of those columns with the exact ones."""

    def __init__(self, robot: ConvexHull, obstacles: Sequence[ConvexHull]) -> None:
        self.robot = robot
        self.index = [j for j, o in enumerate(obstacles) if is_ellipse(o)]
        if is_ellipse(robot) and not self.index:
            ellipse_terms(robot, robot)  # the refusal
        self.terms = [ellipse_terms(robot, obstacles[j]) for j in self.index]

    def __bool__(self) -> bool:
        return bool(self.index)

    def copy(self) -> EllipseColumns:
        """An independent copy (its own list of terms)."""
        new = object.__new__(EllipseColumns)
        new.robot, new.index, new.terms = self.robot, list(self.index), list(self.terms)
        return new

    def move(self, obstacles: Sequence[ConvexHull]) -> None:
        """Follow the obstacles at their current placement."""
        self.terms = [ellipse_terms(self.robot, obstacles[j]) for j in self.index]

    def apply(self, x: FloatArray, sd: FloatArray, normals: FloatArray) -> None:
        """Overwrite columns of sd (B, J) and normals (B, J, 2) in place."""
        for j, t in zip(self.index, self.terms, strict=True):
            sd[:, j], normals[:, j] = t.evaluate(x)

    def apply_planar(self, x: FloatArray, sd: FloatArray, nx: FloatArray, ny: FloatArray) -> None:
        """:meth:`apply` on sd (B, J) and the normals' components nx, ny (B, J), in place."""
        for j, t in zip(self.index, self.terms, strict=True):
            sd[:, j], n = t.evaluate(x)
            nx[:, j], ny[:, j] = n[:, 0], n[:, 1]

    def apply_one(self, x0: float, x1: float, out: list[tuple[float, float, float]]) -> None:
        """:meth:`apply` for one position on the (sd, n_x, n_y) list of ``components_one``."""
        x = np.array([[x0, x1]])
        for j, t in zip(self.index, self.terms, strict=True):
            sd, n = t.evaluate(x)
            out[j] = (float(sd[0]), float(n[0, 0]), float(n[0, 1]))
