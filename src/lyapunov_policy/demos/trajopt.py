"""Demonstrations by trajectory optimization (the paper's Section III-A), through CasADi + IPOPT.

For a start ``x0`` the planner solves, with N via points and one fixed time step ``dt``,

    min  Σ_n ‖x[n+1] − x[n]‖²
    s.t. x[0] = x0,  x[N] = x_g,  x− ≤ x[n] ≤ x+,  |x[n+1] − x[n]| ≤ v_max·dt  (per axis),
         the robot keeps sd ≥ d_safe from every obstacle along the *whole* path.

**Objective.** The paper minimises the path length Σ‖Δx‖. Its gradient is undefined where a
step vanishes and its minimisers are not unique (any spacing of the points along the shortest
path is optimal), which makes IPOPT stall. The squared steps Σ‖Δx‖² have the same minimising
path (for a fixed path, Cauchy–Schwarz gives Σ‖Δx‖² ≥ L²/N with equality for evenly spaced
points, so the minimiser is the shortest path traversed at constant speed) and are smooth and
strictly convex in the positions.

**Clearance over whole segments** (``formulation="segment"``, the default). The robot ``R``
translates; it meets obstacle ``O_j`` at ``x`` iff ``x`` lies in the Minkowski difference
``C_j = O_j ⊕ (−R)`` (:class:`~lyapunov_policy.scene.geometry.TranslationalClearance`), and
``sd(R + x, O_j) = dist(x, C_j)`` outside ``C_j``. For every segment n and obstacle j the
optimizer carries a hyperplane ``(a_nj, b_nj)`` with

    ‖a‖² ≤ 1,   a·x[n] − b ≥ d_safe,   a·x[n+1] − b ≥ d_safe,   a·c − b ≤ 0  ∀ vertices c of C_j.

*Claim:* then every robot position on the segment keeps ``sd ≥ d_safe`` from ``O_j``.
*Proof:* a point of the segment is ``x = (1−t)x[n] + t·x[n+1]``, ``t ∈ [0, 1]``, so by linearity
``a·x − b ≥ d_safe``. Every point ``c ∈ C_j`` is a convex combination of its vertices, so
``a·c − b ≤ 0``. Hence ``a·(x − c) ≥ d_safe`` and, by Cauchy–Schwarz,
``‖x − c‖ ≥ a·(x − c)/‖a‖ ≥ d_safe/‖a‖ ≥ d_safe`` for every ``c ∈ C_j``: ``dist(x, C_j) ≥ d_safe``
(in particular ``x ∉ C_j``), i.e. ``sd(R + x, O_j) ≥ d_safe``. ∎ Conversely, a segment that
keeps distance ≥ d_safe from the convex ``C_j`` is separated from it by a hyperplane with this
margin (separating hyperplane theorem for the convex hull of the segment and ``C_j``), so the
constraints lose no feasible path. Sizes per segment and obstacle: d + 1 variables,
3 + |vertices of C_j| constraints.

``formulation="via_points"`` keeps one such hyperplane per interior via point and constrains only
``a·x[n] − b ≥ d_safe``: the usual "constraints at the via points" formulation, which lets the
path cut corners between via points. It is kept for the benchmark's comparison and the tests.

**Initial guess.** A straight line through an obstacle makes IPOPT report infeasibility. The
planner builds once per scene an occupancy grid of cells at least ``d_safe`` + half a cell
diagonal from every obstacle (so every grid edge between free cells is collision-free, since
the signed distance is 1-Lipschitz in the translation), runs one Dijkstra search from the goal
that serves every start, shortens the grid path by string pulling, and resamples it to N+1
evenly spaced points. Hyperplanes start as the supporting hyperplanes of ``C_j`` at the points
nearest to each segment's midpoint.

**Verification** (:func:`verify_trajectory`) uses a different code path than the optimizer's
constraints: coal's GJK/EPA signed distance between the placed robot hull and every obstacle at
every via point and at sub-samples of every segment (≥ d_safe − 1e-6), plus the limits and the
end points. A solve that IPOPT reports as successful but that fails verification is a failure.
"""

from __future__ import annotations

import math
import threading
import time
import weakref
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.errors import StartError, TrajOptError
from lyapunov_policy.scene.geometry import signed_distance
from lyapunov_policy.scene.scene import Scene
from lyapunov_policy.settings import build_settings

FloatArray = NDArray[np.float64]

