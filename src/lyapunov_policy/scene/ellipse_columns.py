"""The exact columns of the clearance kernels for curved shapes: the terms of one robot against
one obstacle where either is curved (:func:`exact_terms`: 2D :func:`ellipse_terms`, 3D
:func:`~lyapunov_policy.scene.solid_terms.solid_terms`) and the kernels' column set
(:class:`EllipseColumns`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.scene.ellipse_hull import EllipseHull
from lyapunov_policy.scene.ellipse_kernel import EllipseTerms
from lyapunov_policy.scene.hull import ConvexHull
from lyapunov_policy.scene.shapes import core_of, radius_of
from lyapunov_policy.scene.solid_terms import SolidTerms
from lyapunov_policy.scene.solids import SolidHull, solid_terms

FloatArray = NDArray[np.float64]


def ellipse_terms(robot: ConvexHull, obstacle: ConvexHull) -> EllipseTerms:
    """The exact terms of the C-space obstacle ``obstacle ⊕ (−robot)`` (world frame, the
    robot's frame origin at x) where the obstacle, the robot or both are ellipses (2D): an
    ellipse robot ``{R·offset + A_R z}`` contributes its support ``−u·R·offset + ‖A_Rᵀu‖``."""
    if isinstance(robot, EllipseHull):
        c_r = robot.rotation @ robot.offset  # the robot's centre, its frame at the origin
        if isinstance(obstacle, EllipseHull):
            return EllipseTerms(np.zeros((1, 2)), 0.0, obstacle.world_centre - c_r,
                                obstacle.matrix, robot.matrix)  # fmt: skip
        world = core_of(obstacle) @ obstacle.rotation.T + obstacle.position
        return EllipseTerms(world, radius_of(obstacle), -c_r, robot.matrix)
    assert isinstance(obstacle, EllipseHull)
    pts = -(core_of(robot) @ robot.rotation.T)
    return EllipseTerms(pts, radius_of(robot), obstacle.world_centre.copy(), obstacle.matrix)


def is_curved(hull: ConvexHull) -> bool:
    """Whether ``hull`` is an exact curved shape with its own terms: a 2D ellipse, a 3D
    ellipsoid or exact cylinder (:mod:`~lyapunov_policy.scene.solids`)."""
    return isinstance(hull, EllipseHull | SolidHull)


def exact_terms(robot: ConvexHull, obstacle: ConvexHull) -> EllipseTerms | SolidTerms:
    """The exact terms of ``obstacle ⊕ (−robot)`` where one of them is curved: 2D
    :func:`ellipse_terms`, 3D :func:`~lyapunov_policy.scene.solid_terms.solid_terms`."""
    if robot.dimension == 3:
        return solid_terms(robot, obstacle)
    return ellipse_terms(robot, obstacle)


class EllipseColumns:
    """The exact columns of the curved obstacles of a kernel (2D ellipses, 3D ellipsoids and
    exact cylinders; every column for a curved robot): :meth:`apply` overwrites the
    (outline-based) distances and normals of those columns with the exact ones."""

    def __init__(self, robot: ConvexHull, obstacles: Sequence[ConvexHull]) -> None:
        self.robot = robot
        # A curved robot makes every column exact (its C-space obstacles are all curved).
        every = is_curved(robot)
        self.index = [j for j, o in enumerate(obstacles) if every or is_curved(o)]
        self.terms = [exact_terms(robot, obstacles[j]) for j in self.index]

    def __bool__(self) -> bool:
        return bool(self.index)

    def copy(self) -> EllipseColumns:
        """An independent copy (its own list of terms)."""
        new = object.__new__(EllipseColumns)
        new.robot, new.index, new.terms = self.robot, list(self.index), list(self.terms)
        return new

    def move(self, obstacles: Sequence[ConvexHull]) -> None:
        """Follow the obstacles at their current placement."""
        self.terms = [exact_terms(self.robot, obstacles[j]) for j in self.index]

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
