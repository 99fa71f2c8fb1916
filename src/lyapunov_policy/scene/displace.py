"""Obstacle pose updates of the clearance kernels (``kernel.set_displacements``).

Obstacle j's geometry becomes ``{R_j p + t_j : p in its scene-file geometry}``; the robot keeps
its rotation. This module checks the displacements (:func:`check_displacements`), places the
moved hulls (:func:`displaced`) and, for :class:`~lyapunov_policy.scene.clearance.PlanarClearance`,
re-merges each moved obstacle's core polygon with the fixed robot's by edge angle (the
Minkowski sum of two convex polygons, O(n + m): :func:`merge_polygons`). The merge is compiled
with numba where it is installed (the ``fast`` extra) and runs as plain Python otherwise (the
same code; about 10× slower).
"""

from __future__ import annotations

import copy as _copy
import math
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.errors import GeometryError
from lyapunov_policy.scene.cores import CoreFeatures, c_space_hull, difference_features
from lyapunov_policy.scene.ellipse import EllipseColumns, EllipseTerms
from lyapunov_policy.scene.hull import ConvexHull
from lyapunov_policy.scene.shapes import core_of
from lyapunov_policy.scene.solid_terms import SolidTerms

FloatArray = NDArray[np.float64]
F = TypeVar("F", bound=Callable[..., Any])

_numba: Any
try:
    import numba as _numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised where numba is absent
    _numba = None
    HAVE_NUMBA = False

#: Tolerance of the rotation checks: |RᵀR − I| and |det R − 1|.
ROTATION_TOL = 1e-9


def _jit(fn: F) -> F:
    if _numba is None:  # pragma: no cover
        return fn
    compiled: F = _numba.njit(cache=True, nogil=True)(fn)
    return compiled


def check_displacements(
    rotations: ArrayLike, translations: ArrayLike, n_obs: int, d: int
) -> tuple[FloatArray, FloatArray]:
    """(n_obs, d, d) rotations and (n_obs, d) translations as float64 arrays; GeometryError
    naming the problem (and the obstacle index) for a wrong shape, a non-finite value or a
    matrix that is not a rotation (orthonormal, det +1, to :data:`ROTATION_TOL`)."""
    rot = np.asarray(rotations, dtype=np.float64)
    trans = np.asarray(translations, dtype=np.float64)
    if rot.shape != (n_obs, d, d):
        raise GeometryError(f"set_displacements: rotations must have shape {(n_obs, d, d)}, "
                            f"got {rot.shape}")  # fmt: skip
    if trans.shape != (n_obs, d):
        raise GeometryError(f"set_displacements: translations must have shape {(n_obs, d)}, "
                            f"got {trans.shape}")  # fmt: skip
    finite = finite_rows(rot, trans)
    if finite >= 0:
        raise GeometryError(f"set_displacements: obstacle {finite}: rotation or "
                            "translation is not finite")  # fmt: skip
    bad, ortho, det = pose_errors(rot, trans, ROTATION_TOL)
    if bad >= 0:
        raise GeometryError(
            f"set_displacements: obstacle {bad}: the matrix is not a rotation (|RᵀR − I| = "
            f"{ortho:.3g}, det = {det:.12g}; tolerance {ROTATION_TOL:g})"
        )
    return rot, trans


@_jit
def finite_rows(rot: Any, trans: Any) -> int:
    """The first obstacle j whose rotation (J, d, d) or translation (J, d) is not finite, or
    −1."""  # pragma: no cover
    n_obs, d = trans.shape
    for j in range(n_obs):
        for i in range(d):
            if not math.isfinite(trans[j, i]):
                return j
            for k in range(d):
                if not math.isfinite(rot[j, i, k]):
                    return j
    return -1