FORMULATIONS = ("segment", "via_points")
#: IPOPT return statuses that count as a solution (still subject to verification).
IPOPT_SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
#: Status of a start that the occupancy-grid search cannot connect to the goal (IPOPT not run).
NO_PATH = "No_Path_On_Grid"
#: Verification tolerance on the signed distance, m.
VERIFY_TOL = 1e-6


@dataclass(frozen=True)
class TrajOptSettings:
    """Trajectory optimization settings (``plan_demonstration(..., settings=...)``)."""

    via_points: int | None = None  # N (N+1 positions); None: scene.demonstrations.via_points
    formulation: str = "segment"  # "segment": whole-path clearance; "via_points": at via points
    duration: float | None = None  # T = N·dt in s; None: scene's, else from the longest path
    duration_margin: float = 1.25  # T = margin · (longest grid path) / (N · min v_max)
    clearance_margin: float = 1e-5  # optimizer keeps d_safe + this, m (absorbs IPOPT's tol)
    max_iter: int = 300  # IPOPT iteration limit
    tol: float = 1e-6  # IPOPT convergence tolerance
    constr_viol_tol: float = 1e-7  # IPOPT absolute constraint violation tolerance
    graph_step: float | None = None  # occupancy grid cell, m; None: scale/150 (2D), scale/40 (3D)
    verify_samples: int = 8  # coal sub-samples per segment (between its end points)
    mu_strategy: str = "adaptive"  # IPOPT barrier update ("adaptive": ~half the iterations)
    mu_oracle: str = "probing"  # adaptive mu oracle ("probing": ~15 % faster than the default)


def trajopt_settings(base: TrajOptSettings | None = None, **overrides: Any) -> TrajOptSettings:
    """:class:`TrajOptSettings` with keyword overrides (unknown keys raise); validated."""
    s = build_settings(TrajOptSettings, base, **overrides)
    if s.formulation not in FORMULATIONS:
        raise TrajOptError(
            f"TrajOptSettings.formulation must be one of {', '.join(FORMULATIONS)}, "
            f"got {s.formulation!r}"
        )
    if s.mu_strategy not in ("adaptive", "monotone"):
        raise TrajOptError(
            f"TrajOptSettings.mu_strategy must be 'adaptive' or 'monotone', got {s.mu_strategy!r}"
        )
    if s.mu_oracle not in ("probing", "quality-function", "loqo"):
        raise TrajOptError(
            "TrajOptSettings.mu_oracle must be 'probing', 'quality-function' or 'loqo', "
            f"got {s.mu_oracle!r}"
        )
    if s.via_points is not None and s.via_points < 2:
        raise TrajOptError(f"TrajOptSettings.via_points must be >= 2, got {s.via_points}")
    for name in ("duration_margin", "max_iter", "tol", "constr_viol_tol", "verify_samples"):
        if not getattr(s, name) > 0:
            raise TrajOptError(f"TrajOptSettings.{name} must be > 0, got {getattr(s, name)}")
    for name in ("duration", "graph_step"):
        v = getattr(s, name)
        if v is not None and not (v > 0 and math.isfinite(v)):
            raise TrajOptError(f"TrajOptSettings.{name} must be > 0 or None, got {v}")
    if s.clearance_margin < 0:
        raise TrajOptError(
            f"TrajOptSettings.clearance_margin must be >= 0, got {s.clearance_margin}"
        )
    return s


@dataclass(frozen=True)
class Verification:
    """Outcome of :func:`verify_trajectory` (coal signed distances, limits, end points)."""

    ok: bool
    min_distance: float  # m, smallest coal signed distance found (inf: no obstacles)
    queries: int  # coal distance queries made
    message: str = ""  # what failed ("" when ok)


@dataclass(frozen=True, eq=False)
class TrajOptResult:
    """One trajectory optimization. ``success`` = IPOPT succeeded *and* verification passed."""

    start: FloatArray  # (d,) m
    positions: FloatArray  # (N+1, d) m, x[0] = start, x[N] = goal
    velocities: FloatArray  # (N+1, d) m/s, v[n] = (x[n+1] − x[n])/dt, last row 0 (at the goal)
    dt: float  # s
    status: str  # IPOPT's return status (or NO_PATH when the grid search found no path)
    solver_success: bool  # IPOPT's own verdict
    iterations: int  # IPOPT iterations
    solve_time: float  # s, wall time of IPOPT
    total_time: float  # s, wall time of the whole plan: initial guess + IPOPT + verification
    verification: Verification
    formulation: str = "segment"
    cpu_time: float = 0.0  # s, CPU time of this process for the whole plan
    info: dict[str, Any] = field(default_factory=dict)  # objective, path_length (m)

    @property
    def success(self) -> bool:
        return self.solver_success and self.verification.ok

    @property
    def reason(self) -> str:
        """Why the result is a failure ("" on success)."""
        if not self.solver_success:
            return f"solver: {self.status}"
        return "" if self.verification.ok else f"verification: {self.verification.message}"


