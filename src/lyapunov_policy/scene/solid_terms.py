"""The exact signed distance to the C-space obstacle of a 3D ellipsoid or exact cylinder.

A solid ``S = c + E ⊕ L`` (:mod:`lyapunov_policy.scene.solids`; ``E = {R·diag(s)·z}``, L a
segment) and a translating robot (a polytope, or a rounded core ⊕ B(r)) give the C-space
obstacle ``C = c + E ⊕ K ⊕ B(r)`` with K = conv(``points``) (the robot's negated core ⊕ L; or,
for a solid robot, the obstacle's core ⊕ L). Its signed distance is

    sd(x) = max over unit u of  φ(u) = u·(x − c) − ‖diag(s) Rᵀu‖ − max_i p_i·u − r,

and every unit u gives a lower bound φ(u) <= sd(x). :class:`SolidTerms` scores a set of
candidate directions that provably contains the maximiser (docs/scenes.md#solids): the nearest
point of C's boundary is ``e + k + r·u`` with k in the relative interior of a face F of K, and
u is a critical direction of the sub-problem of F —

* a vertex p_i: the critical points of the distance from ``x − c − p_i`` to the boundary of E
  (the roots of ``Σ_k (s_k z_k / (s_k² + t))² = 1``, all of them for an inside point, the
  outermost one for an outside point; a flat disc's rim points in closed form);
* an edge of direction e: the same in the plane ⊥ e, where ``E ⊕ ℝe`` is a 2D ellipse (a
  segment for a disc seen edge-on);
* a facet of K (and a disc's two faces): its normal.

So the result is exact (to rounding) outside and inside alike; the critical points of the
degenerate cases (a point on a symmetry plane, a spheroid's axis) are added in closed form,
and a fixed spiral of :data:`SEEDS` directions adds lower bounds for robustness.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.errors import GeometryError
from lyapunov_policy.scene.cores import CoreFeatures, degenerate_features, features_of
from lyapunov_policy.scene.hull import ConvexHull

FloatArray = NDArray[np.float64]

_numba: Any
try:
    import numba as _numba
except ImportError:  # pragma: no cover - exercised where numba is absent
    _numba = None

#: Directions of the fixed spiral scored as extra lower bounds.
SEEDS = 256
#: Iterations of the bracketed Newton root and minimum searches (they stop at convergence).
ITERATIONS = 200
#: A projected ellipse thinner than this fraction of its long axis is treated as a segment.
_FLAT = 1e-9


def _spiral(n: int) -> FloatArray:
    """(n, 3) near-uniform unit directions (a Fibonacci spiral)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = k * np.pi * (3.0 - 5.0**0.5)
    rho = np.sqrt(1.0 - z * z)
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


def _k_features(points: FloatArray) -> CoreFeatures:
    """The features of conv(points) (3D), degenerate ones (a point, a segment, a polygon)
    included."""
    try:
        return features_of(ConvexHull.of_points(points, name="K"))
    except GeometryError:
        return degenerate_features(points, 0.0)


def _true_edges(feat: CoreFeatures) -> FloatArray:
    """(S, 2, 3) the edges of K, less the diagonals that Qhull's triangulation draws across a
    flat facet (their two triangles are coplanar: no kink of the support function there)."""
    hull = feat.hull
    if hull is None:
        return feat.edges
    tri = hull.simplices
    faces: dict[tuple[int, int], list[int]] = {}
    for f, t in enumerate(tri):
        for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            faces.setdefault((min(a, b), max(a, b)), []).append(f)
    keep = [
        k for k, fs in faces.items()
        if len(fs) != 2 or hull.facet_normals[fs[0]] @ hull.facet_normals[fs[1]] < 1.0 - 1e-12
    ]  # fmt: skip
    v = hull.vertices
    return np.array([[v[a], v[b]] for a, b in keep]).reshape(-1, 2, 3)