@_jit
def pose_errors(rot: Any, trans: Any, tol: float) -> tuple[int, float, float]:
    """(j, |RᵀR − I|, det R) of the first obstacle whose matrix is not a rotation within
    ``tol``, or (−1, 0, 1)."""  # pragma: no cover
    n_obs, d = trans.shape
    for j in range(n_obs):
        err = 0.0
        for a in range(d):
            for b in range(d):
                v = -1.0 if a == b else 0.0
                for k in range(d):
                    v += rot[j, k, a] * rot[j, k, b]
                err = max(err, abs(v))
        if d == 2:
            det = rot[j, 0, 0] * rot[j, 1, 1] - rot[j, 0, 1] * rot[j, 1, 0]
        else:
            det = (
                rot[j, 0, 0] * (rot[j, 1, 1] * rot[j, 2, 2] - rot[j, 1, 2] * rot[j, 2, 1])
                - rot[j, 0, 1] * (rot[j, 1, 0] * rot[j, 2, 2] - rot[j, 1, 2] * rot[j, 2, 0])
                + rot[j, 0, 2] * (rot[j, 1, 0] * rot[j, 2, 1] - rot[j, 1, 1] * rot[j, 2, 0])
            )
        if err > tol or abs(det - 1.0) > tol:
            return j, err, det
    return -1, 0.0, 1.0


@_jit
def planar_displacements(poses: Any, home: Any) -> tuple[Any, Any]:
    """Rotations (K, 2, 2) and translations (K, 2) that put the points ``home`` (K, 2) at the
    poses (K, 3) ``[x, y, θ]``: ``R(θ) home + t = (x, y)``, so t = (x, y) − R(θ) home."""
    k = poses.shape[0]
    rot = np.empty((k, 2, 2))
    trans = np.empty((k, 2))
    for j in range(k):
        c, s = math.cos(poses[j, 2]), math.sin(poses[j, 2])
        rot[j, 0, 0], rot[j, 0, 1], rot[j, 1, 0], rot[j, 1, 1] = c, -s, s, c
        trans[j, 0] = poses[j, 0] - (c * home[j, 0] - s * home[j, 1])
        trans[j, 1] = poses[j, 1] - (s * home[j, 0] + c * home[j, 1])
    return rot, trans


def transform_points(
    rotations: FloatArray, translations: FloatArray, points: FloatArray
) -> FloatArray:
    """(J, d) point j of ``points`` (J, d) moved by rotation j (J, d, d), translation j (J, d)."""
    if points.shape[1] == 2:
        return _transform_planar(rotations, translations, points)
    return np.einsum("jde,je->jd", rotations, points) + translations


@_jit
def _transform_planar(rot: Any, trans: Any, points: Any) -> Any:
    out = np.empty_like(points)
    for j in range(points.shape[0]):
        out[j, 0] = rot[j, 0, 0] * points[j, 0] + rot[j, 0, 1] * points[j, 1] + trans[j, 0]
        out[j, 1] = rot[j, 1, 0] * points[j, 0] + rot[j, 1, 1] * points[j, 1] + trans[j, 1]
    return out


def displaced(hull: ConvexHull, rotation: FloatArray, translation: FloatArray) -> ConvexHull:
    """``{R p + t : p in hull}`` as the same hull at a new pose (shares its coal geometry)."""
    return hull.at(rotation @ hull.position + translation, rotation @ hull.rotation)


