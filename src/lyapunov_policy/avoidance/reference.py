"""Reference points of the obstacles for eq. 15 and the reference basis.

:func:`reference_points` gives each obstacle the point its Γ and its basis vector r are
measured from: the hull's centroid, or (``"auto"``, the default) a point shared by overlapping
hulls and moved onto the workspace border for obstacles standing on it, as Huber, Billard &
Slotine (2019) do (``docs/modulation.md#basis-normal-the-paper-or-reference``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.avoidance.settings import REFERENCES
from lyapunov_policy.errors import GeometryError
from lyapunov_policy.scene.scene import Scene

FloatArray = NDArray[np.float64]
#: A convex polytope {x: N x ≤ o}: unit facet normals N (m, d) and offsets o (m,).
Polytope = tuple[FloatArray, FloatArray]


def reference_points(scene: Scene, rule: str = "auto") -> FloatArray:
    """(J, d) reference points of the obstacles of ``scene`` for eq. 15 and the basis, m.

    ``"centroid"``: each hull's own reference (:attr:`ConvexHull.world_reference`, the centroid
    of its vertices unless the scene gives one). ``"auto"`` moves the centroids — never a
    reference the scene gives explicitly — for obstacles that intersect or stand on a wall,
    where the radial direction of a centroid leads into a dead end:

    1. hulls whose C-space obstacles (the Minkowski differences of ``scene.clearance``) overlap
       form a cluster; if the whole cluster has a common interior, every hull of it takes the
       point deepest inside all of them (Chebyshev centre, a small LP), so the union is
       star-shaped about one point;
    2. a hull or cluster whose C-space obstacle reaches a face of the workspace box moves its
       reference towards that face (onto the face, or as far as it stays inside every hull of
       the cluster), so that "around the obstacle" means round its free end. An axis whose
       two faces are both reached (a wall across the workspace) is left alone.

    Raises :class:`~lyapunov_policy.errors.GeometryError` for an unknown ``rule``.
    """
    hulls = scene.obstacle_hulls
    refs = np.array([h.world_reference for h in hulls], dtype=np.float64).reshape(
        -1, scene.dimension
    )
    if rule == "centroid" or not hulls:
        return refs
    if rule not in REFERENCES:
        raise GeometryError(f"reference rule must be one of {', '.join(REFERENCES)}, got {rule!r}")
    clearance = scene.clearance
    assert clearance is not None
    polys = [(c.facet_normals, c.facet_offsets) for c in clearance.minkowski]
    explicit = [not np.allclose(h.reference, h.vertices.mean(axis=0)) for h in hulls]
    tol = 1e-9 * scene.scale
    verts = [c.vertices for c in clearance.minkowski]
    for members in _clusters(polys, scene.dimension, tol):
        group = [polys[i] for i in members]
        if len(members) > 1:
            depth, centre = _chebyshev(group, scene.dimension)
            if depth <= tol:
                continue  # no common interior: keep each centroid
            start = centre
        else:
            start = refs[members[0]]
        point = _towards_walls(scene, start, group, [verts[i] for i in members], tol)
        for i in members:
            if not explicit[i]:
                refs[i] = point
    return refs


def _clusters(polys: list[Polytope], d: int, tol: float) -> list[list[int]]:
    """Indices of the polytopes grouped by overlap (transitively; union-find), in order."""
    parent = list(range(len(polys)))

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    for i in range(len(polys)):
        for j in range(i + 1, len(polys)):
            depth, _ = _chebyshev([polys[i], polys[j]], d)
            if depth > tol:
                parent[root(j)] = root(i)
    clusters: dict[int, list[int]] = {}
    for i in range(len(polys)):
        clusters.setdefault(root(i), []).append(i)
    return list(clusters.values())


def _towards_walls(
    scene: Scene, start: FloatArray, group: list[Polytope], verts: list[FloatArray], tol: float
) -> FloatArray:
    """``start`` (d,) moved towards each workspace face that the cluster's C-space obstacles
    (vertices ``verts``) reach on one side only, as far as it stays inside every polytope of
    ``group``."""
    target = start.copy()
    for k in range(scene.dimension):
        low = any(v[:, k].min() <= scene.lower[k] + tol for v in verts)
        high = any(v[:, k].max() >= scene.upper[k] - tol for v in verts)
        if low and not high:
            target[k] = scene.lower[k]
        elif high and not low:
            target[k] = scene.upper[k]
    step = target - start
    reach = 1.0
    for normals, offsets in group:
        along = normals @ step  # (m,)
        room = offsets - normals @ start  # (m,) > 0 inside
        ahead = along > 0
        if ahead.any():
            reach = min(reach, float(np.min(room[ahead] / along[ahead])) * (1.0 - 1e-6))
    return start + max(reach, 0.0) * step


def _chebyshev(polys: list[Polytope], d: int) -> tuple[float, FloatArray]:
    """(depth, centre) of the largest ball inside every polytope {N x ≤ o} of ``polys``
    (depth < 0: they have no common interior), by linear programming."""
    from scipy.optimize import linprog

    a = np.vstack([np.column_stack([nn, np.ones(len(nn))]) for nn, _ in polys])
    b = np.concatenate([o for _, o in polys])
    c = np.zeros(d + 1)
    c[-1] = -1.0  # maximise the depth t: N x + t ≤ o with unit normals
    res = linprog(c, A_ub=a, b_ub=b, bounds=[(None, None)] * d + [(None, 1e6)], method="highs")
    if res.status != 0:
        return -math.inf, np.zeros(d)
    return float(res.x[-1]), np.asarray(res.x[:d], dtype=np.float64)
