"""Signed distance between two placed hulls through coal's GJK/EPA (the paper's eq. 4).

:func:`signed_distance` handles one pair of hulls in any placement and returns a
:class:`Contact` with world-frame witness points; :func:`signed_distances_coal` loops it over
robot positions and obstacles, the reference that the exact batched kernels of
:mod:`lyapunov_policy.scene.clearance` are tested against.

Conventions: a normal returned here points **from b (the obstacle) to a (the robot)**, i.e. the
direction in which ``a`` moves to increase the distance.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.errors import GeometryError
from lyapunov_policy.scene.hull import ConvexHull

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
    sign on penetration.
    """
    if a.vertices.shape[1] != b.vertices.shape[1]:
        raise GeometryError(
            f"signed_distance: hulls {a.name!r} ({a.dimension}D) and {b.name!r} "
            f"({b.dimension}D) have different dimensions"
        )
    d = a.vertices.shape[1]
    q = _QUERY or _query()
    res = q.result
    res.clear()  # a reused result otherwise returns stale values
    dist = q.distance(
        a.coal_geometry(), a.coal_transform(), b.coal_geometry(), b.coal_transform(), q.request, res
    )
    # coal's normal is unit length already; negate it to point from b to a.
    return Contact(dist, res.getNearestPoint1()[:d], res.getNearestPoint2()[:d], -res.normal[:d])


def signed_distances_coal(
    robot: ConvexHull, positions: ArrayLike, obstacles: Sequence[ConvexHull]
) -> tuple[FloatArray, FloatArray]:
    """Loop reference for :class:`TranslationalClearance`: coal for every (position, obstacle).

    Returns distances (B, n_obstacles) and normals (B, n_obstacles, d) (obstacle to robot).
    """
    x = np.atleast_2d(np.asarray(positions, dtype=np.float64))
    dist = np.empty((len(x), len(obstacles)))
    normal = np.empty((len(x), len(obstacles), robot.dimension))
    for i, xi in enumerate(x):
        placed = robot.at(xi)
        for j, obs in enumerate(obstacles):
            c = signed_distance(placed, obs)
            dist[i, j] = c.distance
            normal[i, j] = c.normal
    return dist, normal
