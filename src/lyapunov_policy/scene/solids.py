"""Exact 3D curved solids: the ellipsoid (:class:`EllipsoidHull`) and the exact cylinder
(:class:`CylinderHull`), for obstacles and for the robot.

Both are ``S = c + E ⊕ L`` with ``E = {A z : ‖z‖ <= 1}``, ``A = R·diag(s)``, and ``L`` a segment
``[−l·a, l·a]`` along the hull frame's z axis ``a = R e_z``:

* the ellipsoid: ``s = (a, b, c)`` its semi-axes, ``l = 0``; support ``h(u) = c·u + ‖Aᵀu‖``;
* the exact cylinder of radius ``r`` and half-height ``l``: ``s = (r, r, 0)`` (a flat disc),
  support ``h(u) = c·u + r‖u − (u·a)a‖ + l|u·a|``.

Their signed distances (to points, to the robot's C-space obstacles) are solved exactly by
:mod:`lyapunov_policy.scene.solid_terms`. ``vertices`` is a circumscribed outline (the unit
ball's icosphere outline of :func:`~lyapunov_policy.scene.shapes.ball_outline` mapped by A; for
the cylinder a 64-gon prism) for the consumers that need a polytope (drawing, the arm's
guards): conservative there. The scene key ``cylinder`` keeps meaning the ``sides``-gon prism
(:meth:`ConvexHull.cylinder`); the exact one is ``exact_cylinder`` (docs/scenes.md#solids).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy import limits
from lyapunov_policy.errors import GeometryError
from lyapunov_policy.scene.ellipse_hull import check_extents
from lyapunov_policy.scene.hull import ConvexHull, real_array, rotation_matrix
from lyapunov_policy.scene.shapes import OUTLINE_SIDES, ball_outline, core_of, radius_of
from lyapunov_policy.scene.solid_terms import SolidTerms

FloatArray = NDArray[np.float64]


def _center(center: ArrayLike, name: str, what: str) -> FloatArray:
    c = real_array(center, f"{what} {name!r}: center").ravel()
    if c.size != 3 or not np.all(np.isfinite(c)):
        raise GeometryError(f"{what} {name!r}: center must be 3 finite numbers")
    return c


def frame_with_axis(axis: ArrayLike, name: str) -> FloatArray:
    """(3, 3) a rotation whose third column is the unit vector along ``axis`` (3,)."""
    a = real_array(axis, f"exact_cylinder {name!r}: axis").ravel()
    norm = float(np.linalg.norm(a)) if a.size == 3 and np.all(np.isfinite(a)) else 0.0
    if norm == 0.0:
        raise GeometryError(f"exact_cylinder {name!r}: axis must be 3 finite numbers, not zero")
    u = a / norm
    helper = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, u)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(u, x), u])


@dataclass(frozen=True, eq=False)
class SolidHull(ConvexHull):
    """``c + E ⊕ L`` (module docstring): ``semi_axes`` s (3,) of E in the hull frame (a flat
    third one for a cylinder's disc), ``half_height`` l of the segment L along the hull frame's
    z axis, the centre ``offset`` (3,) in the hull frame (zero for obstacles, whose centre is
    ``position``; a robot's frame stays at its reference point). Build an
    :class:`EllipsoidHull` or a :class:`CylinderHull`."""

    semi_axes: FloatArray = field(default_factory=lambda: np.zeros(0))  # (3,) m
    half_height: float = 0.0  # m
    offset: FloatArray = field(default_factory=lambda: np.zeros(3))  # (3,) m, hull frame

    kind = "solid"

    def __post_init__(self) -> None:
        s = real_array(self.semi_axes, f"{self.kind} {self.name!r}: semi_axes").ravel()
        off = real_array(self.offset, f"{self.kind} {self.name!r}: offset").ravel()
        if s.size != 3 or off.size != 3 or not np.all(np.isfinite(off)):
            raise GeometryError(f"{self.kind} {self.name!r}: 3 semi-axes and a 3D offset needed")
        object.__setattr__(self, "semi_axes", s)
        object.__setattr__(self, "offset", off)
        object.__setattr__(self, "half_height", float(self.half_height))
        super().__post_init__()

    @property
    def world_centre(self) -> FloatArray:
        """(3,) the centre in the world: ``rotation·offset + position``."""
        return self.rotation @ self.offset + self.position

    @property
    def matrix(self) -> FloatArray:
        """(3, 3) A = rotation·diag(semi_axes), world frame."""
        return self.rotation * self.semi_axes[None, :]

    @property
    def axis(self) -> FloatArray:
        """(3,) the world direction of the hull frame's z axis (a cylinder's axis)."""
        return self.rotation[:, 2].copy()

    def support(self, directions: ArrayLike) -> FloatArray:
        """(B,) h(n) = n·c + ‖Aᵀn‖ + l|n·a| for world directions (B, 3)."""
        n = np.atleast_2d(np.asarray(directions, dtype=np.float64))
        out = n @ self.world_centre + np.linalg.norm(n @ self.matrix, axis=1)
        return out + self.half_height * np.abs(n @ self.axis)

    def local(self, points: ArrayLike) -> FloatArray:
        """(B, 3) world points in the solid's axis frame, its centre at the origin."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        return (p - self.world_centre) @ self.rotation

    def contains(self, points: ArrayLike, margin: float = 0.0) -> NDArray[np.bool_]:
        """(B,) whether world points (B, 3) lie inside the exact solid grown by ``margin``."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        if margin == 0.0:
            return self._inside(self.local(p))
        return point_terms(self).evaluate(p)[0] <= margin

    def _inside(self, z: FloatArray) -> NDArray[np.bool_]:
        """(B,) whether points z (B, 3) of the axis frame lie inside (each subclass's shape)."""
        raise NotImplementedError

    def with_reference(self, name: str, reference: ArrayLike) -> SolidHull:
        """The same solid under ``name`` with another ``reference`` point (hull frame)."""
        return type(self)(
            self.vertices, name=name, position=self.position, rotation=self.rotation,
            reference=np.asarray(reference, dtype=np.float64), semi_axes=self.semi_axes,
            half_height=self.half_height, offset=self.offset,
        )  # fmt: skip

    def as_robot(self) -> SolidHull:
        """The same solid as a robot hull: its frame at the world origin (the reference point),
        its centre in :attr:`offset`, so that ``at(x)`` translates it by x."""
        off = self.rotation.T @ self.world_centre
        return type(self)(
            self.vertices + off - self.offset, name=self.name, position=np.zeros(3),
            rotation=self.rotation, reference=off, semi_axes=self.semi_axes,
            half_height=self.half_height, offset=off,
        )  # fmt: skip

    # -- coal ------------------------------------------------------------------------------
    def check_coal_limits(self) -> None:
        """Always fine: coal gets its primitive (``Ellipsoid``, ``Cylinder``), not the outline."""

    @property
    def coal_reliable(self) -> bool:
        """Whether coal's GJK/EPA answers this solid to its usual accuracy (see
        :attr:`ConvexHull.coal_reliable`; its width is its smallest extent)."""
        sizes = self.extents
        return 2 * sizes.min() >= limits.COAL_MIN_WIDTH and (
            sizes.min() >= limits.COAL_MIN_ASPECT * sizes.max()
        )

    @property
    def extents(self) -> FloatArray:
        """The solid's half-extents along its frame's axes, m (each subclass's shape)."""
        raise NotImplementedError

    def coal_transform(self) -> Any:
        """The coal pose of the primitive: centred on :attr:`world_centre`, turned by
        ``rotation`` (a cylinder's axis along its local z, as coal's ``Cylinder``)."""
        tf = self._transform
        if tf is None:
            import coal

            tf = coal.Transform3s()
            tf.setTranslation(self.world_centre)
            tf.setRotation(np.ascontiguousarray(self.rotation))
            object.__setattr__(self, "_transform", tf)
        return tf


@dataclass(frozen=True, eq=False)
class EllipsoidHull(SolidHull):
    """An exact ellipsoid (semi-axes along the hull frame's axes). Build with :meth:`of`."""

    kind = "ellipsoid"

    @classmethod
    def of(
        cls, center: ArrayLike, semi_axes: ArrayLike, rpy: ArrayLike = (0.0, 0.0, 0.0),
        name: str = "",
    ) -> EllipsoidHull:  # fmt: skip
        """The ellipsoid around ``center`` (3,) with ``semi_axes`` (a, b, c) m along the axes
        of the frame turned by ``rpy`` (roll, pitch, yaw, rad; R = Rz Ry Rx)."""
        c = _center(center, name, "ellipsoid")
        s = real_array(semi_axes, f"ellipsoid {name!r}: semi_axes").ravel()
        if s.size != 3:
            raise GeometryError(f"ellipsoid {name!r}: semi_axes must have 3 entries, got {s.size}")
        check_extents(s, c, f"ellipsoid {name!r}", "semi_axes")
        angles = real_array(rpy, f"ellipsoid {name!r}: rpy").ravel()
        if angles.size != 3 or not np.all(np.isfinite(angles)):
            raise GeometryError(f"ellipsoid {name!r}: rpy must be 3 finite angles")
        rot = rotation_matrix(angles, 3)
        return cls(ball_outline(3) * s, name=name, position=c, rotation=rot,
                   reference=np.zeros(3), semi_axes=s)  # fmt: skip

    @property
    def extents(self) -> FloatArray:
        return self.semi_axes.copy()

    def _inside(self, z: FloatArray) -> NDArray[np.bool_]:
        q = z / self.semi_axes
        return np.einsum("bd,bd->b", q, q) <= 1.0

    def coal_geometry(self) -> Any:
        """Coal's ``Ellipsoid`` with the semi-axes."""
        geom = self._coal.get("geometry")
        if geom is None:
            import coal

            geom = coal.Ellipsoid(*(float(v) for v in self.semi_axes))
            self._coal["geometry"] = geom
        return geom


@dataclass(frozen=True, eq=False)
class CylinderHull(SolidHull):
    """An exact (round) cylinder: ``radius`` = semi_axes[0], axis along the hull frame's z,
    ``half_height`` half its length. Build with :meth:`of`."""

    kind = "exact_cylinder"

    @classmethod
    def of(
        cls, center: ArrayLike, radius: float, height: float, axis: ArrayLike = (0.0, 0.0, 1.0),
        name: str = "",
    ) -> CylinderHull:  # fmt: skip
        """The cylinder of ``radius`` and full ``height`` (m) around ``center`` (3,), its axis
        along ``axis`` (3,) (any non-zero vector, normalised)."""
        c = _center(center, name, "exact_cylinder")
        r, h = float(radius), float(height)
        extents = np.array([r, h / 2.0])
        check_extents(extents, c, f"exact_cylinder {name!r}", "radius and half height")
        rot = frame_with_axis(axis, name)
        a = (np.arange(OUTLINE_SIDES) + 0.5) * (2.0 * np.pi / OUTLINE_SIDES)
        rr = r / np.cos(np.pi / OUTLINE_SIDES)
        ring = np.stack([rr * np.cos(a), rr * np.sin(a)], axis=1)
        verts = np.vstack([np.column_stack([ring, np.full(len(ring), z)]) for z in (-h / 2, h / 2)])
        return cls(verts, name=name, position=c, rotation=rot, reference=np.zeros(3),
                   semi_axes=np.array([r, r, 0.0]), half_height=h / 2.0)  # fmt: skip

    @property
    def radius(self) -> float:
        """The cylinder's radius, m."""
        return float(self.semi_axes[0])

    @property
    def extents(self) -> FloatArray:
        return np.array([self.radius, self.radius, self.half_height])

    def _inside(self, z: FloatArray) -> NDArray[np.bool_]:
        radial = np.einsum("bd,bd->b", z[:, :2], z[:, :2]) <= self.radius**2
        return radial & (np.abs(z[:, 2]) <= self.half_height)

    def coal_geometry(self) -> Any:
        """Coal's ``Cylinder`` (radius, full height; axis along its local z)."""
        geom = self._coal.get("geometry")
        if geom is None:
            import coal

            geom = coal.Cylinder(self.radius, 2.0 * self.half_height)
            self._coal["geometry"] = geom
        return geom


def is_solid(hull: ConvexHull) -> bool:
    """Whether ``hull`` is an exact ellipsoid or cylinder."""
    return isinstance(hull, SolidHull)


# -- the exact terms of pairs with a solid (scene.solid_terms evaluates them) ----------------
def _segment(hull: SolidHull) -> FloatArray:
    """(2, 3) or (1, 3) the solid's axis segment ±l·a (world directions), or its centre."""
    if hull.half_height > 0.0:
        a = hull.half_height * hull.axis
        return np.stack([a, -a])
    return np.zeros((1, 3))


def _sum(a: FloatArray, b: FloatArray) -> FloatArray:
    return (a[:, None, :] + b[None, :, :]).reshape(-1, 3)


def solid_terms(robot: ConvexHull, obstacle: ConvexHull) -> SolidTerms:
    """The exact terms of ``obstacle ⊕ (−robot)`` (world frame, the robot's frame at x) where
    one of the two is a solid (:mod:`~lyapunov_policy.scene.solids`); GeometryError for two."""
    if isinstance(robot, SolidHull) and isinstance(obstacle, SolidHull):
        raise GeometryError(
            f"obstacle {obstacle.name!r}: an ellipsoid or exact-cylinder robot against an "
            "ellipsoid or exact-cylinder obstacle has no exact kernel; describe one of them by "
            "a sphere, a capsule, a box or vertices"
        )
    if isinstance(obstacle, SolidHull):
        rob = -(core_of(robot) @ robot.rotation.T)
        pts = _sum(_segment(obstacle), rob)
        return SolidTerms(pts, radius_of(robot), obstacle.world_centre, obstacle.rotation,
                          obstacle.semi_axes)  # fmt: skip
    assert isinstance(robot, SolidHull)
    world = core_of(obstacle) @ obstacle.rotation.T + obstacle.position
    pts = _sum(_segment(robot), world)
    return SolidTerms(pts, radius_of(obstacle), -(robot.rotation @ robot.offset), robot.rotation,
                      robot.semi_axes)  # fmt: skip


def point_terms(solid: SolidHull) -> SolidTerms:
    """The terms of the solid itself (a point robot): its signed distance to world points."""
    return SolidTerms(_segment(solid), 0.0, solid.world_centre, solid.rotation, solid.semi_axes)


__all__ = [
    "CylinderHull",
    "EllipsoidHull",
    "SolidHull",
    "frame_with_axis",
    "is_solid",
    "point_terms",
    "solid_terms",
]