# -- 2D: convex polygons as (ccw vertices, outward normals) ------------------------------------
def polygon_of(points: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(m, 2) counter-clockwise vertices and (m, 2) outward unit normals of the edges
    ``v_k → v_{k+1}`` of the convex hull of ``points``; a point and a segment are zero-width
    rectangles (four edges, two or four of zero length), so that a point's nearest feature is
    always on the most violated edge."""
    from scipy.spatial import ConvexHull as _Qhull
    from scipy.spatial import QhullError

    pts = np.asarray(points, dtype=np.float64)
    span = float(np.ptp(pts, axis=0).max()) if len(pts) > 1 else 0.0
    if len(pts) >= 3 and span > 0:
        try:
            v = pts[_Qhull(pts).vertices]  # counter-clockwise
            e = np.roll(v, -1, axis=0) - v
            n = np.stack([e[:, 1], -e[:, 0]], axis=1)
            return v, n / np.linalg.norm(n, axis=1, keepdims=True)
        except QhullError:
            pass
    if span == 0.0:
        p = pts[0]
        normals = np.array([[0.0, -1.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
        return np.repeat(p[None], 4, axis=0), normals
    centre = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - centre)
    t = (pts - centre) @ vt[0]
    a, b = pts[int(np.argmin(t))], pts[int(np.argmax(t))]
    u = (b - a) / np.linalg.norm(b - a)
    n = np.array([u[1], -u[0]])
    return np.stack([a, b, b, a]), np.stack([n, u, -n, -u])


@_jit
def _merge_walk(
    a_v: Any, ma: int, vx: Any, vy: Any, nx: Any, ny: Any, ang: Any, ia0: int,
    b_v: Any, b_n: Any, b_ang: Any, ib0: int, rot: Any, out: Any,
) -> int:  # fmt: skip
    """The angle-ordered walk of :func:`merge_polygons` for one obstacle: its moved vertices
    vx, vy, normals nx, ny and normal angles ``ang`` (first edge ia0), the fixed polygon's
    (first edge ib0); writes the facet rows of the sum into out (M, 8), returns their
    count."""  # pragma: no cover
    r00, r01, r10, r11 = rot
    mb = b_v.shape[0]
    i, k, row = 0, 0, 0
    while i < ma or k < mb:
        ia = (ia0 + i) % ma
        ib = (ib0 + k) % mb
        aa = ang[ia] if i < ma else math.inf
        ab = b_ang[ib] if k < mb else math.inf
        px = vx[ia] + b_v[ib, 0]  # the current vertex: one vertex of each polygon
        py = vy[ia] + b_v[ib, 1]
        ex, ey, fx, fy = 0.0, 0.0, 0.0, 0.0
        if aa <= ab:
            ia1 = (ia + 1) % ma
            x, y = a_v[ia1, 0] - a_v[ia, 0], a_v[ia1, 1] - a_v[ia, 1]
            ex, ey = r00 * x + r01 * y, r10 * x + r11 * y
            fx, fy = nx[ia], ny[ia]
            i += 1
        if ab <= aa:  # equal angles: one merged edge
            ib1 = (ib + 1) % mb
            ex += b_v[ib1, 0] - b_v[ib, 0]
            ey += b_v[ib1, 1] - b_v[ib, 1]
            if ab < aa:
                fx, fy = b_n[ib, 0], b_n[ib, 1]
            k += 1
        out[row, 0] = fx
        out[row, 1] = fy
        out[row, 2] = fx * px + fy * py
        out[row, 3] = px
        out[row, 4] = py
        out[row, 5] = ex
        out[row, 6] = ey
        out[row, 7] = max(ex * ex + ey * ey, 1e-300)
        row += 1
    return row


@_jit
def merge_polygons(
    a_v: Any,
    a_n: Any,
    a_m: Any,
    b_v: Any,
    b_n: Any,
    rot: Any,
    trans: Any,
    out: Any,
    rows: Any,
    refs0: Any,
    refs: Any,
) -> None:
    """Minkowski sums ``(R_j A_j + t_j) ⊕ B`` by edge angle, written as facet rows.

    a_v, a_n (J, MA, 2): the obstacles' ccw vertices and edge normals (a_m (J,) real rows); b_v,
    b_n (MB, 2) the fixed polygon's; rot (J, 2, 2), trans (J, 2). out (J, M, 8), M >= MA + MB:
    per facet (n_x, n_y, offset, p0_x, p0_y, e_x, e_y, |e|²), padded with offset +inf (never
    the most violated facet); rows (J,) receives the real row counts, refs (J, 2) the moved
    reference points ``R_j refs0_j + t_j``. Each vertex is the sum of one vertex of each
    polygon (one rounding); edges of equal angle are merged, so no zero-length facet shares a
    line with a long one."""  # pragma: no cover
    n_obs = a_v.shape[0]
    mb = b_v.shape[0]
    b_ang = np.empty(mb)
    ib0 = 0
    for k in range(mb):
        b_ang[k] = math.atan2(b_n[k, 1], b_n[k, 0])
        if b_ang[k] < b_ang[ib0]:
            ib0 = k
    ma_max = a_v.shape[1]
    vx = np.empty(ma_max)
    vy = np.empty(ma_max)
    nx = np.empty(ma_max)
    ny = np.empty(ma_max)
    ang = np.empty(ma_max)
    for j in range(n_obs):
        ma = a_m[j]
        r00, r01, r10, r11 = rot[j, 0, 0], rot[j, 0, 1], rot[j, 1, 0], rot[j, 1, 1]
        refs[j, 0] = r00 * refs0[j, 0] + r01 * refs0[j, 1] + trans[j, 0]
        refs[j, 1] = r10 * refs0[j, 0] + r11 * refs0[j, 1] + trans[j, 1]
        ia0 = 0
        for i in range(ma):
            x, y = a_v[j, i, 0], a_v[j, i, 1]
            vx[i] = r00 * x + r01 * y + trans[j, 0]
            vy[i] = r10 * x + r11 * y + trans[j, 1]
            x, y = a_n[j, i, 0], a_n[j, i, 1]
            nx[i] = r00 * x + r01 * y
            ny[i] = r10 * x + r11 * y
            ang[i] = math.atan2(ny[i], nx[i])
            if ang[i] < ang[ia0]:
                ia0 = i
        rot_j = (r00, r01, r10, r11)
        row = _merge_walk(a_v[j], ma, vx, vy, nx, ny, ang, ia0, b_v, b_n, b_ang, ib0, rot_j, out[j])
        rows[j] = row
        for r in range(row, out.shape[1]):
            for c in range(8):
                out[j, r, c] = out[j, 0, c]
            out[j, r, 0] = 0.0
            out[j, r, 1] = 0.0
            out[j, r, 2] = math.inf


def shift_table(base: FloatArray, trans: FloatArray, out: FloatArray) -> None:
    """The facet rows ``base`` (J, M, 8) of :func:`merge_polygons` translated by trans (J, 2),
    written into ``out``: offsets + n·t, segment starts + t (the NumPy path of a translation;
    padding rows keep offset +inf)."""
    out[:] = base
    out[:, :, 3:5] += trans[:, None, :]
    out[:, :, 2] += np.einsum("jmd,jd->jm", base[:, :, :2], trans)


class Displaceable:
    """What both kernels share: the scene-file obstacles, their current displacements, the
    C-space hulls and moved obstacles built on demand, and :meth:`copy`."""

    robot: ConvexHull
    base_obstacles: tuple[ConvexHull, ...]
    _features: list[CoreFeatures]
    _minkowski: list[ConvexHull] | None
    _moved: tuple[FloatArray, FloatArray] | None  # (rotations, translations) or None

    def _init_obstacles(self, robot: ConvexHull, obstacles: Sequence[ConvexHull]) -> None:
        self.robot = robot
        self.base_obstacles = tuple(obstacles)
        self._features = [difference_features(robot, o) for o in obstacles]
        self._minkowski = None
        self._moved = None
        self._obstacles: tuple[ConvexHull, ...] | None = self.base_obstacles
        self.radii = np.array([f.radius for f in self._features])  # (J,) m, summed radii
        self._rounded = bool(np.any(self.radii > 0.0))
        # Exact ellipse obstacles: their columns are overwritten with the exact terms.
        self._ellipses = EllipseColumns(robot, obstacles)

    @property
    def ellipse_terms(self) -> list[EllipseTerms | SolidTerms | None]:
        """Per obstacle at the current placement: the exact terms of a curved C-space obstacle
        (:class:`~lyapunov_policy.scene.ellipse.EllipseTerms` in 2D,
        :class:`~lyapunov_policy.scene.solid_terms.SolidTerms` in 3D: support function
        ``c·u + ‖Aᵀu‖ (+ ‖A₂ᵀu‖) + max_i p_i·u + r‖u‖``), None for a polytope or rounded pair
        (whose exact C-space obstacle is :attr:`cores` with :attr:`radii`)."""
        out: list[EllipseTerms | SolidTerms | None] = [None] * len(self.base_obstacles)
        for j, t in zip(self._ellipses.index, self._ellipses.terms, strict=True):
            out[j] = t
        return out

    @property
    def obstacles(self) -> tuple[ConvexHull, ...]:
        """The obstacles at their current placement (the scene file's until
        :meth:`set_displacements`)."""
        if self._obstacles is None:
            assert self._moved is not None
            rot, trans = self._moved
            self._obstacles = tuple(
                displaced(o, rot[j], trans[j]) for j, o in enumerate(self.base_obstacles)
            )
        return self._obstacles

    @property
    def minkowski(self) -> list[ConvexHull]:
        """The C-space obstacles ``C_j`` at the current placement (world frame, built on first
        use after each :meth:`set_displacements`)."""
        if self._minkowski is None:
            if self._moved is None:
                feats = self._features
            else:
                feats = [difference_features(self.robot, o) for o in self.obstacles]
            self._minkowski = [
                c_space_hull(f, f"{o.name}⊖robot")
                for f, o in zip(feats, self.obstacles, strict=True)
            ]
        return self._minkowski

    @property
    def cores(self) -> list[FloatArray]:
        """(k_j, d) extreme points of each core ``O_c ⊕ (−R_c)`` at the current placement:
        with :attr:`radii`, the exact C-space obstacles (their support function is
        ``max_c n·c + r_j ‖n‖``)."""
        if self._moved is None:
            return [f.points for f in self._features]
        return [difference_features(self.robot, o).points for o in self.obstacles]

    def _check_displacements(
        self, rotations: ArrayLike, translations: ArrayLike, trusted: bool = False
    ) -> tuple[FloatArray, FloatArray]:
        """The displacements as float64 arrays, checked (:func:`check_displacements`) unless
        ``trusted``: the caller built them itself as float64 arrays of the right shapes, finite,
        with exact rotations (a perception loop's ``ModulatedPolicy.update``, which validates
        the poses it was given and builds the matrices from angles)."""
        if trusted:
            rot, trans = np.asarray(rotations), np.asarray(translations)
        else:
            rot, trans = check_displacements(
                rotations, translations, len(self.base_obstacles), self.robot.dimension
            )
        self._moved = (rot.copy(), trans.copy())
        self._minkowski = None
        self._obstacles = None
        if self._ellipses:
            self._ellipses.move(self.obstacles)
        return rot, trans

    def copy(self) -> Displaceable:
        """An independent kernel with the same current displacements (its own arrays)."""
        new = _copy.copy(self)
        for k, v in vars(self).items():
            if isinstance(v, np.ndarray):
                setattr(new, k, v.copy())
            elif isinstance(v, list):
                setattr(new, k, list(v))
            elif isinstance(v, EllipseColumns):
                setattr(new, k, v.copy())
        return new


def planar_rows(feat: CoreFeatures) -> FloatArray:
    """(m, 8) facet rows (n_x, n_y, offset, p0_x, p0_y, e_x, e_y, |e|²) of a 2D core: the hull's
    facets (facet k is the edge simplices[k]), or a degenerate core's zero-width rectangle."""
    if feat.hull is not None:
        c = feat.hull
        seg = c.vertices[c.simplices]  # (m, 2, 2)
        normals, offsets = c.facet_normals, c.facet_offsets
    else:
        v, normals = polygon_of(feat.points)
        seg = np.stack([v, np.roll(v, -1, axis=0)], axis=1)
        offsets = np.einsum("kd,kd->k", normals, v)
    e = seg[:, 1] - seg[:, 0]
    ee = np.maximum(np.einsum("kd,kd->k", e, e), 1e-300)
    return np.column_stack([normals, offsets, seg[:, 0], e, ee])


def merge_inputs(robot: ConvexHull, obstacles: Sequence[ConvexHull]) -> tuple[NDArray[Any], ...]:
    """The polygons :func:`merge_polygons` takes: each obstacle's world core (padded (J, MA,
    2) vertices and normals, (J,) counts) and the robot's negated, rotated core (MB, 2)."""
    polys = [polygon_of(core_of(o) @ o.rotation.T + o.position) for o in obstacles]
    ma = max(len(v) for v, _ in polys)
    a_v = np.zeros((len(polys), ma, 2))
    a_n = np.zeros((len(polys), ma, 2))
    for j, (v, n) in enumerate(polys):
        a_v[j, : len(v)], a_n[j, : len(v)] = v, n
    b_v, b_n = polygon_of(-(core_of(robot) @ robot.rotation.T))
    counts = np.array([len(v) for v, _ in polys], dtype=np.int64)
    return a_v, a_n, counts, b_v, b_n