# --------------------------------------------------------------------------------------------
# Verification (coal, independent of the optimizer's hyperplanes)
# --------------------------------------------------------------------------------------------


def verify_trajectory(
    scene: Scene,
    positions: ArrayLike,
    velocities: ArrayLike | None = None,
    dt: float | None = None,
    samples_per_segment: int = 8,
    tol: float = VERIFY_TOL,
) -> Verification:
    """Check a trajectory ``positions`` (N+1, d) against ``scene`` with coal.

    * clearance: the coal signed distance between the robot hull placed at every via point and
      every obstacle hull, and at ``samples_per_segment`` evenly spaced interior points of every
      segment, is ≥ d_safe − ``tol``. A segment whose end-point distances to an obstacle are both
      ≥ d_safe + half its length is certified without sub-samples: sd is 1-Lipschitz in the
      translation, so sd ≥ (sd(x[n]) + sd(x[n+1]) − length)/2 ≥ d_safe all along it;
    * the positions lie in [lower, upper] (± ``tol``), the velocities (N+1, d) respect the
      per-axis limit (relative ``tol``) and equal (x[n+1] − x[n])/dt, the last row is 0;
    * the last position is the goal (within ``tol``).
    """
    x = np.asarray(positions, dtype=np.float64)
    d = scene.dimension
    if x.ndim != 2 or x.shape[1] != d or len(x) < 2:
        return Verification(False, -np.inf, 0, f"positions have shape {x.shape}, need (N+1, {d})")
    if not np.all(np.isfinite(x)):
        return Verification(False, -np.inf, 0, "positions contain NaN or infinite values")
    problems: list[str] = []
    err = float(np.linalg.norm(x[-1] - scene.goal))
    if err > tol:
        problems.append(f"ends {err:.3g} m from the goal")
    out = ~scene.within_limits(x, tol=tol)
    if out.any():
        problems.append(
            f"via point {int(np.argmax(out))} {x[out][0].tolist()} is outside the limits"
        )
    if velocities is not None:
        v = np.asarray(velocities, dtype=np.float64)
        if v.shape != x.shape:
            problems.append(f"velocities have shape {v.shape}, positions {x.shape}")
        else:
            fast = np.abs(v) > scene.velocity_limit * (1 + tol) + tol
            if fast.any():
                n = int(np.argwhere(fast)[0][0])
                problems.append(f"velocity {v[n].tolist()} at step {n} exceeds the limit")
            if np.any(v[-1] != 0):
                problems.append("the last velocity (at the goal) is not 0")
            if dt is not None:
                fd = np.diff(x, axis=0) / dt
                gap = float(np.max(np.abs(fd - v[:-1]))) if len(fd) else 0.0
                if gap > tol * max(1.0, float(np.max(np.abs(v)))):
                    problems.append(f"velocities differ from (x[n+1] − x[n])/dt by {gap:.3g}")
    min_d = np.inf
    queries = 0
    if scene.obstacles:
        robot = scene.robot
        dsafe = scene.safety_distance - tol
        hulls = scene.obstacle_hulls
        ends = np.empty((len(x), len(hulls)))
        for n, xn in enumerate(x):
            placed = robot.at(xn)
            for j, obs in enumerate(hulls):
                ends[n, j] = signed_distance(placed, obs).distance
        queries += ends.size
        min_d = float(ends.min())
        seg_len = np.linalg.norm(np.diff(x, axis=0), axis=1)  # (N,)
        need = np.minimum(ends[:-1], ends[1:]) < scene.safety_distance + 0.5 * seg_len[:, None]
        t = np.arange(1, samples_per_segment + 1) / (samples_per_segment + 1)
        for n, j in np.argwhere(need):
            obs = hulls[j]
            for tk in t:
                dist = signed_distance(robot.at(x[n] + tk * (x[n + 1] - x[n])), obs).distance
                queries += 1
                min_d = min(min_d, dist)
        if min_d < dsafe:
            problems.append(
                f"clearance {min_d:.4g} m < d_safe = {scene.safety_distance} m (coal, via points "
                "and segment sub-samples)"
            )
    return Verification(not problems, min_d, queries, "; ".join(problems))


