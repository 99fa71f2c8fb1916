"""Convex hulls and signed distances between them (the paper's eq. 4).

Two code paths, cross-checked in the tests:

* :func:`signed_distance` — one pair of hulls, any placement, through coal's GJK (separated) and
  EPA (penetrating). It returns a :class:`Contact` with world-frame witness points.
* :class:`TranslationalClearance` — many positions of a *translating* robot against many fixed
  obstacles at once, exactly, in NumPy: the robot at ``x`` meets obstacle ``O`` iff ``x`` lies in
  the Minkowski difference ``C = O ⊕ (−R)``, so ``sd(R + x, O)`` is the signed distance from the
  point ``x`` to the polytope ``C`` (Euclidean distance outside; minus the distance to the
  nearest facet inside, which is exactly EPA's penetration depth). Used by rollouts, plots and
  trajectory optimization, where coal's per-call overhead would dominate.

Conventions: a normal returned here points **from b (the obstacle) to a (the robot)**, i.e. the
direction in which ``a`` moves to increase the distance. 2D hulls are handed to coal as prisms
over ``z ∈ [−h, h]``; ``h`` is large compared with the scene so that EPA never prefers the z axis.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import ConvexHull as _QhullHull
from scipy.spatial import QhullError

from .errors import GeometryError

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
    _coal: dict[str, Any] = field(init=False, repr=False, compare=False)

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

    def at(self, position: ArrayLike, rotation: ArrayLike | None = None) -> ConvexHull:
        """The same hull placed at ``position`` (and ``rotation``); shares the coal geometry."""
        new = ConvexHull.__new__(ConvexHull)
        for name in ("vertices", "name", "reference", "facet_normals", "facet_offsets"):
            object.__setattr__(new, name, getattr(self, name))
        object.__setattr__(new, "simplices", self.simplices)
        object.__setattr__(new, "_coal", self._coal)
        pos = np.asarray(position, dtype=np.float64).reshape(self.dimension)
        rot = self.rotation if rotation is None else np.asarray(rotation, dtype=np.float64)
        object.__setattr__(new, "position", pos)
        object.__setattr__(new, "rotation", rot.reshape(self.dimension, self.dimension))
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
        import coal

        if self.dimension == 2:
            rot = np.eye(3)
            rot[:2, :2] = self.rotation
            return coal.Transform3s(rot, np.array([*self.position, 0.0]))
        return coal.Transform3s(np.ascontiguousarray(self.rotation), self.position.copy())


@dataclass(frozen=True)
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

        self.coal = coal
        self.request = coal.DistanceRequest()
        self.request.enable_signed_distance = True
        self.request.enable_nearest_points = True
        self.result = coal.DistanceResult()

    def __call__(self, ga: Any, ta: Any, gb: Any, tb: Any) -> tuple[float, Any]:
        self.result.clear()  # a reused result otherwise returns stale values
        dist = self.coal.distance(ga, ta, gb, tb, self.request, self.result)
        return float(dist), self.result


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
    if a.dimension != b.dimension:
        raise GeometryError(
            f"signed_distance: hulls {a.name!r} ({a.dimension}D) and {b.name!r} "
            f"({b.dimension}D) have different dimensions"
        )
    d = a.dimension
    dist, res = _query()(
        a.coal_geometry(), a.coal_transform(), b.coal_geometry(), b.coal_transform()
    )
    normal = -np.asarray(res.normal, dtype=np.float64)[:d]
    norm = np.linalg.norm(normal)
    if norm > 0:
        normal = normal / norm
    return Contact(
        distance=dist,
        point_a=np.asarray(res.getNearestPoint1(), dtype=np.float64)[:d],
        point_b=np.asarray(res.getNearestPoint2(), dtype=np.float64)[:d],
        normal=normal,
    )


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


def _closest_on_segments(
    x: FloatArray, p0: FloatArray, p1: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Distance (B, m) and closest points (B, m, d) from points x (B, d) to segments p0→p1."""
    e = p1 - p0  # (m, d)
    ee = np.maximum(np.einsum("md,md->m", e, e), 1e-300)
    t = np.clip(np.einsum("bmd,md->bm", x[:, None, :] - p0, e) / ee, 0.0, 1.0)
    closest = p0 + t[..., None] * e  # (B, m, d)
    return np.linalg.norm(x[:, None, :] - closest, axis=-1), closest


