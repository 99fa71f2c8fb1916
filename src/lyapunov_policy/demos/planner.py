"""The trajectory-optimization NLP (the paper's Section III-A), through CasADi + IPOPT.

For a start ``x0`` the :class:`Planner` solves, with N via points and one fixed time step
``dt``,

    min  Σ_n ‖x[n+1] − x[n]‖²
    s.t. x[0] = x0,  x[N] = x_g,  x− ≤ x[n] ≤ x+,  |x[n+1] − x[n]| ≤ v_max·dt  (per axis),
         the robot keeps sd ≥ d_safe from every obstacle along the *whole* path,

the clearance carried by one hyperplane ``(a, b)`` per segment (``formulation="segment"``) or per
interior via point (``"via_points"``) and obstacle ``C_j = O_j ⊕ (−R)``:

    ‖a‖² ≤ 1,   a·x[n] − b ≥ d_safe,   a·x[n+1] − b ≥ d_safe,   a·c − b ≤ 0  ∀ vertices c of C_j.

A rounded C-space obstacle ``C_j = core_j ⊕ B(r_j)`` (circles, capsules, spheres) enters through
its support function: ``a·c + r_j‖a‖ − b ≤ 0`` for the core's vertices c, which is the exact
condition that the half-space ``a·y ≤ b`` contains C_j (``‖a‖`` is smoothed as
``sqrt(‖a‖² + 1e-16)``, which only makes it stricter, by ≤ 1e-8·r_j). An exact ellipse
``E = {c + A z : ‖z‖ ≤ 1}`` adds its support function ``c·a + sqrt(‖Aᵀa‖² + 1e-16)`` to the
rows of ``C_j = E ⊕ (−R)`` (one row per robot core vertex), again exact up to that smoothing;
an ellipse robot adds its own ``sqrt(‖A_Rᵀa‖² + 1e-16)`` the same way (the rows are then the
obstacle's core points). The 3D ellipsoids and exact cylinders
(:mod:`lyapunov_policy.scene.solids`) enter through the same terms (a cylinder's disc is a
rank-2 A, its axis segment two of the core points).

Why the squared steps, and the proof that these constraints keep the whole segment clear and
lose no feasible path: :see docs/trajopt.md.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.demos.guess import GridGraph, resample
from lyapunov_policy.demos.problem import (
    IPOPT_SUCCESS,
    NO_PATH,
    TrajOptResult,
    TrajOptSettings,
    trajopt_settings,
)
from lyapunov_policy.demos.verify import Verification, verify_trajectory
from lyapunov_policy.errors import StartError, TrajOptError
from lyapunov_policy.scene.scene import Scene

FloatArray = NDArray[np.float64]

#: Smoothing of ‖a‖ in the rounded support rows: sqrt(‖a‖² + eps) (m², dimensionless a).
_NORM_EPS = 1e-16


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
        self.graph = GridGraph(scene, s.graph_step)
        kernel = scene.clearance
        # The exact C-space obstacles: core vertices and radii (0 for a polytope pair).
        self.c_vertices = kernel.cores if kernel is not None else []
        self.c_radii = [float(r) for r in kernel.radii] if kernel is not None else []
        # Exact ellipses: C_j = E ⊕ conv(points) ⊕ B(r), support c·a + ‖Aᵀa‖ + max p·a + r‖a‖.
        self.c_ellipses = kernel.ellipse_terms if kernel is not None else []
        for j, t in enumerate(self.c_ellipses):
            if t is not None:
                self.c_vertices[j], self.c_radii[j] = t.points, float(t.radius)
        self._J = len(self.c_vertices)
        self._n_h = self.N if self.settings.formulation == "segment" else self.N - 1
        self._n_x = (self.N - 1) * self.d
        self._default_duration: float | None = None  # s, see default_dt
        self._solver: Any = None  # built on first use (the graph alone serves duration_for)
        self._start_rows: list[int] = []  # rows a·x[0] − b >= ... (bound set per start)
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
        steps = ca.reshape(step.T, -1, 1)  # N·d rows: per segment, per axis (built first)
        g, lbg, ubg, goal_rows = self._clearance_rows(path, A, B, dsafe)
        g = [steps, *g]
        self._lbg = np.concatenate([np.zeros(N * d), np.asarray(lbg, dtype=np.float64)])
        self._ubg = np.concatenate([np.zeros(N * d), np.asarray(ubg, dtype=np.float64)])
        if goal_rows:
            # The goal is fixed and may sit exactly at d_safe: never ask for more than it has.
            gd = self.scene.distances(self.scene.goal)[0][0]  # (J,), rows are in obstacle order
            self._lbg[goal_rows] = np.minimum(dsafe, gd)
        w = ca.vertcat(ca.reshape(X, -1, 1), ca.reshape(A, -1, 1), B)
        nlp = {"x": w, "p": P, "f": objective, "g": ca.vertcat(*g)}
        self._solver = ca.nlpsol("trajopt", "ipopt", nlp, self._ipopt_options())
        # CasADi reshapes column-major: all x[:, 0], then all x[:, 1], ...
        lo = np.repeat(self.scene.lower, N - 1)
        hi = np.repeat(self.scene.upper, N - 1)
        n_ab = n_h * J * (d + 1)
        self._lbx = np.concatenate([lo, np.full(n_ab, -np.inf)])
        self._ubx = np.concatenate([hi, np.full(n_ab, np.inf)])

    def _clearance_rows(
        self, path: Any, A: Any, B: Any, dsafe: float
    ) -> tuple[list[Any], list[float], list[float], list[int]]:
        """The hyperplane constraints (after the N·d step rows): expressions, lower and upper
        bounds, and the rows of the goal's end; records the start's rows in ``_start_rows``."""
        import casadi as ca

        N, J = self.N, self._J
        segment = self.settings.formulation == "segment"
        g: list[Any] = []
        lbg: list[float] = []
        ubg: list[float] = []
        self._start_rows = []
        goal_rows: list[int] = []
        row = N * self.d
        for n in range(self._n_h):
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
                support = ca.mtimes(verts, a) - b
                if self.c_radii[j] > 0.0:
                    support = support + self.c_radii[j] * ca.sqrt(ca.sumsqr(a) + _NORM_EPS)
                ell = self.c_ellipses[j]
                if ell is not None:  # the ellipse's support c·a + ‖Aᵀa‖ (smoothed: stricter)
                    at_a = ca.mtimes(ca.DM(ell.matrix.T), a)
                    support = support + ca.dot(ca.DM(ell.centre), a)
                    support = support + ca.sqrt(ca.sumsqr(at_a) + _NORM_EPS)
                    if ell.matrix2 is not None:  # an ellipse robot's ‖A_Rᵀa‖ as well
                        at2 = ca.mtimes(ca.DM(ell.matrix2.T), a)
                        support = support + ca.sqrt(ca.sumsqr(at2) + _NORM_EPS)
                g.append(support)
                lbg.extend([-np.inf] * verts.shape[0])
                ubg.extend([0.0] * verts.shape[0])
                row += verts.shape[0]
        return g, lbg, ubg, goal_rows

    def _ipopt_options(self) -> dict[str, Any]:
        s = self.settings
        return {
            "expand": True,
            "print_time": False,
            "show_eval_warnings": False,  # IPOPT backtracks from NaN trial points by itself
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.linear_solver": "mumps",
            "ipopt.max_iter": int(s.max_iter),
            "ipopt.tol": float(s.tol),
            "ipopt.constr_viol_tol": float(s.constr_viol_tol),
            "ipopt.mu_strategy": s.mu_strategy,
            "ipopt.mu_oracle": s.mu_oracle,
        }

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
        for j, r in enumerate(self.c_radii):
            if r > 0.0:  # the support function of core ⊕ B(r)
                b[:, j] += r * np.sqrt(np.einsum("nd,nd->n", a[:, j], a[:, j]) + _NORM_EPS)
        for j, ell in enumerate(self.c_ellipses):
            if ell is not None:  # the support function of the ellipse
                w = a[:, j] @ ell.matrix
                b[:, j] += a[:, j] @ ell.centre + np.sqrt(np.einsum("nd,nd->n", w, w) + _NORM_EPS)
                if ell.matrix2 is not None:
                    w2 = a[:, j] @ ell.matrix2
                    b[:, j] += np.sqrt(np.einsum("nd,nd->n", w2, w2) + _NORM_EPS)
        return a, b

    def plan(self, start: ArrayLike, dt: float | None = None) -> TrajOptResult:
        """Solve from ``start`` (d,) with time step ``dt`` (s; None: :meth:`default_dt`).

        Raises :class:`StartError` for a bad start, :class:`TrajOptError` for a bad ``dt``;
        every solver outcome (infeasible, iteration limit, no grid path, CasADi error) comes
        back as a failed result with its status.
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
        empty = np.zeros((self.N + 1, self.d))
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
        w0 = self._warm_start(guess)
        solver = self.solver
        lbg, ubg = self._bounds(x0, dt)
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
        return self._unpack(x0, dt, sol, stats) | {"solve_time": solve_time}

    def _warm_start(self, guess: FloatArray) -> FloatArray:
        """The NLP's initial point from the (N+1, d) guess: interior via points, then a, b."""
        if self._J:
            a, b = self._hyperplane_guess(guess)
            ab = np.concatenate([a.reshape(-1, self.d).ravel(order="F"), b.ravel()])
        else:
            ab = np.zeros(0)
        return np.concatenate([guess[1:-1].ravel(order="F"), ab])

    def _bounds(self, x0: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
        """Constraint bounds for this start and dt: the per-axis step limit v_max·dt, and the
        start's clearance rows no stricter than the start's own clearance."""
        N, d = self.N, self.d
        lbg, ubg = self._lbg.copy(), self._ubg.copy()
        vmax = np.tile(self.scene.velocity_limit * dt, N)  # per segment, per axis
        lbg[: N * d], ubg[: N * d] = -vmax, vmax
        if self._start_rows:
            # A valid start may sit exactly at d_safe: never ask for more than it has.
            sd0 = self.scene.distances(x0)[0][0]  # (J,), rows are in obstacle order
            lbg[self._start_rows] = np.minimum(lbg[self._start_rows], sd0)
        return lbg, ubg

    def _unpack(self, x0: FloatArray, dt: float, sol: Any, stats: Any) -> dict[str, Any]:
        """Positions, velocities, status and verification of one IPOPT solution."""
        N, d = self.N, self.d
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
            "verification": verify_trajectory(
                self.scene, positions, velocities, dt, self.settings.verify_samples
            ),
            "info": {
                "objective": float(sol["f"]),
                "path_length": float(np.linalg.norm(np.diff(positions, axis=0), axis=1).sum()),
            },
        }


__all__ = ["Planner", "check_start"]
