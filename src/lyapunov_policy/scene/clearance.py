"""Exact batched clearance of a translating robot to fixed convex obstacles (the paper's eq. 4).

The robot at ``x`` meets obstacle ``O`` iff ``x`` lies in the Minkowski difference
``C = O ⊕ (−R)``, so ``sd(R + x, O)`` is the signed distance from the point ``x`` to the polytope
``C``: the Euclidean distance outside, minus the distance to the nearest facet inside (exactly
EPA's penetration depth). See ``docs/scenes.md#clearance`` for why each kernel is exact.

Two kernels with one contract — ``kernel(x (B, d)) -> (sd (B, J) m, normals (B, J, d))``,
float64, unit normals pointing **from each obstacle to the robot**:

* :class:`TranslationalClearance`: 2D and 3D, every feature of every obstacle at once;
* :class:`PlanarClearance`: 2D only and several times faster (one edge per obstacle); its
  plain-float twin :meth:`PlanarClearance.components_one` serves single positions (B = 1).

:func:`clearance_for` returns the fastest exact kernel for a robot and its obstacles; it is
what :attr:`~lyapunov_policy.scene.scene.Scene.fast_clearance` holds (the modulation, rollouts
and control loops use it); :attr:`~lyapunov_policy.scene.scene.Scene.clearance` is the general
kernel behind the scene-level queries and the trajectory optimiser (docs/scenes.md#clearance).
Coal (:mod:`lyapunov_policy.scene.distance`) is the independent reference.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.errors import GeometryError
from lyapunov_policy.scene.cores import CoreFeatures, difference_features
from lyapunov_policy.scene.cores import minkowski_differences as minkowski_differences
from lyapunov_policy.scene.displace import (
    HAVE_NUMBA,
    Displaceable,
    displaced,
    merge_inputs,
    merge_polygons,
    planar_rows,
    shift_table,
)
from lyapunov_policy.scene.hull import ConvexHull

FloatArray = NDArray[np.float64]


def _check_inputs(robot: ConvexHull, obstacles: Sequence[ConvexHull], kernel: str) -> None:
    if not obstacles:
        raise GeometryError(f"{kernel} needs at least one obstacle")
    d = robot.dimension
    for obs in obstacles:
        if obs.dimension != d:
            raise GeometryError(f"obstacle {obs.name!r} is {obs.dimension}D but the robot is {d}D")


def _positions(positions: ArrayLike, d: int) -> FloatArray:
    """(B, d) float64 positions from (B, d) or (d,); GeometryError for any other shape."""
    x = np.asarray(positions, dtype=np.float64)
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2 or x.shape[1] != d:
        raise GeometryError(f"positions must have shape (B, {d}), got {x.shape}")
    return x


def _pad_rows(blocks: list[FloatArray], count: int) -> FloatArray:
    """Stack per-obstacle feature blocks (m_j, ...) into (J, count, ...), padding each block by
    repeating its first row (a duplicate never changes a min or a max)."""
    out = []
    for blk in blocks:
        reps = np.repeat(blk[:1], count - len(blk), axis=0)
        out.append(np.concatenate([blk, reps], axis=0))
    return np.stack(out)


class TranslationalClearance(Displaceable):
    """Exact batched signed distance of a translating robot to convex obstacles.

    ``robot`` keeps its rotation; ``positions`` (B, d) are robot positions (the robot frame's
    origin in the world). Each obstacle ``O_j`` becomes the Minkowski difference
    ``C_j = O_j ⊕ (−R)`` once; a query is then a point-to-polytope distance: inside, minus the
    distance to the nearest facet plane; outside, the distance to the nearest edge segment (or,
    in 3D, triangle interior). Every feature of every obstacle is evaluated with a few matrix
    products over (B, J·features); the winning feature's closest point is then recomputed
    directly, so the result is exact to rounding (no |x|² − 2x·p + |p|² cancellation).
    Rounded shapes (:mod:`~lyapunov_policy.scene.shapes`) enter through their cores: the
    distance to the core difference minus the summed radius (:attr:`radii`), exactly.
    :meth:`set_displacements` moves the obstacles.
    """

    def __init__(self, robot: ConvexHull, obstacles: Sequence[ConvexHull]) -> None:
        _check_inputs(robot, obstacles, "TranslationalClearance")
        self.dimension = robot.dimension
        self._init_obstacles(robot, obstacles)
        self._setup(self._features)
        self._base_tables: dict[str, FloatArray] | None = None  # the unmoved layout

    def _setup(self, feats: list[CoreFeatures]) -> None:
        """The padded feature arrays of ``feats`` (one per obstacle)."""
        d = self.dimension
        n_obs = len(feats)
        # Facet planes n·x <= o: (J, F, d) and (J, F).
        f_max = max(len(f.facet_offsets) for f in feats)
        self._facet_n = _pad_rows([f.facet_normals for f in feats], f_max)
        self._facet_o = _pad_rows([f.facet_offsets for f in feats], f_max)
        # Edge segments p0 + t·e, t ∈ [0, 1]: (J, S, d).
        s_max = max(len(f.edges) for f in feats)
        p0 = _pad_rows([f.edges[:, 0] for f in feats], s_max)
        p1 = _pad_rows([f.edges[:, 1] for f in feats], s_max)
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
            self._init_triangles(feats)

    def _init_triangles(self, feats: list[CoreFeatures]) -> None:
        """3D only: triangle interiors as a plane n·x = c and three in-plane inward edge
        normals m_k with x·m_k >= q_k iff the projection of x onto the plane lies inside
        (padding of a degenerate core: m_k = 0, q_k = 1, so nothing projects inside)."""
        tris = [f.triangles for f in feats]  # (T_j, 3, 3)
        t_max = max(len(t) for t in tris)
        tri = _pad_rows(tris, t_max)  # (J, T, 3, 3)
        tn = _pad_rows([f.triangle_normals for f in feats], t_max)  # (J, T, 3)
        dummy = _pad_rows([f.tri_dummy.astype(np.float64) for f in feats], t_max) > 0  # (J, T)
        self._tri_n = tn
        self._tri_c = np.einsum("jtd,jtd->jt", tn, tri[:, :, 0])
        ms, qs = [], []
        for k in range(3):
            a, b = tri[:, :, k], tri[:, :, (k + 1) % 3]
            m = np.cross(tn, b - a)  # in-plane, inward for a counter-clockwise triangle
            third = tri[:, :, (k + 2) % 3]
            sign = np.sign(np.einsum("jtd,jtd->jt", m, third - a))[..., None]
            m = m * sign
            q = np.einsum("jtd,jtd->jt", m, a)
            if dummy.any():
                m = np.where(dummy[..., None], 0.0, m)
                q = np.where(dummy, 1.0, q)
            ms.append(m)
            qs.append(q)
        self._tri_m_t = [m.reshape(-1, 3).T.copy() for m in ms]
        self._tri_q = [q.reshape(-1) for q in qs]
        self._tri_n_t = tn.reshape(-1, 3).T.copy()
        self._t_max = t_max

    def set_displacements(
        self, rotations: ArrayLike, translations: ArrayLike, *, trusted: bool = False
    ) -> None:
        """Move the obstacles: obstacle j becomes ``{R_j p + t_j : p in its scene-file
        geometry}`` (rotations (J, d, d), translations (J, d), m; identity = the scene file's
        pose; the robot keeps its rotation). Every later query is exact for the moved obstacles.
        Translations alone shift the feature tables (a few array operations); an obstacle
        with a rotation other than the identity gets its Minkowski difference rebuilt.
        GeometryError (the kernel unchanged) for a wrong shape, a non-finite value or a matrix
        that is not a rotation; ``trusted`` skips those checks for arrays the caller built and
        checked itself (float64, right shapes, finite, exact rotations)."""
        d = self.dimension
        rot, trans = self._check_displacements(rotations, translations, trusted)
        if np.array_equal(rot, np.broadcast_to(np.eye(d), rot.shape)):
            if self._base_tables is None:
                self._base_tables = self._tables()
            else:
                self._restore(self._base_tables)
            self._shift(self._base_tables, trans)
            return
        self._base_tables = self._base_tables or self._tables()
        moved = [displaced(o, rot[j], trans[j]) for j, o in enumerate(self.base_obstacles)]
        self._setup([difference_features(self.robot, o) for o in moved])

    def _tables(self) -> dict[str, FloatArray]:
        keys = ["_facet_n", "_facet_o", "_p0", "_e", "_ee", "_e_t", "_fn_t"]
        out = {k: getattr(self, k) for k in keys}
        if self.dimension == 3:
            out |= {"_tri_n": self._tri_n, "_tri_c": self._tri_c, "_tri_n_t": self._tri_n_t}
            out |= {f"_m{k}": m for k, m in enumerate(self._tri_m_t)}
            out |= {f"_q{k}": q for k, q in enumerate(self._tri_q)}
        return out

    def _restore(self, tables: dict[str, FloatArray]) -> None:
        for k in ("_facet_n", "_e", "_ee", "_e_t", "_fn_t", "_tri_n", "_tri_n_t"):
            if k in tables:
                setattr(self, k, tables[k])
        self._n_obs, self._s_max = tables["_p0"].shape[:2]
        self._f_max = tables["_facet_o"].shape[1]
        if self.dimension == 3:
            self._tri_m_t = [tables[f"_m{k}"] for k in range(3)]
            self._t_max = tables["_tri_c"].shape[1]

    def _shift(self, base: dict[str, FloatArray], t: FloatArray) -> None:
        """The unmoved tables ``base`` translated by t (J, d): offsets n·t, points + t."""
        d = self.dimension
        self._facet_o = base["_facet_o"] + np.einsum("jfd,jd->jf", base["_facet_n"], t)
        p0 = base["_p0"] + t[:, None, :]
        self._p0 = p0
        self._p0e = np.einsum("jsd,jsd->js", p0, self._e)
        self._p0p0 = np.einsum("jsd,jsd->js", p0, p0)
        self._p0_t = p0.reshape(-1, d).T.copy()
        if d == 3:
            self._tri_c = base["_tri_c"] + np.einsum("jtd,jd->jt", base["_tri_n"], t)
            tt = np.repeat(t, self._t_max, axis=0)  # (J·T, 3)
            self._tri_q = [
                base[f"_q{k}"] + np.einsum("dk,kd->k", base[f"_m{k}"], tt) for k in range(3)
            ]

    #: Positions per pass: the work arrays are (rows, obstacles, features), so a large batch is
    #: split to keep memory bounded (the rows are independent: same result).
    ROWS_PER_PASS = 2048

    def __call__(self, positions: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Signed distances (B, n_obstacles) in m and unit normals (B, n_obstacles, d) pointing
        from each obstacle to the robot."""
        x = _positions(positions, self.dimension)
        rows = self.ROWS_PER_PASS
        if len(x) <= rows:
            return self._pass(x)
        parts = [self._pass(x[i : i + rows]) for i in range(0, len(x), rows)]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def _pass(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """:meth:`__call__` on one pass of rows x (B, d)."""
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
        if self._rounded:
            dist = dist - self.radii
        if self._ellipses:
            self._ellipses.apply(x, dist, normal)
        return dist, normal

    def min_distance(self, positions: ArrayLike) -> FloatArray:
        """(B,) signed distance to the nearest obstacle."""
        return self(positions)[0].min(axis=1)

    def feature_tables(self) -> dict[str, FloatArray]:
        """The padded feature arrays of the kernel, for compiled single-state twins
        (:mod:`lyapunov_policy.deploy.fast_clearance`): facets ``fn`` (J, F, d), ``fo``
        (J, F); segments ``p0``, ``e`` (J, S, d), ``ee``, ``p0e``, ``p0p0`` (J, S); in 3D the
        triangles ``tri`` (J, T, 14) as (n, c, m_0, q_0, m_1, q_1, m_2, q_2) (2D: T = 0).
        These describe the *cores*: a twin subtracts :attr:`radii` from its distances."""
        j, d = self._n_obs, self.dimension
        if d == 3:
            parts = [self._tri_n, self._tri_c[..., None]]
            for m_t, q in zip(self._tri_m_t, self._tri_q, strict=True):
                parts += [m_t.T.reshape(j, self._t_max, 3), q.reshape(j, self._t_max, 1)]
            tri = np.concatenate(parts, axis=2)
        else:
            tri = np.zeros((j, 0, 14))
        return {
            "fn": self._facet_n,
            "fo": self._facet_o,
            "p0": self._p0,
            "e": self._e,
            "ee": self._ee,
            "p0e": self._p0e,
            "p0p0": self._p0p0,
            "tri": np.ascontiguousarray(tri),
        }


class PlanarClearance(Displaceable):
    """Exact batched signed distance of a translating 2D robot to convex obstacles.

    Same call, conventions and result (to rounding, ~1e-16 m) as :class:`TranslationalClearance`
    (the point x against each Minkowski difference C_j = O_j ⊕ (−R)), at a fraction of the
    cost: one point-to-segment distance per obstacle, on the edge whose supporting line is the
    most violated (``docs/scenes.md#clearance`` says why that edge holds the closest point).
    Inside, the signed distance is the largest facet value (EPA's penetration depth). Where the
    closest point lies inside an edge the normal is that edge's normal exactly, which stays
    accurate at distances where x − p has lost its direction to rounding (≈ 1e-12 m).

    :meth:`components` is the batched kernel, :meth:`components_one` its plain-float twin for
    one position (same arithmetic, pinned by a twin-equals-batch test).
    """

    def __init__(self, robot: ConvexHull, obstacles: Sequence[ConvexHull]) -> None:
        if robot.dimension != 2:
            raise GeometryError(f"PlanarClearance is 2D only; the robot is {robot.dimension}D")
        _check_inputs(robot, obstacles, "PlanarClearance")
        self.dimension = 2
        self._init_obstacles(robot, obstacles)
        self.n_obstacles = len(obstacles)
        self.references = np.array([o.world_reference for o in self.obstacles])  # (J, 2)
        self._base_references = self.references.copy()
        rows = [planar_rows(f) for f in self._features]
        m_max = max(len(r) for r in rows)
        table = np.zeros((self.n_obstacles, m_max, 8))
        for j, r in enumerate(rows):
            table[j, : len(r)] = r
            table[j, len(r) :, 3:] = r[0, 3:]  # padding: never the most violated facet
            table[j, len(r) :, 2] = np.inf
        self._use_table(table, np.array([len(r) for r in rows], dtype=np.int64))
        self._merge: tuple[NDArray[Any], ...] | None = None  # polygons for set_displacements
        self._merged = False  # whether the arrays are views of the merged table
        self._identity: tuple[FloatArray, NDArray[np.int64]] | None = None  # unmoved merge

    def _use_table(self, table: FloatArray, counts: NDArray[np.int64]) -> None:
        """Take the facet rows (J, M, 8) (n_x, n_y, offset, p0_x, p0_y, e_x, e_y, |e|²) with
        ``counts`` (J,) real rows each as the kernel's arrays."""
        n_obs, m_max = table.shape[:2]
        flat = table.reshape(-1, 8)
        self.facets = m_max
        self._nt = flat[:, :2].T.copy()  # (2, J·M)
        self._nx, self._ny = flat[:, 0].copy(), flat[:, 1].copy()
        self._off = flat[:, 2].copy()
        self._p0x, self._p0y = flat[:, 3].copy(), flat[:, 4].copy()
        self._ex, self._ey = flat[:, 5].copy(), flat[:, 6].copy()
        self._ee = flat[:, 7].copy()
        self._base = np.arange(n_obs) * m_max  # (J,) first flat facet of each obstacle
        self._table, self._counts = table, counts
        self._lists: list[list[tuple[float, ...]]] | None = None

    def _use_views(self, table: FloatArray, counts: NDArray[np.int64]) -> None:
        """Like :meth:`_use_table`, but every array is a view of ``table``, so that the merge
        of :meth:`set_displacements` updates the kernel in place."""
        n_obs, m_max = table.shape[:2]
        flat = table.reshape(-1, 8)
        self.facets = m_max
        self._nt = flat[:, :2].T
        self._nx, self._ny, self._off = flat[:, 0], flat[:, 1], flat[:, 2]
        self._p0x, self._p0y, self._ex, self._ey, self._ee = (flat[:, k] for k in range(3, 8))
        self._base = np.arange(n_obs) * m_max
        self._table, self._counts = table, counts
        self._lists = None
        self._merged = True

    def __setstate__(self, state: dict[str, Any]) -> None:
        # Pickling copies the views apart: tie them to the table again.
        self.__dict__.update(state)
        if self._merged:
            self._use_views(self._table, self._counts)

    def copy(self) -> PlanarClearance:
        """An independent kernel with the same current displacements (its own arrays)."""
        new = super().copy()
        assert isinstance(new, PlanarClearance)
        if new._merged:
            new._use_views(new._table, new._counts)
        return new

    @property
    def _facet_lists(self) -> list[list[tuple[float, ...]]]:
        """Per obstacle: (n_x, n_y, offset, p0_x, p0_y, e_x, e_y, |e|²) of each real facet
        (built on first use after each update, for :meth:`components_one`)."""
        if self._lists is None:
            self._lists = [
                [tuple(row) for row in self._table[j, : self._counts[j]].tolist()]
                for j in range(self.n_obstacles)
            ]
        return self._lists

    def set_displacements(
        self, rotations: ArrayLike, translations: ArrayLike, *, trusted: bool = False
    ) -> None:
        """Move the obstacles: obstacle j becomes ``{R_j p + t_j : p in its scene-file
        geometry}`` (rotations (J, 2, 2), translations (J, 2), m; the robot keeps its
        rotation). Each moved core polygon is merged with the robot's by edge angle
        (:func:`~lyapunov_policy.scene.displace.merge_polygons`, O(n + m) per obstacle, numba
        where installed); the reference points move with their obstacles. Every later query
        is exact for the moved obstacles. GeometryError (the kernel unchanged) for a wrong
        shape, a non-finite value or a matrix that is not a rotation; ``trusted`` skips those
        checks for arrays the caller built and checked itself."""
        rot, trans = self._check_displacements(rotations, translations, trusted)
        if self._merge is None:
            self._merge = merge_inputs(self.robot, self.base_obstacles)
        a_v, a_n, a_m, b_v, b_n = self._merge
        if not self._merged:
            m = a_v.shape[1] + len(b_v)
            self._use_views(np.zeros((self.n_obstacles, m, 8)), np.zeros(self.n_obstacles, int))
            self.references = self.references.copy()
        table, counts, refs = self._table, self._counts, self.references
        if not HAVE_NUMBA and np.array_equal(rot, np.broadcast_to(np.eye(2), rot.shape)):
            # Plain Python merges take ~1 ms: shift the merged identity table instead.
            if self._identity is None:
                self._identity = np.zeros_like(table), np.zeros_like(counts)
                zero = np.zeros((self.n_obstacles, 2))
                merge_polygons(a_v, a_n, a_m, b_v, b_n, rot, zero, *self._identity,
                               self._base_references, refs)  # fmt: skip
            shift_table(self._identity[0], trans, table)
            counts[:] = self._identity[1]
            refs[:] = self._base_references + trans
        else:
            merge_polygons(
                a_v, a_n, a_m, b_v, b_n, rot, trans, table, counts, self._base_references, refs
            )
        self._lists = None

    def __call__(self, positions: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Signed distances (B, J) in m and unit normals (B, J, 2), obstacle to robot."""
        sd, nx, ny = self.components(_positions(positions, 2))
        return sd, np.stack([nx, ny], axis=-1)

    def components(self, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Signed distances (B, J) and the normal's x and y components (B, J) at x (B, 2)."""
        b = len(x)
        viol = x @ self._nt - self._off  # (B, J·M): n·x − offset per facet
        k = viol.reshape(b, self.n_obstacles, self.facets).argmax(axis=2) + self._base  # (B, J)
        mv = np.take_along_axis(viol, k, axis=1)  # (B, J) largest facet value
        x0, x1 = x[:, :1], x[:, 1:2]  # (B, 1)
        ex, ey = self._ex[k], self._ey[k]
        rx, ry = x0 - self._p0x[k], x1 - self._p0y[k]
        t = np.clip((rx * ex + ry * ey) / self._ee[k], 0.0, 1.0)
        dx, dy = rx - t * ex, ry - t * ey  # x − closest point of that edge
        dist = np.sqrt(dx * dx + dy * dy)
        # Inside, or closest to the edge's interior: the normal is exactly the facet normal
        # (x − closest point loses its direction to rounding at tiny distances).
        facet = (mv <= 0.0) | ((t > 0.0) & (t < 1.0)) | (dist < 1e-12)
        sd = np.where(mv <= 0.0, mv, dist)
        with np.errstate(invalid="ignore", divide="ignore"):
            nx = np.where(facet, self._nx[k], dx / dist)
            ny = np.where(facet, self._ny[k], dy / dist)
        if self._rounded:
            sd = sd - self.radii
        if self._ellipses:
            self._ellipses.apply_planar(x, sd, nx, ny)
        return sd, nx, ny

    def components_one(self, x0: float, x1: float) -> list[tuple[float, float, float]]:
        """:meth:`components` for one position in plain Python floats (B = 1 control loops,
        where NumPy's per-call overhead would dominate): [(sd, n_x, n_y)] per obstacle."""
        out = []
        radii = self.radii.tolist() if self._rounded else None
        for j, facets in enumerate(self._facet_lists):
            best = -math.inf
            f = facets[0]
            for g in facets:
                v = g[0] * x0 + g[1] * x1 - g[2]
                if v > best:
                    best, f = v, g
            _, _, _, px, py, ex, ey, ee = f
            rx, ry = x0 - px, x1 - py
            t = (rx * ex + ry * ey) / ee
            t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
            dx, dy = rx - t * ex, ry - t * ey
            dist = math.sqrt(dx * dx + dy * dy)
            r = radii[j] if radii is not None else 0.0
            if best <= 0.0 or 0.0 < t < 1.0 or dist < 1e-12:
                out.append(((best if best <= 0.0 else dist) - r, f[0], f[1]))
            else:
                out.append((dist - r, dx / dist, dy / dist))
        if self._ellipses:
            self._ellipses.apply_one(x0, x1, out)
        return out

    def min_distance(self, positions: ArrayLike) -> FloatArray:
        """(B,) signed distance to the nearest obstacle, m."""
        return self(positions)[0].min(axis=1)

    def facet_table(self) -> tuple[FloatArray, NDArray[np.int64]]:
        """The facets of :meth:`components_one` as arrays, for compiled twins
        (:mod:`lyapunov_policy.deploy.fast_clearance`): (J, M, 8) rows (n_x, n_y, offset,
        p0_x, p0_y, e_x, e_y, |e|²) and the real facet count of each obstacle (J,). These
        describe the *cores*: a twin subtracts :attr:`radii` from its distances."""
        counts = self._counts.copy()
        table = np.zeros((self.n_obstacles, self.facets, 8))
        for j in range(self.n_obstacles):
            table[j, : counts[j]] = self._table[j, : counts[j]]
        return table, counts


#: The exact batched clearance kernels (same call, same conventions).
Clearance = TranslationalClearance | PlanarClearance


def clearance_for(robot: ConvexHull, obstacles: Sequence[ConvexHull]) -> Clearance:
    """The fastest exact kernel for ``robot`` translating among ``obstacles`` (at least one):
    :class:`PlanarClearance` in 2D, :class:`TranslationalClearance` in 3D."""
    if robot.dimension == 2:
        return PlanarClearance(robot, obstacles)
    return TranslationalClearance(robot, obstacles)