# --------------------------------------------------------------------------------------------
# Occupancy grid + Dijkstra from the goal (initial guesses, path lengths for dt)
# --------------------------------------------------------------------------------------------


class _GridGraph:
    """Inflated occupancy grid with one Dijkstra search from the goal."""

    def __init__(self, scene: Scene, step: float | None) -> None:
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import dijkstra

        d = scene.dimension
        h = float(step) if step is not None else scene.scale / (150.0 if d == 2 else 40.0)
        self.scene, self.h, self.d = scene, h, d
        self.dsafe = scene.safety_distance
        axes = [
            np.arange(lo, hi + 1e-9, h) for lo, hi in zip(scene.lower, scene.upper, strict=True)
        ]
        self.shape = tuple(len(a) for a in axes)
        self.origin = scene.lower.copy()
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d)  # (G, d)
        self.points = pts
        self.field = scene.min_distance(pts)  # (G,) m
        # Half a cell diagonal: every grid edge (length <= h·sqrt(d)) between free cells keeps
        # every point within that distance of a free end, so it stays >= d_safe.
        self.margin = 0.5 * h * math.sqrt(d)
        free = self.field >= self.dsafe + self.margin
        self.free = free
        g = len(pts)
        idx = np.arange(g).reshape(self.shape)
        rows, cols, weights = [], [], []
        offsets = np.stack(np.meshgrid(*[[-1, 0, 1]] * d, indexing="ij"), -1).reshape(-1, d)
        for off in offsets:
            if tuple(off) <= (0,) * d:  # each undirected edge once
                continue
            src = [slice(max(0, -o), s - max(0, o)) for o, s in zip(off, self.shape, strict=True)]
            dst = [slice(max(0, o), s - max(0, -o)) for o, s in zip(off, self.shape, strict=True)]
            a, b = idx[tuple(src)].ravel(), idx[tuple(dst)].ravel()
            ok = free[a] & free[b]
            rows.append(a[ok])
            cols.append(b[ok])
            weights.append(np.full(int(ok.sum()), h * float(np.linalg.norm(off))))
        # The goal is an extra node joined to nearby free cells by checked straight segments.
        self.goal_node = g
        near, dist = self._attach(scene.goal.reshape(1, d))
        ok = near[0] >= 0
        rows.append(np.full(int(ok.sum()), g))
        cols.append(near[0][ok])
        weights.append(dist[0][ok])
        r, c, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)
        graph = coo_matrix((w, (r, c)), shape=(g + 1, g + 1)).tocsr()
        self.cost, self.pred = dijkstra(graph, directed=False, indices=g, return_predecessors=True)

    def _attach(self, p: FloatArray) -> tuple[NDArray[np.intp], FloatArray]:
        """Cells (B, C) within two cells of each point of ``p`` (B, d) that are free and joined
        to it by a straight segment keeping sd ≥ d_safe (-1 where not), and their distances
        (B, C) in m (inf where not).

        A segment of length L from p to q is certified when sd(p) + sd(q) − L ≥ 2·d_safe (sd is
        1-Lipschitz, so on the segment sd ≥ (sd(p) + sd(q) − L)/2); the rest are sampled.
        """
        offsets = np.stack(np.meshgrid(*[np.arange(-2, 3)] * self.d, indexing="ij"), -1)
        cells = np.round((p - self.origin) / self.h).astype(int)[:, None, :]
        cells = cells + offsets.reshape(1, -1, self.d)  # (B, C, d)
        inside = np.all((cells >= 0) & (cells < np.array(self.shape)), axis=2)
        cells = np.where(inside[..., None], cells, 0)
        flat = np.ravel_multi_index(tuple(np.moveaxis(cells, -1, 0)), self.shape)  # (B, C)
        q = self.points[flat]  # (B, C, d)
        length = np.linalg.norm(q - p[:, None, :], axis=2)  # (B, C)
        sd_p = self.scene.min_distance(p)  # (B,)
        ok = inside & self.free[flat]
        certified = sd_p[:, None] + self.field[flat] - length >= 2.0 * self.dsafe
        check = np.flatnonzero(ok & ~certified)
        if check.size:
            t = np.linspace(0.0, 1.0, 9)[None, :, None]
            p_rep = np.broadcast_to(p[:, None, :], q.shape).reshape(-1, self.d)[check]
            q_chk = q.reshape(-1, self.d)[check]
            samples = p_rep[:, None, :] + t * (q_chk - p_rep)[:, None, :]  # (K, 9, d)
            clear = self.scene.min_distance(samples.reshape(-1, self.d)).reshape(-1, 9)
            ok.flat[check] = clear.min(axis=1) >= self.dsafe
        return np.where(ok, flat, -1), np.where(ok, length, np.inf)

    def path_lengths(self, starts: FloatArray) -> FloatArray:
        """(B,) length of the grid path from each start (B, d) to the goal, m (inf: none)."""
        near, dist = self._attach(np.atleast_2d(starts))
        total = dist + np.where(near >= 0, self.cost[np.maximum(near, 0)], np.inf)
        return total.min(axis=1)

    def path_length(self, start: FloatArray) -> float:
        """Length of the grid path from ``start`` (d,) to the goal, m (inf: not connected)."""
        return float(self.path_lengths(np.reshape(start, (1, -1)))[0])

    def path(self, start: FloatArray) -> FloatArray | None:
        """(K, d) shortened collision-free polyline from ``start`` to the goal, or None."""
        near, dist = self._attach(np.reshape(start, (1, -1)))
        total = dist[0] + np.where(near[0] >= 0, self.cost[np.maximum(near[0], 0)], np.inf)
        k = int(np.argmin(total))
        if not math.isfinite(total[k]):
            return None
        nodes = [int(near[0, k])]
        while nodes[-1] != self.goal_node:
            nodes.append(int(self.pred[nodes[-1]]))
        pts = np.vstack([start, self.points[nodes[:-1]], self.scene.goal])
        # Keep only the turns of the grid path: the straight runs between them are grid edges
        # (collision-free), and string pulling then has a few candidates instead of hundreds.
        step = np.diff(pts, axis=0)
        turn = np.any(np.abs(np.diff(step, axis=0)) > 1e-9 * self.h, axis=1)
        pts = pts[np.concatenate([[True], turn, [True]])]
        return self._shorten(pts)

    def _lower_bound(self, p: FloatArray) -> FloatArray:
        """(B,) lower bound of the signed distance at points (B, d): field at the nearest grid
        point minus the distance to it (1-Lipschitz)."""
        cell = np.clip(
            np.round((p - self.origin) / self.h).astype(int), 0, np.array(self.shape) - 1
        )
        q = self.origin + cell * self.h
        flat = np.ravel_multi_index(tuple(cell.T), self.shape)
        return self.field[flat] - np.linalg.norm(p - q, axis=1)

    def _shorten(self, pts: FloatArray) -> FloatArray:
        """String pulling: from each kept point jump to the farthest later point whose straight
        segment provably keeps sd ≥ d_safe (grid lower bound, samples every h/2)."""
        keep = [0]
        i, k = 0, len(pts)
        while i < k - 1:
            cand = np.arange(i + 1, k)
            seg = pts[cand] - pts[i]  # (C, d)
            n_s = max(2, int(np.ceil(np.linalg.norm(seg, axis=1).max() / (0.5 * self.h))) + 1)
            t = np.linspace(0.0, 1.0, n_s)
            samples = pts[i] + t[None, :, None] * seg[:, None, :]  # (C, S, d)
            lb = self._lower_bound(samples.reshape(-1, self.d)).reshape(len(cand), n_s)
            seg_len = np.linalg.norm(seg, axis=1)
            slack = 0.5 * seg_len / (n_s - 1)  # between samples
            ok = np.all(lb[:, 1:-1] - slack[:, None] >= self.dsafe, axis=1) if n_s > 2 else None
            visible = np.flatnonzero(ok) if ok is not None else np.zeros(0, dtype=int)
            j = int(cand[visible[-1]]) if visible.size else i + 1
            keep.append(j)
            i = j
        return pts[keep]


