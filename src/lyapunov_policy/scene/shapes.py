"""Exact rounded convex shapes: a convex core (point, segment or polytope) grown by a ball.

A :class:`RoundedHull` is ``core ⊕ B(radius)``: a circle (2D) or sphere (3D) is a point core, a
capsule (2D or 3D) a segment core. Its signed distance to any convex shape is exactly the signed
distance of its core minus ``radius``, everywhere (outside, in contact, inside), which is how
every exact consumer handles it: the clearance kernels of :mod:`lyapunov_policy.scene.clearance`
(a per-obstacle radius on the core Minkowski difference), coal (its sphere / capsule / cylinder
primitives, see :meth:`RoundedHull.coal_geometry`) and the trajectory optimiser (the support
function ``max_c n·c + radius·‖n‖``, ``docs/trajopt.md``).

``vertices`` stays meaningful for the consumers that need a polytope (drawing, reference points,
the arm's and the compiled kernels' vertex lists): it is a fine *circumscribed* polygon
(polyhedron) of the exact shape, so it contains the shape and lies within
``radius·(1/cos(π/64) − 1) ≈ 1.2e-3·radius`` (2D; 3D: :data:`OUTLINE_EXCESS_3D`) of it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy import limits
from lyapunov_policy.errors import GeometryError
from lyapunov_policy.scene.hull import ConvexHull, prism_half_height, real_array

FloatArray = NDArray[np.float64]

#: Sides of the circumscribed polygon that outlines a 2D ball.
OUTLINE_SIDES = 64
#: Subdivisions of the icosahedron that outlines a 3D ball (162 vertices).
_ICOSPHERE_LEVEL = 2


@lru_cache(maxsize=2)
def ball_outline(d: int) -> FloatArray:
    """(k, d) vertices of a polygon (2D) / polyhedron (3D) that circumscribes the unit ball:
    every facet is at distance >= 1 from the origin, so the hull contains the ball."""
    if d == 2:
        a = (np.arange(OUTLINE_SIDES) + 0.5) * (2.0 * np.pi / OUTLINE_SIDES)
        r = 1.0 / np.cos(np.pi / OUTLINE_SIDES)
        return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
    from scipy.spatial import ConvexHull as _Qhull

    g = (1.0 + 5.0**0.5) / 2.0
    pts = np.array(
        [
            [-1, g, 0], [1, g, 0], [-1, -g, 0], [1, -g, 0], [0, -1, g], [0, 1, g],
            [0, -1, -g], [0, 1, -g], [g, 0, -1], [g, 0, 1], [-g, 0, -1], [-g, 0, 1],
        ],
        dtype=np.float64,
    )  # fmt: skip
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    for _ in range(_ICOSPHERE_LEVEL):
        tri = _Qhull(pts).simplices
        mids = np.vstack([(pts[tri[:, i]] + pts[tri[:, (i + 1) % 3]]) / 2 for i in range(3)])
        pts = np.unique(np.round(np.vstack([pts, mids]), 15), axis=0)
        pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    eq = _Qhull(pts).equations
    return pts / float(np.min(-eq[:, 3]))  # the nearest facet at distance 1


def _outline(core: FloatArray, radius: float, name: str) -> FloatArray:
    d = core.shape[1]
    pts = (core[:, None, :] + radius * ball_outline(d)[None, :, :]).reshape(-1, d)
    return ConvexHull.of_points(pts, name=name).vertices


def _check_core(core: ArrayLike, radius: float, name: str, what: str) -> tuple[FloatArray, float]:
    pts = real_array(core, f"{what} {name!r}: core")
    if pts.ndim != 2 or pts.shape[1] not in (2, 3) or len(pts) < 1:
        raise GeometryError(f"{what} {name!r}: core points must have shape (k, 2) or (k, 3)")
    r = float(radius)
    if not (np.all(np.isfinite(pts)) and np.isfinite(r)):
        raise GeometryError(f"{what} {name!r}: centre, end points and radius must be finite")
    if r <= 0:
        raise GeometryError(f"{what} {name!r}: radius must be > 0, got {r!r}")
    magnitude = float(np.abs(pts).max()) if pts.size else 0.0
    if r < limits.MIN_COORDINATE_WIDTH * magnitude:
        raise GeometryError(
            f"{what} {name!r}: radius {r:.3g} m is too small for its coordinates of "
            f"{magnitude:.3g} m (below the limit of {limits.MIN_COORDINATE_WIDTH:g} of them: "
            "float64 cannot resolve it)"
        )
    return pts, r


@dataclass(frozen=True, eq=False)
class RoundedHull(ConvexHull):
    """``core ⊕ B(radius)``: a convex core (hull frame, k points: 1 = circle/sphere, 2 =
    capsule, more = a rounded polytope) grown by a ball of ``radius`` m.

    ``vertices`` is the circumscribed outline (see the module docstring); ``core`` and
    ``radius`` are the exact shape, used by every exact consumer. Build with
    :meth:`circle`, :meth:`sphere`, :meth:`capsule` or :meth:`of_core`.
    """

    core: FloatArray = field(default_factory=lambda: np.zeros((0, 0)))  # (k, d), hull frame
    radius: float = 0.0  # m

    def __post_init__(self) -> None:
        core, r = _check_core(self.core, self.radius, self.name, "shape")
        object.__setattr__(self, "core", core)
        object.__setattr__(self, "radius", r)
        super().__post_init__()

    @classmethod
    def of_core(
        cls, core: ArrayLike, radius: float, name: str = "", reference: ArrayLike | None = None
    ) -> RoundedHull:
        """``core ⊕ B(radius)`` with its outline; the core may be degenerate (a point, a
        segment, a flat polygon)."""
        pts, r = _check_core(core, radius, name, "shape")
        ref = pts.mean(axis=0) if reference is None else np.asarray(reference, dtype=np.float64)
        return cls(_outline(pts, r, name), name=name, reference=ref, core=pts, radius=r)

    @classmethod
    def circle(cls, center: ArrayLike, radius: float, name: str = "") -> RoundedHull:
        """A 2D disc of ``radius`` m around ``center`` (2,), world frame."""
        c = real_array(center, f"circle {name!r}: center").ravel()
        if c.size != 2:
            raise GeometryError(f"circle {name!r}: center must have 2 entries, got {c.size}")
        _check_core(c[None], radius, name, "circle")
        return cls.of_core(c[None], radius, name)

    @classmethod
    def sphere(cls, center: ArrayLike, radius: float, name: str = "") -> RoundedHull:
        """A 3D ball of ``radius`` m around ``center`` (3,), world frame."""
        c = real_array(center, f"sphere {name!r}: center").ravel()
        if c.size != 3:
            raise GeometryError(f"sphere {name!r}: center must have 3 entries, got {c.size}")
        _check_core(c[None], radius, name, "sphere")
        return cls.of_core(c[None], radius, name)

    @classmethod
    def capsule(
        cls, start: ArrayLike, end: ArrayLike, radius: float, name: str = ""
    ) -> RoundedHull:
        """The points within ``radius`` m of the segment ``start``–``end`` (2D or 3D, world
        frame); equal ends give a circle / sphere."""
        a = real_array(start, f"capsule {name!r}: start").ravel()
        b = real_array(end, f"capsule {name!r}: end").ravel()
        if a.size not in (2, 3) or b.size != a.size:
            raise GeometryError(f"capsule {name!r}: start and end must both have 2 or 3 entries")
        core = np.stack([a, b])
        _check_core(core, radius, name, "capsule")
        if np.array_equal(a, b):
            core = core[:1]
        return cls.of_core(core, radius, name)

    def with_reference(self, name: str, reference: ArrayLike) -> RoundedHull:
        """The same shape under ``name`` with another ``reference`` point (hull frame)."""
        ref = np.asarray(reference, dtype=np.float64)
        return RoundedHull(
            self.vertices, name=name, reference=ref, core=self.core, radius=self.radius
        )

    # -- exact queries ------------------------------------------------------------------------
    @property
    def world_core(self) -> FloatArray:
        """(k, d) core points in the world frame."""
        return self.core @ self.rotation.T + self.position

    def contains(self, points: ArrayLike, margin: float = 0.0) -> NDArray[np.bool_]:
        """(B,) whether world points (B, d) lie inside the exact shape grown by ``margin``
        (exact for point and segment cores; the outline's facets for larger cores)."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        if len(self.core) > 2:
            return super().contains(p, margin)
        local = (p - self.position) @ self.rotation
        return core_distance(self.core, local) <= self.radius + margin

    def support(self, directions: ArrayLike) -> FloatArray:
        """(B,) support function h(n) = max over the shape of n·p for world directions (B, d)."""
        n = np.atleast_2d(np.asarray(directions, dtype=np.float64))
        return np.max(n @ self.world_core.T, axis=1) + self.radius * np.linalg.norm(n, axis=1)

    @property
    def diameter_of_core(self) -> float:
        """Length of a segment core (largest core point distance), m."""
        return float(np.linalg.norm(self.core[-1] - self.core[0]))

    def boundary(self, count: int = 256) -> FloatArray:
        """(count, 2) points on the exact boundary of a 2D shape, world frame, counter-
        clockwise (for drawing: the support point of each of ``count`` directions)."""
        if self.dimension != 2:
            raise GeometryError(f"shape {self.name!r}: boundary() draws 2D shapes")
        a = np.arange(count) * (2.0 * np.pi / count)
        u = np.stack([np.cos(a), np.sin(a)], axis=1)  # (count, 2) world directions
        core = self.world_core
        return core[np.argmax(u @ core.T, axis=1)] + self.radius * u

    # -- coal ------------------------------------------------------------------------------
    def check_coal_limits(self) -> None:
        """Always fine: coal gets a primitive (sphere, capsule, cylinder), not the outline."""

    def coal_geometry(self) -> Any:
        """Coal's exact primitive: a sphere (point core) or a capsule (segment core). A 2D
        shape is its primitive in the plane z = 0: against the z-prisms of 2D hulls (and other
        2D primitives) its distance and penetration are the planar ones (more accurate than a
        cylinder prism, whose EPA stops at ~1e-5 m)."""
        geom = self._coal.get("geometry")
        if geom is None:
            import coal

            k, r = len(self.core), self.radius
            if self.dimension == 2 and k <= 2:
                length = float(np.linalg.norm(self.core[-1] - self.core[0]))
                geom = coal.Box(length, 0.0, 2.0 * prism_half_height(self.diameter))
                geom.setSweptSphereRadius(r)
            elif k == 1:
                geom = coal.Sphere(r)
            elif k == 2:
                geom = coal.Capsule(r, float(np.linalg.norm(self.core[1] - self.core[0])))
            else:
                raise GeometryError(
                    f"shape {self.name!r}: coal is given point and segment cores only "
                    f"(this core has {k} points)"
                )
            self._coal["geometry"] = geom
        return geom

    def coal_transform(self) -> Any:
        """The coal pose of the primitive: the placement composed with the core's own frame
        (centre at the core's midpoint, a capsule's axis along its local z)."""
        tf = self._transform
        if tf is None:
            import coal

            d = self.dimension
            rot = np.eye(3)
            rot[:d, :d] = self.rotation
            centre = np.zeros(3)
            centre[:d] = self.rotation @ self.core.mean(axis=0) + self.position
            local = np.eye(3)
            if len(self.core) == 2 and d == 3:
                local = _frame_with_axis((self.core[1] - self.core[0]) / self.diameter_of_core)
            elif len(self.core) == 2:
                u = (self.core[1] - self.core[0]) / self.diameter_of_core
                local = np.array([[u[0], -u[1], 0.0], [u[1], u[0], 0.0], [0.0, 0.0, 1.0]])
            tf = coal.Transform3s()
            tf.setTranslation(centre)
            tf.setRotation(np.ascontiguousarray(rot @ local))
            object.__setattr__(self, "_transform", tf)
        return tf


def _frame_with_axis(u: FloatArray) -> FloatArray:
    """A rotation (3, 3) whose third column is the unit vector u."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, u)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(u, x), u])


def core_distance(core: FloatArray, points: FloatArray) -> FloatArray:
    """(B,) Euclidean distance of points (B, d) to a point or segment ``core`` (1 or 2, d)."""
    a = core[0]
    if len(core) == 1:
        return np.linalg.norm(points - a, axis=1)
    e = core[1] - a
    t = np.clip((points - a) @ e / max(float(e @ e), 1e-300), 0.0, 1.0)
    return np.linalg.norm(points - a - t[:, None] * e, axis=1)


def outline(hull: ConvexHull) -> FloatArray:
    """(n, 2) world points that draw a 2D hull: a polygon's vertices, a curved shape's exact
    boundary (:meth:`RoundedHull.boundary`, ``EllipseHull.boundary``)."""
    boundary = getattr(hull, "boundary", None)
    return boundary() if boundary is not None else hull.world_vertices


def radius_of(hull: ConvexHull) -> float:
    """The ball radius of a rounded hull (m), 0 for a polytope."""
    return hull.radius if isinstance(hull, RoundedHull) else 0.0


def core_of(hull: ConvexHull) -> FloatArray:
    """(k, d) core points in the hull frame: a rounded hull's core, a polytope's vertices."""
    return hull.core if isinstance(hull, RoundedHull) else hull.vertices


#: Largest excess of the 3D outline over the unit ball (its farthest vertex).
OUTLINE_EXCESS_3D = float(np.linalg.norm(ball_outline(3), axis=1).max() - 1.0)

__all__ = [
    "OUTLINE_SIDES",
    "RoundedHull",
    "ball_outline",
    "core_distance",
    "core_of",
    "outline",
    "radius_of",
]
