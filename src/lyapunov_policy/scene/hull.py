"""Convex hulls placed in the world: validation, boxes, cylinders, point checks, coal shapes.

A :class:`ConvexHull` is a convex polygon (2D) or polyhedron (3D) given by its vertices in its
own frame plus a world pose. 2D hulls are handed to coal as prisms over ``z ∈ [−h, h]``
(:data:`PRISM_HALF_HEIGHT`); ``h`` is large compared with the scene so that EPA never prefers
the z axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import ConvexHull as _QhullHull
from scipy.spatial import QhullError

from lyapunov_policy.errors import GeometryError

FloatArray = NDArray[np.float64]

#: Half-height of the prism a 2D hull is extruded to for coal, in scene units (metres).
PRISM_HALF_HEIGHT = 10.0
#: Relative tolerance for "this vertex lies strictly inside the hull" (non-convex input).
_INTERIOR_TOL = 1e-9


def _as_points(vertices: ArrayLike, name: str) -> FloatArray:
    try:
        pts = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError) as exc:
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
    return pts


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
        pos = np.asarray(self.position, dtype=np.float64)
        object.__setattr__(self, "position", np.zeros(d) if pos.size == 0 else pos.reshape(d))
        rot = np.asarray(self.rotation, dtype=np.float64)
        object.__setattr__(self, "rotation", np.eye(d) if rot.size == 0 else rot.reshape(d, d))
        ref = np.asarray(self.reference, dtype=np.float64)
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
        new = object.__new__(ConvexHull)
        attrs = new.__dict__
        attrs.update(self.__dict__)
        d = self.vertices.shape[1]
        attrs["position"] = np.asarray(position, dtype=np.float64).reshape(d)
        attrs["_transform"] = None
        if rotation is not None:
            rot = np.asarray(rotation, dtype=np.float64).reshape(d, d)
            attrs["rotation"] = rot
            attrs["_unrotated"] = bool(np.array_equal(rot, np.eye(d)))
        return new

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
    def coal_geometry(self) -> Any:
        """The coal ``Convex`` for this hull (built once, from an explicit triangulation: coal's
        own ``Convex.convexHull`` crashes on degenerate input, which the constructor rejects)."""
        geom = self._coal.get("geometry")
        if geom is None:
            import coal

            pts = self.vertices
            if self.dimension == 2:
                n = len(pts)
                pts = np.vstack(
                    [
                        np.column_stack([pts, np.full(n, -PRISM_HALF_HEIGHT)]),
                        np.column_stack([pts, np.full(n, PRISM_HALF_HEIGHT)]),
                    ]
                )
            tri = _QhullHull(pts).simplices
            verts = coal.StdVec_Vec3s()
            for v in pts:
                verts.append(np.ascontiguousarray(v, dtype=np.float64))
            tris = coal.StdVec_Triangle()
            for s in tri:
                tris.append(coal.Triangle(int(s[0]), int(s[1]), int(s[2])))
            geom = coal.Convex(verts, tris)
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
