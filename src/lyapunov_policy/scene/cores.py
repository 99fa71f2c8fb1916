"""The core Minkowski differences behind the exact clearance kernels, rounded shapes included.

For a robot ``R = R_c ⊕ B(r_R)`` translating among obstacles ``O_j = O_c ⊕ B(r_j)`` (a polytope
has a zero radius and its vertices as core), the C-space obstacle is
``C_j = (O_c ⊕ (−R_c)) ⊕ B(r_j + r_R)``, and the signed distance of a point to it is exactly the
signed distance to the *core* ``O_c ⊕ (−R_c)`` minus ``r_j + r_R``. A polytope robot makes every
core full-dimensional; a rounded robot (point or segment core) against a rounded obstacle can
give a degenerate core — a point, a segment, or (3D) a flat parallelogram — which has no inside
and which :class:`CoreFeatures` describes by its edges (and flat triangles) alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.errors import GeometryError
from lyapunov_policy.scene.hull import ConvexHull
from lyapunov_policy.scene.shapes import RoundedHull, core_of, radius_of

FloatArray = NDArray[np.float64]

#: Relative size below which a singular value of a core's point cloud counts as zero.
_FLAT_TOL = 1e-12


@dataclass(frozen=True)
class CoreFeatures:
    """The features of one core Minkowski difference, world frame: facet planes ``n·x <= o``
    (a degenerate core has one plane that nothing is inside: ``o = −inf``), edge segments,
    triangles (3D; flat ones for a degenerate core, ``tri_dummy`` marks padding that never
    holds a projection), the extreme ``points`` and the ball ``radius`` (m)."""

    facet_normals: FloatArray  # (F, d)
    facet_offsets: FloatArray  # (F,)
    edges: FloatArray  # (S, 2, d) segment end points
    triangles: FloatArray  # (T, 3, d)
    triangle_normals: FloatArray  # (T, d)
    tri_dummy: NDArray[np.bool_]  # (T,)
    points: FloatArray  # (k, d) extreme points of the core
    radius: float  # m
    hull: ConvexHull | None  # the full-dimensional core (None: degenerate)


def core_points(robot: ConvexHull, obstacle: ConvexHull) -> FloatArray:
    """(n_o·n_r, d) differences of the obstacle's world core points and the robot's (rotated,
    at the origin) core points: their convex hull is the core of ``O ⊕ (−R)``."""
    d = robot.dimension
    robot_pts = core_of(robot) @ robot.rotation.T
    world = core_of(obstacle) @ obstacle.rotation.T + obstacle.position
    return (world[:, None, :] - robot_pts[None, :, :]).reshape(-1, d)


def features_of(hull: ConvexHull, radius: float = 0.0) -> CoreFeatures:
    """The features of a full-dimensional core hull (vertices in the world frame)."""
    c = hull
    e = _hull_edges(c)
    d = c.dimension
    tris = c.vertices[c.simplices] if d == 3 else np.zeros((0, 3, d))
    tn = c.facet_normals if d == 3 else np.zeros((0, d))
    return CoreFeatures(
        c.facet_normals,
        c.facet_offsets,
        np.stack([c.vertices[e[:, 0]], c.vertices[e[:, 1]]], axis=1),
        tris,
        tn,
        np.zeros(len(tris), dtype=bool),
        c.vertices,
        radius,
        c,
    )


def difference_features(robot: ConvexHull, obstacle: ConvexHull) -> CoreFeatures:
    """The core features of ``obstacle ⊕ (−robot)`` with the summed radius."""
    radius = radius_of(obstacle) + radius_of(robot)
    pts = core_points(robot, obstacle)
    name = f"{obstacle.name}⊖robot"
    if radius == 0.0:
        return features_of(ConvexHull.of_points(pts, name=name))
    try:
        return features_of(ConvexHull.of_points(pts, name=name), radius)
    except GeometryError:
        return degenerate_features(pts, radius)


def degenerate_features(pts: FloatArray, radius: float) -> CoreFeatures:
    """Features of a core that spans a point, a segment or (3D) a plane: no inside, so one
    facet plane with offset −inf; its edges; in 3D its flat triangles (a fan)."""
    d = pts.shape[1]
    centre = pts.mean(axis=0)
    _, s, vt = np.linalg.svd(pts - centre, full_matrices=False)
    scale = max(float(np.abs(pts).max()), float(s[0]) if s.size else 0.0, 1e-300)
    rank = int(np.sum(s > _FLAT_TOL * scale))
    normal0 = np.eye(d)[:1]
    if rank == 0:
        ext = centre[None]
        edges = np.stack([ext, ext], axis=1)
    elif rank == 1:
        t = (pts - centre) @ vt[0]
        ext = np.stack([pts[int(np.argmin(t))], pts[int(np.argmax(t))]])
        edges = ext[None]
    elif d == 3 and rank == 2:
        from scipy.spatial import ConvexHull as _Qhull

        plane = (pts - centre) @ vt[:2].T
        order = _Qhull(plane).vertices  # counter-clockwise in the plane
        ext = pts[order]
        edges = np.stack([ext, np.roll(ext, -1, axis=0)], axis=1)
        fan = np.stack([np.zeros(len(ext) - 2, int), np.arange(1, len(ext) - 1)], 1)
        tris = np.stack([ext[fan[:, 0]], ext[fan[:, 1]], ext[fan[:, 1] + 1]], axis=1)
        n = np.repeat(vt[2][None], len(tris), axis=0)
        return CoreFeatures(
            normal0, np.array([-np.inf]), edges, tris, n, np.zeros(len(tris), bool), ext,
            radius, None,
        )  # fmt: skip
    else:
        raise GeometryError("a degenerate core must span fewer dimensions than the scene")
    tris = np.zeros((1, 3, d)) if d == 3 else np.zeros((0, 3, d))
    return CoreFeatures(
        normal0, np.array([-np.inf]), edges, tris, np.zeros((len(tris), d)) + normal0,
        np.ones(len(tris), bool), ext, radius, None,
    )  # fmt: skip


def minkowski_differences(robot: ConvexHull, obstacles: Sequence[ConvexHull]) -> list[ConvexHull]:
    """The C-space obstacles ``C_j = O_j ⊕ (−R)`` (world frame) of a robot that keeps its
    rotation: the robot's reference point at ``x`` overlaps ``O_j`` iff ``x`` lies in ``C_j``.
    A rounded pair gives a :class:`~lyapunov_policy.scene.shapes.RoundedHull` (its core and
    the summed radius exact, its vertices a circumscribed outline)."""
    return [c_space_hull(difference_features(robot, o), f"{o.name}⊖robot") for o in obstacles]


def c_space_hull(feat: CoreFeatures, name: str) -> ConvexHull:
    """The C-space obstacle as a hull for the consumers that read vertices and facets: the core
    hull itself for a polytope pair, else the rounded core (its outline circumscribes it)."""
    if feat.radius == 0.0 and feat.hull is not None:
        return feat.hull
    return RoundedHull.of_core(feat.points, feat.radius, name=name)


def _hull_edges(hull: ConvexHull) -> NDArray[np.intp]:
    """Unique vertex-index pairs of the hull's edges (2D: polygon sides; 3D: triangle edges)."""
    s = hull.simplices
    if hull.dimension == 2:
        e = s
    else:
        e = np.vstack([s[:, [0, 1]], s[:, [1, 2]], s[:, [2, 0]]])
    e = np.sort(e, axis=1)
    return np.unique(e, axis=0)