class TranslationalClearance:
    """Exact batched signed distance of a translating robot to fixed obstacles.

    ``robot`` keeps its rotation; ``positions`` (B, d) are robot positions (the robot frame's
    origin in the world). Each obstacle ``O_j`` becomes the Minkowski difference
    ``C_j = O_j ⊕ (−R)`` once; a query is then a point-to-polytope distance, vectorised over
    positions and obstacles.
    """

    def __init__(self, robot: ConvexHull, obstacles: Sequence[ConvexHull]) -> None:
        if not obstacles:
            raise GeometryError("TranslationalClearance needs at least one obstacle")
        d = robot.dimension
        for obs in obstacles:
            if obs.dimension != d:
                raise GeometryError(
                    f"obstacle {obs.name!r} is {obs.dimension}D but the robot is {d}D"
                )
        self.dimension = d
        self.robot = robot
        self.obstacles = tuple(obstacles)
        robot_pts = robot.vertices @ robot.rotation.T  # robot at the origin, world axes
        self.minkowski: list[ConvexHull] = []
        seg0, seg1, owner = [], [], []
        faces_a, faces_n, face_owner = [], [], []
        for j, obs in enumerate(obstacles):
            diff = (obs.world_vertices[:, None, :] - robot_pts[None, :, :]).reshape(-1, d)
            c = ConvexHull.of_points(diff, name=f"{obs.name}⊖robot")
            self.minkowski.append(c)
            edges = _hull_edges(c)
            seg0.append(c.vertices[edges[:, 0]])
            seg1.append(c.vertices[edges[:, 1]])
            owner.append(np.full(len(edges), j))
            if d == 3:
                faces_a.append(c.vertices[c.simplices])
                faces_n.append(c.facet_normals)
                face_owner.append(np.full(len(c.simplices), j))
        self._seg0 = np.vstack(seg0)
        self._seg1 = np.vstack(seg1)
        self._seg_owner = np.concatenate(owner)
        n_obs = len(obstacles)
        m_max = max(len(c.facet_offsets) for c in self.minkowski)
        # Facets padded to a common count (padding never active: offset +inf).
        self._normals = np.zeros((n_obs, m_max, d))
        self._offsets = np.full((n_obs, m_max), np.inf)
        for j, c in enumerate(self.minkowski):
            m = len(c.facet_offsets)
            self._normals[j, :m] = c.facet_normals
            self._offsets[j, :m] = c.facet_offsets
        if d == 3:
            self._tri = np.vstack(faces_a)  # (T, 3, 3)
            self._tri_n = np.vstack(faces_n)  # (T, 3)
            self._tri_owner = np.concatenate(face_owner)
        self._seg_index = [np.flatnonzero(self._seg_owner == j) for j in range(n_obs)]
        if d == 3:
            self._tri_index = [np.flatnonzero(self._tri_owner == j) for j in range(n_obs)]

    def __call__(self, positions: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Signed distances (B, n_obstacles) in m and unit normals (B, n_obstacles, d) pointing
        from each obstacle to the robot."""
        x = np.atleast_2d(np.asarray(positions, dtype=np.float64))
        if x.shape[1] != self.dimension:
            raise GeometryError(f"positions must have shape (B, {self.dimension}), got {x.shape}")
        b, n_obs, d = len(x), len(self.obstacles), self.dimension
        # Inside test and depth: facet with the largest signed value n·x − offset.
        viol = np.einsum("bd,jmd->bjm", x, self._normals) - self._offsets  # (B, J, M)
        k = np.argmax(viol, axis=2)  # (B, J)
        max_viol = np.take_along_axis(viol, k[..., None], axis=2)[..., 0]  # (B, J)
        facet_normal = self._normals[np.arange(n_obs)[None, :], k]  # (B, J, d)
        # Outside: Euclidean distance to the surface (edges, plus face interiors in 3D).
        seg_d, seg_c = _closest_on_segments(x, self._seg0, self._seg1)  # (B, E)
        surf_d = np.empty((b, n_obs))
        surf_c = np.empty((b, n_obs, d))
        for j in range(n_obs):
            idx = self._seg_index[j]
            dj, cj = seg_d[:, idx], seg_c[:, idx]
            if d == 3:
                fd, fc = self._face_distances(x, self._tri_index[j])
                dj = np.concatenate([dj, fd], axis=1)
                cj = np.concatenate([cj, fc], axis=1)
            a = np.argmin(dj, axis=1)
            surf_d[:, j] = dj[np.arange(b), a]
            surf_c[:, j] = cj[np.arange(b), a]
        inside = max_viol <= 0.0
        dist = np.where(inside, max_viol, surf_d)
        diff = x[:, None, :] - surf_c
        with np.errstate(invalid="ignore", divide="ignore"):
            out_normal = diff / surf_d[..., None]
        use_facet = inside | (surf_d < 1e-12)
        normal = np.where(use_facet[..., None], facet_normal, out_normal)
        return dist, normal

    def _face_distances(
        self, x: FloatArray, idx: NDArray[np.intp]
    ) -> tuple[FloatArray, FloatArray]:
        """Distance to triangle interiors (inf where the projection falls outside)."""
        tri = self._tri[idx]  # (T, 3, 3)
        n = self._tri_n[idx]  # (T, 3), unit outward
        a, bb, c = tri[:, 0], tri[:, 1], tri[:, 2]
        h = np.einsum("btd,td->bt", x[:, None, :] - a, n)  # (B, T)
        proj = x[:, None, :] - h[..., None] * n  # (B, T, 3)
        # Barycentric sign test: proj inside iff on the inner side of each edge.
        inside = np.ones(h.shape, dtype=bool)
        for p, q in ((a, bb), (bb, c), (c, a)):
            edge_n = np.cross(q - p, n)  # points out of the triangle for ccw (p, q)
            s = np.einsum("btd,td->bt", proj - p, edge_n)
            ref = np.einsum("td,td->t", (a + bb + c) / 3.0 - p, edge_n)
            inside &= s * np.sign(ref) >= -1e-12
        dist = np.where(inside, np.abs(h), np.inf)
        return dist, proj

    def min_distance(self, positions: ArrayLike) -> FloatArray:
        """(B,) signed distance to the nearest obstacle."""
        return self(positions)[0].min(axis=1)


def _hull_edges(hull: ConvexHull) -> NDArray[np.intp]:
    """Unique vertex-index pairs of the hull's edges (2D: polygon sides; 3D: triangle edges)."""
    s = hull.simplices
    if hull.dimension == 2:
        e = s
    else:
        e = np.vstack([s[:, [0, 1]], s[:, [1, 2]], s[:, [2, 0]]])
    e = np.sort(e, axis=1)
    return np.unique(e, axis=0)