def resample(polyline: ArrayLike, n_points: int) -> FloatArray:
    """(n_points, d) points evenly spaced by arc length along ``polyline`` (K, d)."""
    p = np.asarray(polyline, dtype=np.float64)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    if s[-1] == 0:
        return np.repeat(p[:1], n_points, axis=0)
    target = np.linspace(0.0, s[-1], n_points)
    return np.column_stack([np.interp(target, s, p[:, i]) for i in range(p.shape[1])])


# --------------------------------------------------------------------------------------------
# The NLP
# --------------------------------------------------------------------------------------------


def check_start(scene: Scene, start: ArrayLike) -> FloatArray:
    """The start as a (d,) array; raises :class:`StartError` (naming the start) when it is not
    ``d`` finite numbers, is outside the limits, or is closer than d_safe to an obstacle."""
    x = np.asarray(start, dtype=np.float64).ravel()
    d = scene.dimension
    if x.shape != (d,) or not np.all(np.isfinite(x)):
        raise StartError(f"start {np.asarray(start).tolist()} must be {d} finite numbers")
    if not scene.within_limits(x)[0]:
        raise StartError(
            f"start {x.tolist()} is outside the limits {scene.lower.tolist()} .. "
            f"{scene.upper.tolist()} of scene {scene.name!r}"
        )
    dist = float(scene.min_distance(x)[0])
    if dist < scene.safety_distance:
        raise StartError(
            f"start {x.tolist()}: the robot is {dist:.4g} m from an obstacle of scene "
            f"{scene.name!r}, closer than safety_distance = {scene.safety_distance} m"
        )
    return x


