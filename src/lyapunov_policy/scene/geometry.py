"""Convex hulls and signed distances between them (the paper's eq. 4): the public names.

The homes are :mod:`~lyapunov_policy.scene.hull` (:class:`ConvexHull`, :func:`rotation_matrix`,
point checks), :mod:`~lyapunov_policy.scene.shapes` (the exact rounded shapes: circle, capsule,
sphere as :class:`RoundedHull`), :mod:`~lyapunov_policy.scene.ellipse` (the exact 2D ellipse,
:class:`EllipseHull`), :mod:`~lyapunov_policy.scene.solids` (the exact 3D ellipsoid and
cylinder, :class:`EllipsoidHull`, :class:`CylinderHull`),
:mod:`~lyapunov_policy.scene.distance` (coal's GJK/EPA:
:class:`Contact`, :func:`signed_distance`, :func:`signed_distances_coal`) and
:mod:`~lyapunov_policy.scene.clearance` (the exact batched clearance of a translating robot:
:class:`TranslationalClearance`, :class:`PlanarClearance`, :func:`clearance_for`). This module
re-exports them so that ``from lyapunov_policy.scene.geometry import ...`` keeps working.

Conventions: a normal points **from the obstacle to the robot**, the direction in which the
robot moves to increase the distance; distances are in m, negative inside.
"""

from __future__ import annotations

from lyapunov_policy.scene.clearance import (
    Clearance,
    PlanarClearance,
    TranslationalClearance,
    clearance_for,
    minkowski_differences,
)
from lyapunov_policy.scene.distance import Contact, signed_distance, signed_distances_coal
from lyapunov_policy.scene.ellipse import EllipseHull
from lyapunov_policy.scene.hull import PRISM_HALF_HEIGHT, ConvexHull, FloatArray, rotation_matrix
from lyapunov_policy.scene.shapes import RoundedHull
from lyapunov_policy.scene.solids import CylinderHull, EllipsoidHull

__all__ = [
    "PRISM_HALF_HEIGHT",
    "Clearance",
    "Contact",
    "ConvexHull",
    "CylinderHull",
    "EllipseHull",
    "EllipsoidHull",
    "FloatArray",
    "PlanarClearance",
    "RoundedHull",
    "TranslationalClearance",
    "clearance_for",
    "minkowski_differences",
    "rotation_matrix",
    "signed_distance",
    "signed_distances_coal",
]