def _plane_basis(e: FloatArray) -> FloatArray:
    """(3, 2) orthonormal columns spanning the plane ⊥ the unit vector e."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(e[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    a = np.cross(e, helper)
    a /= np.linalg.norm(a)
    return np.column_stack([a, np.cross(e, a)])


@dataclass
class SolidTerms:
    """The exact signed distance of points x (B, 3) to ``C = centre + E ⊕ K ⊕ B(r)``, E =
    ``{rotation·diag(semi)·z : ‖z‖ <= 1}`` (semi[2] = 0: a flat disc), K = conv(``points``)
    (world, (m, 3)); module docstring. ``matrix`` is A = rotation·diag(semi), so the support
    function is ``centre·u + ‖Aᵀu‖ + max_i p_i·u + r‖u‖`` (the planner's form)."""

    points: FloatArray  # (m, 3)
    radius: float  # m
    centre: FloatArray  # (3,)
    rotation: FloatArray  # (3, 3)
    semi: FloatArray  # (3,) m
    matrix2: None = None  # no second ellipsoid in 3D (the planner reads it)

    def __post_init__(self) -> None:
        feat = _k_features(np.asarray(self.points, dtype=np.float64))
        self._ext = np.ascontiguousarray(feat.points)
        self._flat = bool(self.semi[2] == 0.0)
        dirs = [_spiral(SEEDS), feat.facet_normals]
        if feat.hull is None and len(feat.triangle_normals):
            dirs += [feat.triangle_normals, -feat.triangle_normals]
        if self._flat:
            dirs.append(np.stack([self.rotation[:, 2], -self.rotation[:, 2]]))
        u = np.vstack(dirs)
        u = u / np.linalg.norm(u, axis=1, keepdims=True)
        self._u = np.ascontiguousarray(u)
        self._const = self.support(u) - u @ self.centre
        self._edges(feat)

    def _edges(self, feat: CoreFeatures) -> None:
        """Per edge of K with a length: its start, the plane basis (3, 2) of the projected
        ellipse's axes and that ellipse's semi-axes (α >= β, β = 0: a segment)."""
        starts, bases, axes = [], [], []
        scale = max(float(np.abs(self._ext).max()), float(self.semi.max()), 1e-300)
        for p0, p1 in _true_edges(feat):
            e = p1 - p0
            length = float(np.linalg.norm(e))
            if length <= 1e-12 * scale:
                continue
            q = _plane_basis(e / length)
            m = q.T @ self.matrix  # (2, 3): E projected onto the plane
            vals, vecs = np.linalg.eigh(m @ m.T)  # ascending
            ab = np.sqrt(np.maximum(vals[::-1], 0.0))
            if ab[1] < _FLAT * ab[0]:
                ab[1] = 0.0
            starts.append(p0)
            bases.append(q @ vecs[:, ::-1])
            axes.append(ab)
        n = len(starts)
        self._e_p0 = np.ascontiguousarray(np.array(starts).reshape(n, 3))
        self._e_basis = np.ascontiguousarray(np.array(bases).reshape(n, 3, 2))
        self._e_axes = np.ascontiguousarray(np.array(axes).reshape(n, 2))

    @property
    def matrix(self) -> FloatArray:
        """(3, 3) A = rotation·diag(semi), world frame."""
        return self.rotation * self.semi[None, :]

    def support(self, directions: FloatArray) -> FloatArray:
        """(B,) the support function of C for world directions (B, 3)."""
        n = np.atleast_2d(directions)
        out = n @ self.centre + np.linalg.norm(n @ self.matrix, axis=1)
        return out + np.max(n @ self._ext.T, axis=1) + self.radius * np.linalg.norm(n, axis=1)

    def boundary(self, directions: FloatArray | None = None) -> FloatArray:
        """(B, 3) a point of C's boundary extreme along each unit direction (B, 3) (None: the
        :data:`SEEDS` spiral directions)."""
        directions = _spiral(SEEDS) if directions is None else directions
        w = directions @ self.matrix
        nw = np.linalg.norm(w, axis=1, keepdims=True)
        pe = np.where(nw > 0, w / np.maximum(nw, 1e-300), 0.0) @ self.matrix.T
        pk = self._ext[np.argmax(directions @ self._ext.T, axis=1)]
        return self.centre + pe + pk + self.radius * directions

    def evaluate(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Signed distances (B,) m and unit normals (B, 3) (from the obstacle side to x)."""
        xs = np.ascontiguousarray(np.atleast_2d(x), dtype=np.float64)
        sd, normal = np.empty(len(xs)), np.empty((len(xs), 3))
        _batch(xs - self.centre, self._u, self._const, self._ext, self.rotation, self.semi,
               self._flat, float(self.radius), self._e_p0, self._e_basis, self._e_axes,
               sd, normal)  # fmt: skip
        return sd, normal


# -- the per-point solver (numba where installed; plain Python otherwise) ---------------------
def _f(z: Any, e: Any, k: int, t: float) -> tuple[float, float, float]:
    """F(t) = Σ (e_i z_i / (e_i² + t))², F' and F'' (terms with z_i = 0 vanish)."""
    f, d1, d2 = 0.0, 0.0, 0.0
    for i in range(k):
        if z[i] == 0.0:
            continue
        den = e[i] * e[i] + t
        q = e[i] * z[i] / den
        f += q * q
        d1 -= 2.0 * q * q / den
        d2 += 6.0 * q * q / (den * den)
    return f, d1, d2


def _root(z: Any, e: Any, k: int, lo: float, hi: float, dec: bool, scale: float, t: float) -> float:
    """The t in (lo, hi) with F(t) = 1, F monotone there (decreasing when ``dec``): Newton's
    method from ``t`` (the end where F < 1: F is convex, so the iterates then approach the root
    monotonically), kept inside the shrinking bracket (bisection where it leaves it)."""
    for _ in range(ITERATIONS):
        f, d1, _ = _f(z, e, k, t)
        g = f - 1.0
        if (g > 0.0) == dec:
            lo = t
        else:
            hi = t
        tn = t - g / d1 if d1 != 0.0 else 0.5 * (lo + hi)
        if not (lo < tn < hi):
            tn = 0.5 * (lo + hi)
        if abs(tn - t) <= 1e-16 * (abs(t) + scale) or hi - lo <= 1e-16 * (abs(t) + scale):
            return tn
        t = tn
    return t


def _minimum(z: Any, e: Any, k: int, lo: float, hi: float, scale: float) -> float:
    """The minimiser of the convex F on (lo, hi) (F' increasing): bracketed Newton on F'."""
    t = 0.5 * (lo + hi)
    for _ in range(ITERATIONS):
        _, d1, d2 = _f(z, e, k, t)
        if d1 < 0.0:
            lo = t
        else:
            hi = t
        tn = t - d1 / d2 if d2 > 0.0 else 0.5 * (lo + hi)
        if not (lo < tn < hi):
            tn = 0.5 * (lo + hi)
        if abs(tn - t) <= 1e-16 * (abs(t) + scale) or hi - lo <= 1e-16 * (abs(t) + scale):
            return tn
        t = tn
    return t


def _put(buf: Any, n: int, z: Any, e: Any, k: int, t: float) -> int:
    """Append the normal z_i / (e_i² + t) of the critical point of the root t."""
    for i in range(k):
        den = e[i] * e[i] + t
        buf[n, i] = z[i] / den if den != 0.0 else 0.0
    return n + 1


def _critical(z: Any, e: Any, k: int, every: bool, buf: Any) -> int:
    """The normals (rows of buf, k entries each, unnormalised) of the critical points of the
    distance from z (k,) to the boundary of the axis-aligned ellipsoid of semi-axes e (k,),
    all > 0: the outermost root only unless ``every``. Returns the count."""
    order = np.argsort(-e[:k])  # descending semi-axes: ascending poles −e²
    emin = e[order[k - 1]]
    scale = e[order[0]] * e[order[0]]
    n = 0
    reach = 0.0
    for i in range(k):
        reach += e[i] * e[i] * z[i] * z[i]
    lo = -emin * emin
    if reach > 0.0:
        hi = lo + math.sqrt(reach)  # F(hi) <= 1 (every denominator >= emin² + t)
        low = lo
        for i in range(k):  # F(t) >= (e_i z_i / (e_i² + t))²: the root lies above each
            low = max(low, -e[i] * e[i] + e[i] * abs(z[i]))
        n = _put(buf, n, z, e, k, _root(z, e, k, min(low, hi), hi, True, scale, hi))
    if not every:
        return n
    for j in range(k - 1):  # each interval between two distinct poles: F convex, 0 or 2 roots
        a, b = -(e[order[j]] ** 2), -(e[order[j + 1]] ** 2)
        if not a < b:
            continue
        tm = _minimum(z, e, k, a, b, scale)
        if _f(z, e, k, tm)[0] < 1.0:
            n = _put(buf, n, z, e, k, _root(z, e, k, a, tm, True, scale, tm))
            n = _put(buf, n, z, e, k, _root(z, e, k, tm, b, False, scale, tm))
    tmp = buf[buf.shape[0] - 1]  # scratch row
    for j in range(k):  # t = −e_j² (z_j = 0: the critical points off the root equation)
        rad = 1.0
        for i in range(k):
            tmp[i] = 0.0
            if i != j and e[i] != e[j]:
                w = e[i] * e[i] * z[i] / (e[i] * e[i] - e[j] * e[j])
                tmp[i] = w / (e[i] * e[i])
                rad -= (w / e[i]) ** 2
        if rad >= 0.0:
            for s in (1.0, -1.0):
                for i in range(k):
                    buf[n, i] = tmp[i]
                buf[n, j] = s * math.sqrt(rad) / e[j]
                n += 1
    return n


def _flat_critical(z: Any, k: int, rad: float, every: bool, buf: Any) -> int:
    """The same for a flat shape: the disc of radius ``rad`` in the first k − 1 axes (3D) or
    the segment of half-length ``rad`` along the first axis (2D). Candidates z ∓ rad·ρ̂ (ρ̂ the
    in-plane direction of z) and their negatives, and the flat normal ±e_k."""
    rho = 0.0
    for i in range(k - 1):
        rho += z[i] * z[i]
    rho = math.sqrt(rho)
    n = 0
    for sign in (-1.0, 1.0):
        for flip in (1.0, -1.0):
            if not every and (sign > 0.0 or flip < 0.0):
                continue
            norm2 = 0.0
            for i in range(k - 1):
                hat = z[i] / rho if rho > 0.0 else (1.0 if i == 0 else 0.0)
                buf[n, i] = flip * (z[i] + sign * rad * hat)
                norm2 += buf[n, i] ** 2
            buf[n, k - 1] = flip * z[k - 1]
            if norm2 + z[k - 1] ** 2 == 0.0:  # on the rim: the in-plane direction
                for i in range(k - 1):
                    buf[n, i] = z[i] / rho if rho > 0.0 else (1.0 if i == 0 else 0.0)
            n += 1
    for s in (1.0, -1.0):
        for i in range(k - 1):
            buf[n, i] = 0.0
        buf[n, k - 1] = s
        n += 1
    return n


def _score(u0: float, u1: float, u2: float, y: Any, rot: Any, semi: Any, ext: Any, r: float
           ) -> tuple[float, float, float, float]:  # fmt: skip
    """φ(u) at the unit vector along (u0, u1, u2), and that unit vector."""
    norm = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    if not norm > 0.0 or not math.isfinite(norm):
        return -math.inf, 0.0, 0.0, 0.0
    u0, u1, u2 = u0 / norm, u1 / norm, u2 / norm
    au = 0.0
    for i in range(3):
        li = semi[i] * (rot[0, i] * u0 + rot[1, i] * u1 + rot[2, i] * u2)
        au += li * li
    hk = -math.inf
    for m in range(ext.shape[0]):
        hk = max(hk, ext[m, 0] * u0 + ext[m, 1] * u1 + ext[m, 2] * u2)
    return y[0] * u0 + y[1] * u1 + y[2] * u2 - math.sqrt(au) - hk - r, u0, u1, u2


def _point(y: Any, u: Any, const: Any, ext: Any, rot: Any, semi: Any, flat: bool, r: float,
           e_p0: Any, e_basis: Any, e_axes: Any) -> tuple[float, float, float, float]:  # fmt: skip
    """(sd, n) for one point y = x − centre (3,)."""
    best, bk = -math.inf, 0
    for g in range(u.shape[0]):
        v = y[0] * u[g, 0] + y[1] * u[g, 1] + y[2] * u[g, 2] - const[g]
        if v > best:
            best, bk = v, g
    n0, n1, n2 = u[bk, 0], u[bk, 1], u[bk, 2]
    buf = np.zeros((16, 3))
    z = np.zeros(3)
    e2 = np.zeros(2)
    # Pass 1, the outermost critical points: exact for an outside point, whose proof is a
    # positive lower bound; pass 2, every critical point (inside or in contact).
    for every in (False, True):
        if every and best > 0.0:
            break
        for i in range(ext.shape[0]):  # vertex strata: E's own critical points
            for a in range(3):
                z[a] = (rot[0, a] * (y[0] - ext[i, 0]) + rot[1, a] * (y[1] - ext[i, 1])
                        + rot[2, a] * (y[2] - ext[i, 2]))  # fmt: skip
            if flat:
                cnt = _flat_critical(z, 3, semi[0], every, buf)
            else:
                cnt = _critical(z, semi, 3, every, buf)
            for c in range(cnt):
                w0 = rot[0, 0] * buf[c, 0] + rot[0, 1] * buf[c, 1] + rot[0, 2] * buf[c, 2]
                w1 = rot[1, 0] * buf[c, 0] + rot[1, 1] * buf[c, 1] + rot[1, 2] * buf[c, 2]
                w2 = rot[2, 0] * buf[c, 0] + rot[2, 1] * buf[c, 1] + rot[2, 2] * buf[c, 2]
                v, w0, w1, w2 = _score(w0, w1, w2, y, rot, semi, ext, r)
                if v > best:
                    best, n0, n1, n2 = v, w0, w1, w2
        for s in range(e_p0.shape[0]):  # edge strata: E ⊕ ℝe seen along e, a 2D ellipse
            b = e_basis[s]
            for a in range(2):
                z[a] = (b[0, a] * (y[0] - e_p0[s, 0]) + b[1, a] * (y[1] - e_p0[s, 1])
                        + b[2, a] * (y[2] - e_p0[s, 2]))  # fmt: skip
            e2[0], e2[1] = e_axes[s, 0], e_axes[s, 1]
            if e2[1] == 0.0:
                cnt = _flat_critical(z, 2, e2[0], every, buf)
            else:
                cnt = _critical(z, e2, 2, every, buf)
            for c in range(cnt):
                w0 = b[0, 0] * buf[c, 0] + b[0, 1] * buf[c, 1]
                w1 = b[1, 0] * buf[c, 0] + b[1, 1] * buf[c, 1]
                w2 = b[2, 0] * buf[c, 0] + b[2, 1] * buf[c, 1]
                v, w0, w1, w2 = _score(w0, w1, w2, y, rot, semi, ext, r)
                if v > best:
                    best, n0, n1, n2 = v, w0, w1, w2
    return best, n0, n1, n2


def _batch(y: Any, u: Any, const: Any, ext: Any, rot: Any, semi: Any, flat: bool, r: float,
           e_p0: Any, e_basis: Any, e_axes: Any, sd: Any, normal: Any) -> None:  # fmt: skip
    """:func:`_point` for every row of y (B, 3) into sd (B,), normal (B, 3)."""
    for i in range(y.shape[0]):
        sd[i], normal[i, 0], normal[i, 1], normal[i, 2] = _point(
            y[i], u, const, ext, rot, semi, flat, r, e_p0, e_basis, e_axes
        )


if _numba is not None:
    # NumPy's float semantics (x / 0 = ±inf, NaN) rather than Python's ZeroDivisionError: a
    # candidate at a pole scores −inf or NaN and is never chosen.
    _jit = _numba.njit(cache=True, nogil=True, error_model="numpy")
    _f = _jit(_f)
    _root = _jit(_root)
    _minimum = _jit(_minimum)
    _put = _jit(_put)
    _critical = _jit(_critical)
    _flat_critical = _jit(_flat_critical)
    _score = _jit(_score)
    _point = _jit(_point)
    _batch = _jit(_batch)


__all__ = ["SEEDS", "SolidTerms"]
