"""Signed distance between two placed hulls through coal's GJK/EPA (the paper's eq. 4).

:func:`signed_distance` handles one pair of hulls in any placement and returns a
:class:`Contact` with world-frame witness points; :func:`signed_distances_coal` loops it over
robot positions and obstacles, the reference that the exact batched kernels of
:mod:`lyapunov_policy.scene.clearance` are tested against.

Where coal is unreliable — a tiny, sliver or huge hull (:attr:`ConvexHull.coal_reliable`,
limits in ``docs/limits.md``) — :func:`signed_distance` answers with the exact kernel instead:
``sd(A, B)`` of two placed hulls is the signed distance of A's position to the Minkowski
difference ``B ⊕ (−A)`` (:class:`~lyapunov_policy.scene.clearance.TranslationalClearance`), and
the witness points follow from the barycentric weights of the closest point on that polytope.

Conventions: a normal returned here points **from b (the obstacle) to a (the robot)**, i.e. the
direction in which ``a`` moves to increase the distance.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.errors import GeometryError
from lyapunov_policy.scene.clearance import TranslationalClearance
from lyapunov_policy.scene.ellipse import EllipseHull, exact_terms, is_curved
from lyapunov_policy.scene.hull import ConvexHull, real_array
from lyapunov_policy.scene.shapes import RoundedHull, core_of, radius_of
from lyapunov_policy.scene.solids import SolidHull

FloatArray = NDArray[np.float64]


@dataclass(slots=True)
class Contact:
    """Result of a signed-distance query between hulls ``a`` and ``b``.

    ``distance`` > 0 when separated, < 0 (minus the penetration depth) when overlapping.
    ``point_a``/``point_b`` are the world-frame witness points on a and b; ``normal`` is the unit
    vector pointing from b to a (moving a along it increases the distance), valid through
    contact and penetration.
    """

    distance: float  # m
    point_a: FloatArray  # (d,) m, world
    point_b: FloatArray  # (d,) m, world
    normal: FloatArray  # (d,) unit, from b to a


class _CoalQuery:
    """Re-usable coal request/result; the result is cleared before every query."""

    def __init__(self) -> None:
        import coal

        self.distance = coal.distance
        self.request = coal.DistanceRequest()
        self.request.enable_signed_distance = True
        self.result = coal.DistanceResult()


_QUERY: _CoalQuery | None = None


def _query() -> _CoalQuery:
    global _QUERY
    if _QUERY is None:
        _QUERY = _CoalQuery()
    return _QUERY


def signed_distance(a: ConvexHull, b: ConvexHull) -> Contact:
    """Signed distance between two placed hulls through coal's GJK/EPA.

    Returns a :class:`Contact`; the normal comes from the solver (coal's normal points from
    shape 1 to shape 2, so it is negated), never from the witness-point difference, which flips
    sign on penetration. A pair with a hull outside coal's reliable range
    (:attr:`ConvexHull.coal_reliable`) is answered exactly by :func:`signed_distance_exact`.
    GeometryError for hulls of different dimensions, a non-finite pose or a coal failure (naming
    the hulls).
    """
    if a.vertices.shape[1] != b.vertices.shape[1]:
        raise GeometryError(
            f"signed_distance: hulls {a.name!r} ({a.dimension}D) and {b.name!r} "
            f"({b.dimension}D) have different dimensions"
        )
    for h in (a, b):
        if not (np.isfinite(h.position).all() and np.isfinite(h.rotation).all()):
            raise GeometryError(
                f"signed_distance: hull {h.name!r} is placed at a non-finite position or "
                f"rotation ({h.position.tolist()})"
            )
    if not (a.coal_reliable and b.coal_reliable):
        return signed_distance_exact(a, b)
    d = a.vertices.shape[1]
    q = _QUERY or _query()
    res = q.result
    res.clear()  # a reused result otherwise returns stale values
    try:
        dist = q.distance(
            a.coal_geometry(),
            a.coal_transform(),
            b.coal_geometry(),
            b.coal_transform(),
            q.request,
            res,
        )
    except RuntimeError as exc:
        raise GeometryError(
            f"signed_distance: coal failed on hulls {a.name!r} and {b.name!r}: "
            f"{str(exc).strip()[:300]}"
        ) from None
    # coal's normal is unit length already; negate it to point from b to a.
    return Contact(dist, res.getNearestPoint1()[:d], res.getNearestPoint2()[:d], -res.normal[:d])


def signed_distance_exact(a: ConvexHull, b: ConvexHull) -> Contact:
    """:func:`signed_distance` through the exact kernel, for any pair of placed hulls.

    ``A + x`` meets ``B`` iff ``x ∈ C = B ⊕ (−A₀)`` (A₀: a at the origin, its rotation kept), so
    ``sd(a, b)`` is the signed distance of a's position to C (:class:`TranslationalClearance`,
    exact to rounding at every scale). The closest point of C's boundary is a convex
    combination ``Σ λ_k (b_k − a_k)`` of C's vertices; ``Σ λ_k b_k`` and ``a.position + Σ λ_k
    a_k`` are then a pair of witness points on b and a.
    """
    # The kernel's tolerances are absolute (~1e-12 m): solve the pair in a frame centred on b
    # and scaled by a power of two (exact in floating point) to unit size, then scale back.
    origin = b.position
    s = 2.0 ** round(math.log2(max(a.diameter, b.diameter)))
    if is_curved(a) or is_curved(b):
        return _ellipse_exact(a, b)
    if isinstance(a, RoundedHull) or isinstance(b, RoundedHull):
        return _rounded_exact(a, b, origin, s)
    a0 = (a.vertices @ a.rotation.T) / s  # (n_a, d) a at the origin, scaled
    bw = (b.world_vertices - origin) / s  # (n_b, d)
    kernel = TranslationalClearance(ConvexHull(a0, name=a.name), [ConvexHull(bw, name=b.name)])
    x = (a.position - origin) / s
    dist_arr, normal_arr = kernel(x[None, :])
    dist, normal = float(dist_arr[0, 0]), normal_arr[0, 0]
    c = kernel.minkowski[0]
    closest = x - dist * normal  # on C's boundary: outside along x − p, inside along the facet
    weights, idx = _barycentric(c, closest)
    pairs = _vertex_pairs(c.vertices, kernel.obstacles[0].vertices, kernel.robot.vertices)
    point_b = weights @ kernel.obstacles[0].vertices[pairs[idx, 0]] * s + origin
    point_a = (x + weights @ kernel.robot.vertices[pairs[idx, 1]]) * s + origin
    return Contact(dist * s, point_a, point_b, np.asarray(normal, dtype=np.float64))


def _ellipse_exact(a: ConvexHull, b: ConvexHull) -> Contact:
    """:func:`signed_distance_exact` for a pair with a curved shape (a 2D ellipse, one or
    both; a 3D ellipsoid or exact cylinder): the exact terms of
    :func:`~lyapunov_policy.scene.ellipse.exact_terms` (a's position against ``b ⊕ (−a)``,
    a's frame at its position); the witness on b is b's support point along the normal."""
    ra = a.at(np.zeros(a.dimension))  # a's frame at the origin: its shape relative to it
    dist_arr, normal_arr = exact_terms(ra, b).evaluate(a.position[None, :])
    dist, normal = float(dist_arr[0]), np.asarray(normal_arr[0], dtype=np.float64)
    point_b = support_point(b, normal)
    return Contact(dist, point_b + dist * normal, point_b, normal)


def support_point(hull: ConvexHull, direction: FloatArray) -> FloatArray:
    """(d,) a world point of ``hull`` extreme along ``direction`` (d,): an ellipse's unique
    one, a rounded hull's core point plus the ball's, a polytope's first extreme vertex."""
    n = np.asarray(direction, dtype=np.float64)
    if isinstance(hull, EllipseHull | SolidHull):
        w = hull.matrix.T @ n
        out = hull.world_centre + hull.matrix @ w / max(float(np.linalg.norm(w)), 1e-300)
        if isinstance(hull, SolidHull):  # the axis segment ±l·a
            out = out + hull.half_height * float(np.sign(n @ hull.axis)) * hull.axis
        return out
    pts = core_of(hull) @ hull.rotation.T + hull.position
    out = pts[int(np.argmax(pts @ n))]
    return out + radius_of(hull) * n / max(float(np.linalg.norm(n)), 1e-300)


def _rounded_exact(a: ConvexHull, b: ConvexHull, origin: FloatArray, s: float) -> Contact:
    """:func:`signed_distance_exact` for a pair with a rounded shape: the distance and normal
    from the exact kernel on the cores (scaled like the polytope case); the witness point on
    b is b's support point along the normal (unique for a circle or sphere; on a flat side,
    the support point nearest a's core) and a's lies ``distance`` along the normal from it."""

    def scaled(h: ConvexHull, shift: FloatArray, world: bool) -> ConvexHull:
        pts = core_of(h) @ h.rotation.T + (h.position - shift if world else 0.0)
        if isinstance(h, RoundedHull):
            return RoundedHull.of_core(pts / s, radius_of(h) / s, name=h.name)
        return ConvexHull(pts / s, name=h.name)

    kernel = TranslationalClearance(scaled(a, origin, False), [scaled(b, origin, True)])
    x = (a.position - origin) / s
    dist_arr, normal_arr = kernel(x[None, :])
    dist, normal = float(dist_arr[0, 0]) * s, np.asarray(normal_arr[0, 0], dtype=np.float64)
    core_b = core_of(b) @ b.rotation.T + b.position
    heights = core_b @ normal
    near = core_b[heights >= heights.max() - 1e-12 * max(1.0, float(np.abs(core_b).max()))]
    a_centre = (core_of(a) @ a.rotation.T + a.position).mean(axis=0)
    pick = near[int(np.argmin(np.linalg.norm(near - a_centre, axis=1)))]
    point_b = pick + radius_of(b) * normal
    return Contact(dist, point_b + dist * normal, point_b, normal)


def _vertex_pairs(c_vertices: FloatArray, b: FloatArray, a0: FloatArray) -> NDArray[np.intp]:
    """(n_c, 2) indices (i, j) with ``c_vertices[k] == b[i] − a0[j]`` (the same float values:
    C's vertices are rows of that difference array)."""
    diff = b[:, None, :] - a0[None, :, :]  # (n_b, n_a, d)
    flat = diff.reshape(-1, diff.shape[-1])
    lookup = {row.tobytes(): k for k, row in enumerate(flat)}
    ks = np.array([lookup[v.tobytes()] for v in np.ascontiguousarray(c_vertices)])
    return np.stack([ks // a0.shape[0], ks % a0.shape[0]], axis=1)


def _barycentric(c: ConvexHull, p: FloatArray) -> tuple[FloatArray, NDArray[np.intp]]:
    """Weights and vertex indices of the point of one of C's boundary simplices (edges in 2D,
    triangles in 3D) nearest to ``p`` (a point on C's boundary)."""
    best: tuple[float, FloatArray, NDArray[np.intp]] | None = None
    for simplex in c.simplices:
        w = _closest_on_simplex(c.vertices[simplex], p)
        err = float(np.linalg.norm(w @ c.vertices[simplex] - p))
        if best is None or err < best[0]:
            best = (err, w, simplex)
    assert best is not None  # a hull has at least d + 1 simplices
    return best[1], best[2]


def _closest_on_simplex(v: FloatArray, p: FloatArray) -> FloatArray:
    """Barycentric weights (k,) of the point of simplex ``v`` (k, d), k = 2 or 3, nearest to p."""
    if len(v) == 2:
        e = v[1] - v[0]
        t = float(np.clip((p - v[0]) @ e / max(float(e @ e), 1e-300), 0.0, 1.0))
        return np.array([1.0 - t, t])
    candidates = [_closest_on_simplex(v[[i, j]], p) for i, j in ((0, 1), (1, 2), (0, 2))]
    full = [np.array([w[0], w[1], 0.0]) for w in candidates[:1]]
    full.append(np.array([0.0, candidates[1][0], candidates[1][1]]))
    full.append(np.array([candidates[2][0], 0.0, candidates[2][1]]))
    # The interior: solve the 2x2 normal equations of p ≈ v0 + s (v1 − v0) + t (v2 − v0).
    m = np.stack([v[1] - v[0], v[2] - v[0]], axis=1)  # (3, 2)
    st, *_ = np.linalg.lstsq(m, p - v[0], rcond=None)
    if st[0] >= 0 and st[1] >= 0 and st.sum() <= 1:
        full.append(np.array([1.0 - st.sum(), st[0], st[1]]))
    errs = [float(np.linalg.norm(w @ v - p)) for w in full]
    return full[int(np.argmin(errs))]


def signed_distances_coal(
    robot: ConvexHull, positions: ArrayLike, obstacles: Sequence[ConvexHull]
) -> tuple[FloatArray, FloatArray]:
    """Loop reference for :class:`TranslationalClearance`: coal for every (position, obstacle).

    Returns distances (B, n_obstacles) and normals (B, n_obstacles, d) (obstacle to robot).
    """
    x = np.atleast_2d(real_array(positions, "signed_distances_coal: positions"))
    if x.ndim != 2 or x.shape[1] != robot.dimension or not np.isfinite(x).all():
        raise GeometryError(
            f"signed_distances_coal: positions must be finite, shape (B, {robot.dimension}); "
            f"got shape {x.shape}"
        )
    dist = np.empty((len(x), len(obstacles)))
    normal = np.empty((len(x), len(obstacles), robot.dimension))
    for i, xi in enumerate(x):
        placed = robot.at(xi)
        for j, obs in enumerate(obstacles):
            c = signed_distance(placed, obs)
            dist[i, j] = c.distance
            normal[i, j] = c.normal
    return dist, normal
