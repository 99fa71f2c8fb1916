"""The exact 2D ellipse as a hull (:class:`EllipseHull`, obstacle or robot) and the checks of its
semi-axes; the mathematics is in :mod:`~lyapunov_policy.scene.ellipse`, the clearance terms in
:mod:`~lyapunov_policy.scene.ellipse_kernel`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy import limits
from lyapunov_policy.errors import GeometryError
from lyapunov_policy.scene.ellipse_kernel import EllipseTerms
from lyapunov_policy.scene.hull import ConvexHull, prism_half_height, real_array, rotation_matrix
from lyapunov_policy.scene.shapes import ball_outline

FloatArray = NDArray[np.float64]

#: Largest ratio of an ellipse's semi-axes (longer / shorter); a thinner one is a segment-like
#: sliver better described by a capsule or a box.
MAX_ASPECT = 1000.0


def check_semi_axes(semi_axes: ArrayLike, center: FloatArray, name: str) -> FloatArray:
    """(2,) semi-axes as floats; GeometryError naming the ellipse for a wrong count, a NaN /
    infinite / non-positive value, a semi-axis too small for the coordinates or an aspect ratio
    above :data:`MAX_ASPECT`."""
    s = real_array(semi_axes, f"ellipse {name!r}: semi_axes").ravel()
    if s.size != 2:
        raise GeometryError(f"ellipse {name!r}: semi_axes must have 2 entries, got {s.size}")
    check_extents(s, np.asarray(center, dtype=np.float64), f"ellipse {name!r}", "semi_axes")
    return s


def check_extents(values: FloatArray, center: FloatArray, who: str, key: str) -> None:
    """GeometryError naming ``who`` (e.g. ``"ellipse 'disc'"``) and ``key`` for NaN, infinite
    or non-positive extents ``values`` (m), one too small for the coordinates ``center`` (m)
    to resolve, or an aspect ratio above :data:`MAX_ASPECT` (shared by the ellipses and
    :mod:`~lyapunov_policy.scene.solids`)."""
    if not np.all(np.isfinite(values)):
        raise GeometryError(f"{who}: {key} must be finite, got {values.tolist()}")
    if np.any(values <= 0.0):
        raise GeometryError(f"{who}: {key} must be > 0, got {values.tolist()}")
    magnitude = max(float(np.abs(center).max()), float(values.max()))
    if values.min() < limits.MIN_COORDINATE_WIDTH * magnitude:
        raise GeometryError(
            f"{who}: {key} {values.min():.3g} m is too small for its coordinates of "
            f"{magnitude:.3g} m (below the limit of {limits.MIN_COORDINATE_WIDTH:g} of them: "
            "float64 cannot resolve it)"
        )
    if values.max() > MAX_ASPECT * values.min():
        raise GeometryError(
            f"{who}: {key} {values.tolist()} are too thin (aspect ratio "
            f"{values.max() / values.min():.3g} above the limit of {MAX_ASPECT:g}); describe "
            "such a sliver as a capsule or a box"
        )


@dataclass(frozen=True, eq=False)
class EllipseHull(ConvexHull):
    """A 2D ellipse with semi-axes ``semi_axes`` (a, b) along the hull frame's x and y, placed
    by ``position`` (its centre) and ``rotation``. ``vertices`` is the circumscribed outline
    (see :mod:`~lyapunov_policy.scene.ellipse`); :attr:`matrix` is the exact shape. Build with
    :meth:`ellipse`."""

    semi_axes: FloatArray = field(default_factory=lambda: np.zeros(0))  # (2,) m
    offset: FloatArray = field(default_factory=lambda: np.zeros(2))  # (2,) centre, hull frame

    def __post_init__(self) -> None:
        s = check_semi_axes(self.semi_axes, np.zeros(2), self.name)
        object.__setattr__(self, "semi_axes", s)
        off = real_array(self.offset, f"ellipse {self.name!r}: offset").ravel()
        if off.size != 2 or not np.all(np.isfinite(off)):
            raise GeometryError(f"ellipse {self.name!r}: offset must be 2 finite numbers")
        object.__setattr__(self, "offset", off)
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

    @classmethod
    def robot_ellipse(
        cls, center: ArrayLike, semi_axes: ArrayLike, angle: float = 0.0, name: str = "robot"
    ) -> EllipseHull:
        """The ellipse of :meth:`ellipse` as a robot hull: its frame's origin at the world
        origin (the robot's reference point, as for every robot hull), the centre ``center``
        (2,) held in :attr:`offset`, so that ``at(x)`` translates the whole ellipse by x."""
        e = cls.ellipse(center, semi_axes, angle, name)
        off = e.rotation.T @ e.position
        return cls(e.vertices + off, name=name, position=np.zeros(2), rotation=e.rotation,
                   reference=off, semi_axes=e.semi_axes, offset=off)  # fmt: skip

    def with_reference(self, name: str, reference: ArrayLike) -> EllipseHull:
        """The same ellipse under ``name`` with another ``reference`` point (hull frame)."""
        ref = np.asarray(reference, dtype=np.float64)
        return EllipseHull(
            self.vertices, name=name, position=self.position, rotation=self.rotation,
            reference=ref, semi_axes=self.semi_axes, offset=self.offset,
        )  # fmt: skip

    @property
    def world_centre(self) -> FloatArray:
        """(2,) the ellipse's centre in the world: ``rotation·offset + position``."""
        return self.rotation @ self.offset + self.position

    @property
    def matrix(self) -> FloatArray:
        """(2, 2) A = rotation·diag(a, b), world frame: the ellipse is {centre + A z : |z| <= 1}."""
        return self.rotation * self.semi_axes[None, :]

    def support(self, directions: ArrayLike) -> FloatArray:
        """(B,) support function h(n) = n·c + ‖Aᵀn‖ for world directions (B, 2)."""
        n = np.atleast_2d(np.asarray(directions, dtype=np.float64))
        return n @ self.world_centre + np.linalg.norm(n @ self.matrix, axis=1)

    def contains(self, points: ArrayLike, margin: float = 0.0) -> NDArray[np.bool_]:
        """(B,) whether world points (B, 2) lie inside the exact ellipse grown by ``margin``."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        if margin == 0.0:
            z = ((p - self.world_centre) @ self.rotation) / self.semi_axes
            return np.einsum("bd,bd->b", z, z) <= 1.0
        terms = EllipseTerms(np.zeros((1, 2)), 0.0, self.world_centre, self.matrix)
        return terms.evaluate(p)[0] <= margin

    def boundary(self, count: int = 256) -> FloatArray:
        """(count, 2) points on the exact boundary, world frame, counter-clockwise."""
        a = np.arange(count) * (2.0 * np.pi / count)
        z = np.stack([np.cos(a), np.sin(a)], axis=1)
        return z @ self.matrix.T + self.world_centre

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

    def coal_transform(self) -> Any:
        """The coal pose of the ellipsoid: centred on :attr:`world_centre`, turned by
        ``rotation`` (the hull's own pose where the offset is zero)."""
        if not np.any(self.offset):
            return super().coal_transform()
        tf = self._transform
        if tf is None:
            import coal

            tf = coal.Transform3s()
            tf.setTranslation(np.array([*self.world_centre, 0.0]))
            rot = np.eye(3)
            rot[:2, :2] = self.rotation
            tf.setRotation(rot)
            object.__setattr__(self, "_transform", tf)
        return tf


def is_ellipse(hull: ConvexHull) -> bool:
    """Whether ``hull`` is an exact ellipse."""
    return isinstance(hull, EllipseHull)