class Planner:
    """Trajectory optimizer for one scene: the occupancy graph and the CasADi/IPOPT solver are
    built once (``nlpsol`` with ``expand``); the start and dt are parameters of each solve.
    """

    def __init__(self, scene: Scene, settings: TrajOptSettings | None = None) -> None:
        self.scene = scene
        self.settings = settings if settings is not None else trajopt_settings()
        s = self.settings
        self.N = int(s.via_points or scene.demonstrations.via_points)
        self.d = scene.dimension
        self.graph = _GridGraph(scene, s.graph_step)
        self.c_vertices = (
            [c.vertices for c in scene.clearance.minkowski] if scene.clearance is not None else []
        )
        self._J = len(self.c_vertices)
        self._n_h = self.N if self.settings.formulation == "segment" else self.N - 1
        self._n_x = (self.N - 1) * self.d
        self._default_duration: float | None = None  # s, see default_dt
        self._solver: Any = None  # built on first use (the graph alone serves duration_for)
        self._lock = threading.Lock()  # one solve at a time (Dask runs tasks in threads)

    @property
    def solver(self) -> Any:
        """The CasADi ``nlpsol`` (IPOPT), built once."""
        if self._solver is None:
            self._build()
        return self._solver

    # -- dt ----------------------------------------------------------------------------------
    def duration_for(self, starts: ArrayLike) -> float:
        """T = N·dt, s: the settings' or scene's duration, else the duration that moves along the
        longest grid path among ``starts`` (m, d) at min(v_max) / duration_margin."""
        s = self.settings
        if s.duration is not None:
            return float(s.duration)
        if self.scene.demonstrations.duration is not None:
            return float(self.scene.demonstrations.duration)
        x = np.atleast_2d(np.asarray(starts, dtype=np.float64))
        lengths = self.graph.path_lengths(x)
        finite = lengths[np.isfinite(lengths)]
        longest = float(finite.max()) if finite.size else self.scene.scale
        return s.duration_margin * longest / float(np.min(self.scene.velocity_limit))

    def default_dt(self, start: ArrayLike | None = None) -> float:
        """dt for :meth:`plan` when none is given: the duration for the scene's valid starts
        (computed once), lengthened if ``start`` needs more, divided by N."""
        if self._default_duration is None:
            self._default_duration = self.duration_for(self.scene.valid_starts())
        duration = self._default_duration
        if start is not None:
            duration = max(duration, self.duration_for(np.reshape(start, (1, -1))))
        return duration / self.N

    # -- build -------------------------------------------------------------------------------
    def _build(self) -> None:
        import casadi as ca

        N, d = self.N, self.d
        segment = self.settings.formulation == "segment"
        n_h, J = self._n_h, self._J  # hyperplanes per obstacle, obstacles
        X = ca.SX.sym("x", N - 1, d)  # interior via points x[1..N-1]
        P = ca.SX.sym("p", d)  # start x[0]
        goal = ca.DM(self.scene.goal.reshape(1, d))
        path = ca.vertcat(P.T, X, goal)  # (N+1, d)
        A = ca.SX.sym("a", n_h * J, d)
        B = ca.SX.sym("b", n_h * J)
        step = path[1:, :] - path[:-1, :]  # (N, d)
        # Scaled so that the optimum is ≈ (path length / scene scale)², of order 1 for IPOPT.
        objective = N * ca.sumsqr(step) / self.scene.scale**2
        dsafe = self.scene.safety_distance + self.settings.clearance_margin
        g: list[Any] = [ca.reshape(step.T, -1, 1)]  # N·d rows: per segment, per axis
        lbg: list[float] = []
        ubg: list[float] = []
        self._start_rows: list[int] = []  # rows a·x[0] − b >= ... (bound set per start)
        goal_rows: list[int] = []
        row = N * d
        for n in range(n_h):
            for j in range(J):
                r = n * J + j
                a, b = A[r, :].T, B[r]
                verts = ca.DM(self.c_vertices[j])
                g.append(ca.sumsqr(a))
                lbg.append(-np.inf)
                ubg.append(1.0)
                row += 1
                ends = (n, n + 1) if segment else (n + 1,)
                for e in ends:
                    g.append(ca.mtimes(path[e, :], a) - b)
                    lbg.append(dsafe)
                    ubg.append(np.inf)
                    if e == 0:
                        self._start_rows.append(row)
                    elif e == N:
                        goal_rows.append(row)
                    row += 1
                g.append(ca.mtimes(verts, a) - b)
                lbg.extend([-np.inf] * verts.shape[0])
                ubg.extend([0.0] * verts.shape[0])
                row += verts.shape[0]
        self._lbg = np.concatenate([np.zeros(N * d), np.asarray(lbg, dtype=np.float64)])
        self._ubg = np.concatenate([np.zeros(N * d), np.asarray(ubg, dtype=np.float64)])
        if goal_rows:
            # The goal is fixed and may sit exactly at d_safe: never ask for more than it has.
            gd = self.scene.distances(self.scene.goal)[0][0]  # (J,), rows are in obstacle order
            self._lbg[goal_rows] = np.minimum(dsafe, gd)
        w = ca.vertcat(ca.reshape(X, -1, 1), ca.reshape(A, -1, 1), B)
        nlp = {"x": w, "p": P, "f": objective, "g": ca.vertcat(*g)}
        opts: dict[str, Any] = {
            "expand": True,
            "print_time": False,
            "show_eval_warnings": False,  # IPOPT backtracks from NaN trial points by itself
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.linear_solver": "mumps",
            "ipopt.max_iter": int(self.settings.max_iter),
            "ipopt.tol": float(self.settings.tol),
            "ipopt.constr_viol_tol": float(self.settings.constr_viol_tol),
            "ipopt.mu_strategy": self.settings.mu_strategy,
            "ipopt.mu_oracle": self.settings.mu_oracle,
        }
        self._solver = ca.nlpsol("trajopt", "ipopt", nlp, opts)
        # CasADi reshapes column-major: all x[:, 0], then all x[:, 1], ...
        lo = np.repeat(self.scene.lower, N - 1)
        hi = np.repeat(self.scene.upper, N - 1)
        n_ab = n_h * J * (d + 1)
        self._lbx = np.concatenate([lo, np.full(n_ab, -np.inf)])
        self._ubx = np.concatenate([hi, np.full(n_ab, np.inf)])

    # -- solve -------------------------------------------------------------------------------
    def check_start(self, start: ArrayLike) -> FloatArray:
        """See :func:`check_start`."""
        return check_start(self.scene, start)

    def initial_guess(self, start: FloatArray) -> FloatArray | None:
        """(N+1, d) guess from the grid search, or None when the start is not connected."""
        poly = self.graph.path(start)
        if poly is None:
            return None
        return resample(poly, self.N + 1)

    def _hyperplane_guess(self, path: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Supporting hyperplanes of each C_j at the point nearest each segment midpoint (or
        via point): a (n_h, J, d) unit normals, b (n_h, J)."""
        pts = 0.5 * (path[1:] + path[:-1]) if self._n_h == self.N else path[1:-1]
        _, normal = self.scene.distances(pts)  # (n_h, J, d), obstacle -> robot
        a = normal
        b = np.stack(
            [np.max(a[:, j] @ self.c_vertices[j].T, axis=1) for j in range(self._J)], axis=1
        )
        return a, b

    def plan(self, start: ArrayLike, dt: float | None = None) -> TrajOptResult:
        """Solve from ``start`` (d,) with time step ``dt`` (s; None: :meth:`default_dt`).

        Raises :class:`StartError` for a bad start; every solver outcome (infeasible, iteration
        limit, no grid path, CasADi error) comes back as a failed result with its status.
        """
        t0, c0 = time.perf_counter(), time.process_time()
        x0 = self.check_start(start)
        step_dt = float(dt) if dt is not None else self.default_dt(x0)
        if not (step_dt > 0 and math.isfinite(step_dt)):
            raise TrajOptError(f"dt must be a positive number of seconds, got {dt!r}")
        fields = self._solve(x0, step_dt)
        return TrajOptResult(
            start=x0,
            dt=step_dt,
            formulation=self.settings.formulation,
            total_time=time.perf_counter() - t0,
            cpu_time=time.process_time() - c0,
            **fields,
        )

    def _solve(self, x0: FloatArray, dt: float) -> dict[str, Any]:
        """The solver-dependent fields of a :class:`TrajOptResult`."""
        N, d = self.N, self.d
        empty = np.zeros((N + 1, d))
        failed: dict[str, Any] = {
            "positions": empty,
            "velocities": empty,
            "solver_success": False,
            "iterations": 0,
            "solve_time": 0.0,
        }
        guess = self.initial_guess(x0)
        if guess is None:
            return failed | {
                "status": NO_PATH,
                "verification": Verification(
                    False, -np.inf, 0, "no collision-free path on the occupancy grid"
                ),
            }
        if self._J:
            a, b = self._hyperplane_guess(guess)
            ab = np.concatenate([a.reshape(-1, d).ravel(order="F"), b.ravel()])
        else:
            ab = np.zeros(0)
        w0 = np.concatenate([guess[1:-1].ravel(order="F"), ab])
        solver = self.solver
        lbg, ubg = self._lbg.copy(), self._ubg.copy()
        vmax = np.tile(self.scene.velocity_limit * dt, N)  # per segment, per axis
        lbg[: N * d], ubg[: N * d] = -vmax, vmax
        if self._start_rows:
            # A valid start may sit exactly at d_safe: never ask for more than it has.
            sd0 = self.scene.distances(x0)[0][0]  # (J,), rows are in obstacle order
            lbg[self._start_rows] = np.minimum(lbg[self._start_rows], sd0)
        with self._lock:
            t1 = time.perf_counter()
            try:
                sol = solver(x0=w0, p=x0, lbx=self._lbx, ubx=self._ubx, lbg=lbg, ubg=ubg)
            except RuntimeError as exc:  # CasADi raises when IPOPT cannot even start
                msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else "RuntimeError"
                return failed | {
                    "status": f"CasADi_Error: {msg}",
                    "solve_time": time.perf_counter() - t1,
                    "verification": Verification(False, -np.inf, 0, "not solved"),
                }
            solve_time = time.perf_counter() - t1
            stats = solver.stats()
        status = str(stats.get("return_status", "unknown"))
        w = np.asarray(sol["x"], dtype=np.float64).ravel()
        inner = w[: self._n_x].reshape(N - 1, d, order="F")
        positions = np.vstack([x0, inner, self.scene.goal])
        velocities = np.zeros((N + 1, d))
        velocities[:-1] = np.diff(positions, axis=0) / dt
        return {
            "positions": positions,
            "velocities": velocities,
            "status": status,
            "solver_success": bool(stats.get("success", False)) and status in IPOPT_SUCCESS,
            "iterations": int(stats.get("iter_count", 0)),
            "solve_time": solve_time,
            "verification": verify_trajectory(
                self.scene, positions, velocities, dt, self.settings.verify_samples
            ),
            "info": {
                "objective": float(sol["f"]),
                "path_length": float(np.linalg.norm(np.diff(positions, axis=0), axis=1).sum()),
            },
        }


_PLANNERS: weakref.WeakKeyDictionary[Scene, dict[TrajOptSettings, Planner]] = (
    weakref.WeakKeyDictionary()
)


def get_planner(scene: Scene, settings: TrajOptSettings | None = None) -> Planner:
    """The :class:`Planner` for ``(scene, settings)``, built on first use in this process."""
    s = settings if settings is not None else trajopt_settings()
    per_scene = _PLANNERS.setdefault(scene, {})
    if s not in per_scene:
        per_scene[s] = Planner(scene, s)
    return per_scene[s]


def plan_demonstration(
    scene: Scene,
    start: ArrayLike,
    settings: TrajOptSettings | None = None,
    dt: float | None = None,
    **overrides: Any,
) -> TrajOptResult:
    """Optimize one demonstration from ``start`` (d,) to the scene's goal.

    ``settings`` (or keyword ``overrides`` of :class:`TrajOptSettings`) choose the formulation;
    ``dt`` (s) defaults to the step that lets the longest grid path of the scene's valid starts
    meet the velocity limits (so single plans match :func:`~lyapunov_policy.demos.collect.collect`).
    Raises :class:`StartError` for a start outside the limits or inside d_safe of an obstacle;
    an infeasible problem returns a failed result with IPOPT's status.
    """
    s = trajopt_settings(settings, **overrides)
    return get_planner(scene, s).plan(start, dt)
