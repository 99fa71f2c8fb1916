"""Convex hulls placed in the world: validation, boxes, cylinders, point checks, coal shapes.

A :class:`ConvexHull` is a convex polygon (2D) or polyhedron (3D) given by its vertices in its
own frame plus a world pose. 2D hulls are handed to coal as prisms over ``z ∈ [−h, h]``
(:func:`prism_half_height`: :data:`PRISM_HALF_HEIGHT` for hulls of ordinary size, scaled with
the hull outside it); ``h`` is large compared with the hull so that EPA never prefers the z axis,
and small enough that Qhull and coal can still resolve the hull's width beside it.

Construction refuses what coal and Qhull cannot handle (``docs/limits.md``): too many vertices,
a vertex with more neighbours than coal's ``Convex`` stores, slivers thinner than float64 can
resolve at the hull's coordinates. Coal's own failures surface as :class:`GeometryError` naming
the hull.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import ConvexHull as _QhullHull
from scipy.spatial import QhullError
from scipy.spatial.distance import pdist

from lyapunov_policy import limits
from lyapunov_policy.errors import GeometryError

FloatArray = NDArray[np.float64]

#: Half-height of the prism a 2D hull of ordinary size (diameter 1 mm to 10 m) is extruded to
#: for coal, in scene units (metres); :func:`prism_half_height` scales it outside that range.
PRISM_HALF_HEIGHT = 10.0
#: Relative tolerance for "this vertex lies strictly inside the hull" (non-convex input).
_INTERIOR_TOL = 1e-9


def prism_half_height(diameter: float) -> float:
    """Half-height (m) of the coal prism of a 2D hull of ``diameter`` (m): 10 m for ordinary
    hulls, the diameter itself above 10 m (so that z never wins EPA on huge hulls) and 1e4 times
    the diameter below 1 mm (so that Qhull still resolves the hull beside the prism's height)."""
    return max(min(PRISM_HALF_HEIGHT, 1e4 * diameter), diameter)


def real_array(value: ArrayLike, what: str) -> FloatArray:
    """``value`` as a float64 array; GeometryError for complex, boolean or non-numeric input
    (NumPy would drop an imaginary part silently)."""
    raw = np.asarray(value)
    if raw.dtype.kind not in "iuf":
        kind = {"c": "complex", "b": "boolean"}.get(raw.dtype.kind, f"not numeric ({raw.dtype})")
        raise GeometryError(f"{what} must be real numbers, got {kind} values")
    return raw.astype(np.float64, copy=False)


def _as_points(vertices: ArrayLike, name: str) -> FloatArray:
    try:
        pts = real_array(vertices, f"hull {name!r}: vertices")
    except (TypeError, ValueError) as exc:
        if isinstance(exc, GeometryError):
            raise
        raise GeometryError(f"hull {name!r}: vertices are not a numeric array ({exc})") from None
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise GeometryError(
            f"hull {name!r}: vertices must have shape (n, 2) or (n, 3), got {pts.shape}"
        )
    if not np.all(np.isfinite(pts)):
        raise GeometryError(f"hull {name!r}: vertices contain NaN or infinite values")
    d = pts.shape[1]
    if pts.shape[0] < d + 1:
        raise GeometryError(
            f"hull {name!r}: a {d}D hull needs at least {d + 1} vertices, got {pts.shape[0]}"
        )
    if pts.shape[0] > limits.MAX_HULL_POINTS:
        raise GeometryError(
            f"hull {name!r}: {pts.shape[0]} points, more than the limit of "
            f"{limits.MAX_HULL_POINTS} per hull; split the obstacle or simplify it"
        )
    _check_resolvable(pts, name)
    return pts


def _check_resolvable(pts: FloatArray, name: str) -> None:
    """GeometryError for a sliver that float64 cannot resolve at its coordinates: its RMS
    thickness across the best-fitting line (plane) is below MIN_COORDINATE_WIDTH of its largest
    coordinate. Checked before Qhull, which can loop forever on such input."""
    centred = pts - pts.mean(axis=0)
    sigma = np.linalg.svd(centred, compute_uv=False)  # (d,) descending
    thickness = float(sigma[-1]) / np.sqrt(len(pts))
    magnitude = max(float(np.abs(pts).max()), float(sigma[0]) / np.sqrt(len(pts)))
    if magnitude > 0 and thickness < limits.MIN_COORDINATE_WIDTH * magnitude:
        kind = "collinear" if pts.shape[1] == 2 else "coplanar"
        raise GeometryError(
            f"hull {name!r}: the vertices are degenerate ({kind} or a sliver): about "
            f"{thickness:.3g} m thick at coordinates of {magnitude:.3g} m, below the limit of "
            f"{limits.MIN_COORDINATE_WIDTH:g} of them (float64 cannot resolve it)"
        )


def rotation_matrix(angles: ArrayLike, dimension: int) -> FloatArray:
    """Rotation matrix from an angle (2D, rad) or roll-pitch-yaw (3D, rad, R = Rz Ry Rx)."""
    a = np.atleast_1d(np.asarray(angles, dtype=np.float64))
    if dimension == 2:
        if a.size != 1:
            raise GeometryError(f"a 2D rotation takes one angle, got {a.size}")
        c, s = np.cos(a[0]), np.sin(a[0])
        return np.array([[c, -s], [s, c]])
    if a.size != 3:
        raise GeometryError(f"a 3D rotation takes roll, pitch, yaw, got {a.size} values")
    r, p, y = a
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


@dataclass(frozen=True, eq=False)
class ConvexHull:
    """A convex polygon (2D) or polyhedron (3D) given by its vertices, placed in the world.

    ``vertices`` are in the hull's own frame; the world pose is ``position`` (d,) and
    ``rotation`` (d, d). The reference point used by the obstacle-avoidance distance function
    is ``reference`` (hull frame; the centroid of the vertices unless given).

    Construction validates the input: finite values, at least d+1 points, not collinear /
    coplanar (zero area or volume), and convex (no vertex strictly inside the hull of the
    others). Points on an edge are dropped silently.
    """

    vertices: FloatArray  # (n, d) extreme points only, hull frame
    name: str = ""
    position: FloatArray = field(default_factory=lambda: np.zeros(0))  # (d,), world frame
    rotation: FloatArray = field(default_factory=lambda: np.zeros((0, 0)))  # (d, d)
    reference: FloatArray = field(default_factory=lambda: np.zeros(0))  # (d,), hull frame
    # Derived, filled in __post_init__ (hull frame): facet normals/offsets, n·x <= offset inside.
    facet_normals: FloatArray = field(init=False, repr=False)  # (m, d)
    facet_offsets: FloatArray = field(init=False, repr=False)  # (m,)
    simplices: NDArray[np.intp] = field(init=False, repr=False)  # (m, d) vertex indices
    _coal: dict[str, Any] = field(init=False, repr=False, compare=False)  # shared by .at()
    _transform: Any = field(init=False, repr=False, compare=False)  # this placement's coal pose
    _unrotated: bool = field(init=False, repr=False, compare=False)  # rotation is the identity

    def __post_init__(self) -> None:
        pts = _as_points(self.vertices, self.name)
        d = pts.shape[1]
        try:
            qh = _QhullHull(pts)
        except QhullError:
            kind = "collinear" if d == 2 else "coplanar"
            raise GeometryError(
                f"hull {self.name!r}: the vertices are degenerate ({kind}: zero "
                f"{'area' if d == 2 else 'volume'})"
            ) from None
        scale = float(np.max(np.ptp(pts, axis=0)))
        if qh.volume <= (1e-12 * scale**d):
            raise GeometryError(f"hull {self.name!r}: the hull has (numerically) zero volume")
        outside = np.setdiff1d(np.arange(len(pts)), qh.vertices)
        if outside.size:
            # Vertices that are not extreme points: on an edge/facet is fine, strictly inside
            # means the polygon the user described is not convex.
            depth = -(pts[outside] @ qh.equations[:, :d].T + qh.equations[:, d]).max(axis=1)
            inner = outside[depth > _INTERIOR_TOL * max(scale, 1.0)]
            if inner.size:
                raise GeometryError(
                    f"hull {self.name!r}: vertex {int(inner[0])} {pts[inner[0]].tolist()} lies "
                    "inside the hull of the others, so the shape is not convex; describe a "
                    "non-convex obstacle as several convex hulls"
                )
        hull_pts = pts[qh.vertices]  # 2D: counter-clockwise order
        qh2 = _QhullHull(hull_pts)
        object.__setattr__(self, "vertices", hull_pts)
        object.__setattr__(self, "facet_normals", qh2.equations[:, :d].copy())
        object.__setattr__(self, "facet_offsets", -qh2.equations[:, d].copy())
        object.__setattr__(self, "simplices", qh2.simplices.copy())
        pos = real_array(self.position, f"hull {self.name!r}: position")
        object.__setattr__(self, "position", np.zeros(d) if pos.size == 0 else pos.reshape(d))
        rot = real_array(self.rotation, f"hull {self.name!r}: rotation")
        object.__setattr__(self, "rotation", np.eye(d) if rot.size == 0 else rot.reshape(d, d))
        ref = real_array(self.reference, f"hull {self.name!r}: reference")
        object.__setattr__(
            self, "reference", hull_pts.mean(axis=0) if ref.size == 0 else ref.reshape(d)
        )
        if not (np.all(np.isfinite(self.position)) and np.all(np.isfinite(self.rotation))):
            raise GeometryError(f"hull {self.name!r}: position or rotation is not finite")
        object.__setattr__(self, "_coal", {})
        object.__setattr__(self, "_transform", None)
        object.__setattr__(self, "_unrotated", bool(np.array_equal(self.rotation, np.eye(d))))

    # -- construction helpers -------------------------------------------------------------
    @classmethod
    def of_points(cls, points: ArrayLike, name: str = "") -> ConvexHull:
        """The convex hull of a point cloud (interior points allowed and discarded)."""
        pts = _as_points(points, name)
        try:
            extreme = pts[_QhullHull(pts).vertices]
        except QhullError:
            raise GeometryError(f"hull {name!r}: the points are degenerate (zero volume)") from None
        return cls(extreme, name=name)

    @classmethod
    def box(
        cls,
        center: ArrayLike,
        size: ArrayLike,
        angle: ArrayLike = 0.0,
        name: str = "",
    ) -> ConvexHull:
        """An axis-aligned box of full side lengths ``size`` rotated by ``angle`` (2D: rad;
        3D: roll, pitch, yaw), centred on ``center``; vertices are expressed in the world."""
        c = np.asarray(center, dtype=np.float64).ravel()
        s = np.asarray(size, dtype=np.float64).ravel()
        d = c.size
        if d not in (2, 3) or s.size != d:
            raise GeometryError(f"box {name!r}: center and size must both have 2 or 3 entries")
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(s))):
            raise GeometryError(f"box {name!r}: center or size is not finite")
        if np.any(s <= 0):
            raise GeometryError(f"box {name!r}: every side length must be > 0, got {s.tolist()}")
        corners = np.array(np.meshgrid(*[[-0.5, 0.5]] * d, indexing="ij")).reshape(d, -1).T
        if d == 3 and np.size(angle) == 1:
            if float(np.asarray(angle)) != 0.0:
                raise GeometryError(f"box {name!r}: a 3D box takes rpy = [roll, pitch, yaw]")
            angle = np.zeros(3)
        rot = rotation_matrix(angle, d)
        return cls((corners * s) @ rot.T + c, name=name)

    @classmethod
    def cylinder(
        cls,
        center: ArrayLike,
        radius: float,
        height: float,
        sides: int = 32,
        name: str = "",
    ) -> ConvexHull:
        """An upright cylinder (axis along z) as the regular ``sides``-gon prism around it: the
        polygon's edges touch the circle of ``radius``, so the hull contains the cylinder
        (vertices at radius / cos(π / sides)); vertices are expressed in the world."""
        c = np.asarray(center, dtype=np.float64).ravel()
        if c.size != 3 or not np.all(np.isfinite(c)):
            raise GeometryError(f"cylinder {name!r}: center must be 3 finite numbers")
        if not (np.isfinite(radius) and radius > 0 and np.isfinite(height) and height > 0):
            raise GeometryError(
                f"cylinder {name!r}: radius and height must be > 0, got {radius}, {height}"
            )
        if int(sides) != sides or sides < 3:
            raise GeometryError(f"cylinder {name!r}: sides must be an integer >= 3, got {sides}")
        if sides > limits.MAX_CYLINDER_SIDES:
            raise GeometryError(
                f"cylinder {name!r}: {sides} sides, more than the limit of "
                f"{limits.MAX_CYLINDER_SIDES} (coal's Convex stores at most "
                f"{limits.MAX_VERTEX_NEIGHBORS} neighbours per vertex of a cap)"
            )
        k = int(sides)
        a = (np.arange(k) + 0.5) * (2.0 * np.pi / k)
        r = radius / np.cos(np.pi / k)
        ring = np.stack([r * np.cos(a), r * np.sin(a)], 1)
        lo = np.column_stack([ring, np.full(k, -height / 2)])
        hi = np.column_stack([ring, np.full(k, height / 2)])
        return cls(np.vstack([lo, hi]) + c, name=name)

    def at(self, position: ArrayLike, rotation: ArrayLike | None = None) -> ConvexHull:
        """The same hull placed at ``position`` (and ``rotation``); shares the coal geometry.

        Cheap (a shallow copy): it is called once per query in control loops.
        """
        new = object.__new__(type(self))
        attrs = new.__dict__
        attrs.update(self.__dict__)
        d = self.vertices.shape[1]
        attrs["position"] = real_array(position, f"hull {self.name!r}: position").reshape(d)
        attrs["_transform"] = None
        if rotation is not None:
            rot = real_array(rotation, f"hull {self.name!r}: rotation").reshape(d, d)
            attrs["rotation"] = rot
            attrs["_unrotated"] = bool(np.array_equal(rot, np.eye(d)))
        return new

    def with_reference(self, name: str, reference: ArrayLike) -> ConvexHull:
        """The same shape (hull frame, unplaced) under ``name`` with another ``reference``."""
        return ConvexHull(self.vertices, name=name, reference=np.asarray(reference, dtype=float))

    # -- properties -------------------------------------------------------------------------
    @property
    def dimension(self) -> int:
        return int(self.vertices.shape[1])

    @property
    def world_vertices(self) -> FloatArray:
        """(n, d) vertices in the world frame."""
        return self.vertices @ self.rotation.T + self.position

    @property
    def world_reference(self) -> FloatArray:
        """(d,) reference point in the world frame."""
        return self.rotation @ self.reference + self.position

    def contains(self, points: ArrayLike, margin: float = 0.0) -> NDArray[np.bool_]:
        """(B,) whether world points (B, d) lie inside the hull grown by ``margin``."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        local = (p - self.position) @ self.rotation
        return np.all(local @ self.facet_normals.T <= self.facet_offsets + margin, axis=1)

    # -- coal -----------------------------------------------------------------------------
    @property
    def diameter(self) -> float:
        """Largest vertex-to-vertex distance, m (computed once, shared by :meth:`at`)."""
        value = self._coal.get("diameter")
        if value is None:
            value = self._coal["diameter"] = float(pdist(self.vertices).max())
        return float(value)

    @property
    def width(self) -> float:
        """Smallest extent across a facet normal, m (the exact width in 2D, an upper bound of
        it in 3D; computed once, shared by :meth:`at`)."""
        value = self._coal.get("width")
        if value is None:
            extent = self.vertices @ self.facet_normals.T  # (n, m) n·v per facet
            value = self._coal["width"] = float(np.min(extent.max(axis=0) - extent.min(axis=0)))
        return float(value)

    def check_coal_limits(self) -> None:
        """GeometryError unless coal's ``Convex`` can hold this hull: a 2D polygon of at most
        MAX_POLYGON_VERTICES vertices, a 3D triangulation whose vertices have at most
        MAX_VERTEX_NEIGHBORS neighbours (scene files are checked with this on loading)."""
        if self.dimension == 2 and len(self.vertices) > limits.MAX_POLYGON_VERTICES:
            raise GeometryError(
                f"hull {self.name!r}: a polygon of {len(self.vertices)} vertices, more than the "
                f"limit of {limits.MAX_POLYGON_VERTICES} (coal's Convex stores at most "
                f"{limits.MAX_VERTEX_NEIGHBORS} neighbours per vertex of the prism)"
            )
        if self.dimension == 3:
            _check_neighbours(self.simplices, self.name)

    @property
    def coal_reliable(self) -> bool:
        """Whether coal's GJK/EPA answers this hull to its usual accuracy: not tiny (width >=
        COAL_MIN_WIDTH), not a sliver (width / diameter >= COAL_MIN_ASPECT), not huge
        (diameter <= COAL_MAX_DIAMETER). :func:`~lyapunov_policy.scene.distance.signed_distance`
        uses the exact kernel for a pair where either hull is not."""
        return (
            self.width >= limits.COAL_MIN_WIDTH
            and self.width >= limits.COAL_MIN_ASPECT * self.diameter
            and self.diameter <= limits.COAL_MAX_DIAMETER
        )

    def coal_geometry(self) -> Any:
        """The coal ``Convex`` for this hull (built once, from an explicit triangulation: coal's
        own ``Convex.convexHull`` crashes on degenerate input, which the constructor rejects).
        Coal's and Qhull's failures raise GeometryError naming the hull."""
        geom = self._coal.get("geometry")
        if geom is None:
            import coal

            self.check_coal_limits()
            pts = self.vertices
            if self.dimension == 2:
                n = len(pts)
                h = prism_half_height(self.diameter)
                pts = np.vstack(
                    [np.column_stack([pts, np.full(n, -h)]), np.column_stack([pts, np.full(n, h)])]
                )
            try:
                tri = _QhullHull(pts).simplices
                verts = coal.StdVec_Vec3s()
                for v in pts:
                    verts.append(np.ascontiguousarray(v, dtype=np.float64))
                tris = coal.StdVec_Triangle()
                for s in tri:
                    tris.append(coal.Triangle(int(s[0]), int(s[1]), int(s[2])))
                geom = coal.Convex(verts, tris)
            except (QhullError, RuntimeError, ValueError) as exc:
                raise GeometryError(
                    f"hull {self.name!r}: coal cannot build its shape: {str(exc).strip()[:300]}"
                ) from None
            self._coal["geometry"] = geom
        return geom

    def coal_transform(self) -> Any:
        """The coal pose of this placement (built once per placed hull)."""
        tf = self._transform
        if tf is None:
            import coal

            tf = coal.Transform3s()
            if self.vertices.shape[1] == 2:
                t3 = np.zeros(3)
                t3[:2] = self.position
                tf.setTranslation(t3)
                if not self._unrotated:
                    rot = np.eye(3)
                    rot[:2, :2] = self.rotation
                    tf.setRotation(rot)
            else:
                tf.setTranslation(self.position)
                if not self._unrotated:
                    tf.setRotation(np.ascontiguousarray(self.rotation))
            object.__setattr__(self, "_transform", tf)
        return tf


def _check_neighbours(simplices: NDArray[np.intp], name: str) -> None:
    """GeometryError when a vertex of the triangulation has more neighbours than coal's
    ``Convex`` can store (a face of many vertices, e.g. a cylinder cap, is triangulated as a fan
    from one of them)."""
    edges = np.sort(
        np.vstack([simplices[:, [0, 1]], simplices[:, [1, 2]], simplices[:, [2, 0]]]), 1
    )
    degree = int(np.bincount(np.unique(edges, axis=0).ravel()).max())
    if degree > limits.MAX_VERTEX_NEIGHBORS:
        raise GeometryError(
            f"hull {name!r}: a vertex has {degree} neighbours in the triangulation, more than "
            f"coal's limit of {limits.MAX_VERTEX_NEIGHBORS} (a face with too many vertices); "
            "use fewer vertices on that face"
        )
