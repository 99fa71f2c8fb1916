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


def _pad_rows(blocks: list[FloatArray], count: int) -> FloatArray:
    """Stack per-obstacle feature blocks (m_j, ...) into (J, count, ...), padding each block by
    repeating its first row (a duplicate never changes a min or a max)."""
    out = []
    for blk in blocks:
        reps = np.repeat(blk[:1], count - len(blk), axis=0)
        out.append(np.concatenate([blk, reps], axis=0))
    return np.stack(out)


class TranslationalClearance:
    """Exact batched signed distance of a translating robot to fixed obstacles.

    ``robot`` keeps its rotation; ``positions`` (B, d) are robot positions (the robot frame's
    origin in the world). Each obstacle ``O_j`` becomes the Minkowski difference
    ``C_j = O_j ⊕ (−R)`` once; a query is then a point-to-polytope distance: inside, minus the
    distance to the nearest facet plane; outside, the distance to the nearest edge segment (or,
    in 3D, triangle interior). Every feature of every obstacle is evaluated with a few matrix
    products over (B, J·features); the winning feature's closest point is then recomputed
    directly, so the result is exact to rounding (no |x|² − 2x·p + |p|² cancellation).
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
        for obs in obstacles:
            diff = (obs.world_vertices[:, None, :] - robot_pts[None, :, :]).reshape(-1, d)
            self.minkowski.append(ConvexHull.of_points(diff, name=f"{obs.name}⊖robot"))
        n_obs = len(obstacles)
        # Facet planes n·x <= o: (J, F, d) and (J, F).
        f_max = max(len(c.facet_offsets) for c in self.minkowski)
        self._facet_n = _pad_rows([c.facet_normals for c in self.minkowski], f_max)
        self._facet_o = _pad_rows([c.facet_offsets for c in self.minkowski], f_max)
        # Edge segments p0 + t·e, t ∈ [0, 1]: (J, S, d).
        edges = [_hull_edges(c) for c in self.minkowski]
        s_max = max(len(e) for e in edges)
        p0 = _pad_rows(
            [c.vertices[e[:, 0]] for c, e in zip(self.minkowski, edges, strict=True)], s_max
        )
        p1 = _pad_rows(
            [c.vertices[e[:, 1]] for c, e in zip(self.minkowski, edges, strict=True)], s_max
        )
        self._p0, self._e = p0, p1 - p0
        self._ee = np.maximum(np.einsum("jsd,jsd->js", self._e, self._e), 1e-300)  # (J, S)
        self._p0e = np.einsum("jsd,jsd->js", p0, self._e)
        self._p0p0 = np.einsum("jsd,jsd->js", p0, p0)
        # Flattened for matrix products: (d, J·S), (d, J·F).
        self._p0_t = p0.reshape(-1, d).T.copy()
        self._e_t = self._e.reshape(-1, d).T.copy()
        self._fn_t = self._facet_n.reshape(-1, d).T.copy()
        self._n_obs, self._s_max, self._f_max = n_obs, s_max, f_max
        if d == 3:
            # Triangle interiors: plane n·x = c and three in-plane inward edge normals m_k with
            # x·m_k >= q_k iff the projection of x onto the plane lies inside the triangle.
            tris = [c.vertices[c.simplices] for c in self.minkowski]  # (T_j, 3, 3)
            t_max = max(len(t) for t in tris)
            tri = _pad_rows(tris, t_max)  # (J, T, 3, 3)
            tn = _pad_rows([c.facet_normals for c in self.minkowski], t_max)  # (J, T, 3)
            self._tri_n = tn
            self._tri_c = np.einsum("jtd,jtd->jt", tn, tri[:, :, 0])
            ms, qs = [], []
            for k in range(3):
                a, b = tri[:, :, k], tri[:, :, (k + 1) % 3]
                m = np.cross(tn, b - a)  # in-plane, inward for a counter-clockwise triangle
                third = tri[:, :, (k + 2) % 3]
                sign = np.sign(np.einsum("jtd,jtd->jt", m, third - a))[..., None]
                m = m * sign
                ms.append(m)
                qs.append(np.einsum("jtd,jtd->jt", m, a))
            self._tri_m_t = [m.reshape(-1, 3).T.copy() for m in ms]
            self._tri_q = [q.reshape(-1) for q in qs]
            self._tri_n_t = tn.reshape(-1, 3).T.copy()
            self._t_max = t_max

    def __call__(self, positions: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Signed distances (B, n_obstacles) in m and unit normals (B, n_obstacles, d) pointing
        from each obstacle to the robot."""
        x = np.asarray(positions, dtype=np.float64)
        if x.ndim == 1:
            x = x[None, :]
        if x.ndim != 2 or x.shape[1] != self.dimension:
            raise GeometryError(f"positions must have shape (B, {self.dimension}), got {x.shape}")
        b, j, d = len(x), self._n_obs, self.dimension
        rows = np.arange(b)[:, None]
        cols = np.arange(j)[None, :]
        # Inside test and depth: the facet with the largest n·x − o.
        viol = (x @ self._fn_t).reshape(b, j, self._f_max) - self._facet_o  # (B, J, F)
        kf = np.argmax(viol, axis=2)  # (B, J)
        depth = viol[rows, cols, kf]  # (B, J), <= 0 inside
        # Nearest edge segment (squared distances by the expanded form, for selection only).
        xe = (x @ self._e_t).reshape(b, j, self._s_max) - self._p0e  # (x − p0)·e
        t = np.clip(xe / self._ee, 0.0, 1.0)
        xx = np.einsum("bd,bd->b", x, x)[:, None, None]
        xp = (x @ self._p0_t).reshape(b, j, self._s_max)
        d2 = xx - 2.0 * xp + self._p0p0 - 2.0 * t * xe + t * t * self._ee  # (B, J, S)
        ks = np.argmin(d2, axis=2)  # (B, J)
        ts = t[rows, cols, ks]
        closest = self._p0[cols, ks] + ts[..., None] * self._e[cols, ks]  # (B, J, d)
        if d == 3:
            h = (x @ self._tri_n_t).reshape(b, j, self._t_max) - self._tri_c  # signed height
            inside_tri = np.ones(h.shape, dtype=bool)
            for m_t, q in zip(self._tri_m_t, self._tri_q, strict=True):
                inside_tri &= ((x @ m_t) - q).reshape(b, j, self._t_max) >= -1e-12
            hf = np.where(inside_tri, np.abs(h), np.inf)
            kt = np.argmin(hf, axis=2)
            face_d = hf[rows, cols, kt]
            seg_d = np.sqrt(np.maximum(d2[rows, cols, ks], 0.0))
            use_face = face_d < seg_d
            face_pt = x[:, None, :] - h[rows, cols, kt][..., None] * self._tri_n[cols, kt]
            closest = np.where(use_face[..., None], face_pt, closest)
        diff = x[:, None, :] - closest  # (B, J, d)
        surf = np.sqrt(np.einsum("bjd,bjd->bj", diff, diff))
        inside = depth <= 0.0
        dist = np.where(inside, depth, surf)
        facet_normal = self._facet_n[cols, kf]  # (B, J, d)
        use_facet = inside | (surf < 1e-12)
        with np.errstate(invalid="ignore", divide="ignore"):
            normal = np.where(use_facet[..., None], facet_normal, diff / surf[..., None])
        return dist, normal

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
