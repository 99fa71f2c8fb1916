"""Demonstrations for an arm: starts on top of the scene, joint-space trajectory optimization.

The task-space robot of an arm scene (``shelf``) is the payload held at the flange. Its start
grid is the scene's grid of free positions *above* every obstacle that the arm can reach with
the payload at its held orientation (:func:`reachable_starts`).

:class:`ArmPlanner` optimizes in joint space (x = q, v = q̇) with N via points and a fixed dt:
the payload path, with the joint limits and speeds, the payload orientation held, and every
moving link hull and the payload d_safe from every obstacle (one separating hyperplane per
(segment, hull, obstacle) pair, added lazily; the NLP is built by
:class:`~lyapunov_policy.arm.nlp.NLPBuilder`). The initial guess is a collision-free payload
path lifted to joint space by IK; every plan is verified with coal at sub-samples of its
segments (:meth:`ArmPlanner.verify`). The formulation, the guesses and what makes it fast:
docs/shelf.md#joint-space-trajectory-optimization. The stored demonstrations are the payload's
task-space positions and velocities; the joint trajectories travel with them
(:func:`arm_demonstrations`, :func:`save_arm_demonstrations`).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.arm.clearance import RobotClearance
from lyapunov_policy.arm.ik import IKSettings, solve_ik
from lyapunov_policy.arm.nlp import NLP, NLPBuilder, Pair
from lyapunov_policy.arm.robot import FloatArray, RobotModel
from lyapunov_policy.arm.starts import reachable_starts, top_height
from lyapunov_policy.arm.verify import ArmVerification, verify_joints
from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.demos.trajopt import (
    IPOPT_SUCCESS,
    NO_PATH,
    StartError,
    TrajOptError,
    get_planner,
    trajopt_settings,
)
from lyapunov_policy.errors import SceneError
from lyapunov_policy.scene.scene import Scene
from lyapunov_policy.settings import Settings, build_settings

#: How :class:`ArmPlanner` differentiates its NLP (see there).
Derivatives = Literal["assembled", "casadi"]
DERIVATIVES: tuple[Derivatives, ...] = ("assembled", "casadi")
#: The payload path :meth:`ArmPlanner.initial_guess` lifts to joint space.
Guess = Literal["grid", "trajopt"]
GUESSES: tuple[Guess, ...] = ("grid", "trajopt")


@dataclass(frozen=True)
class ArmTrajOptSettings(Settings):
    """Joint-space trajectory optimization settings (see the module docstring)."""

    via_points: int | None = None  # N; None (or 0): scene.demonstrations.via_points
    dt: float | None = None  # s; None: the task-space planner's dt for the scene
    activation_distance: float = 0.03  # pairs within d_safe + this along the guess get planes, m
    sweep_margin: float = 1e-3  # extra clearance for the sweep between via points, m
    joint_regularization: float = 1e-3  # λ: weight of Σ‖Δq‖² (rad²) against Σ‖Δp‖² (m²)
    max_rounds: int = 3  # solves with added pairs when verification finds new close pairs
    max_iter: int = 500  # IPOPT iteration limit
    tol: float = 1e-7  # IPOPT tolerance
    verify_samples: int = 4  # coal sub-samples per joint-space segment
    robot_obstacles: tuple[str, ...] = ("robot_base",)  # obstacles that are part of the robot
    derivatives: Derivatives = "assembled"  # block derivatives, or "casadi" (AD per solve)
    guesses: tuple[Guess, ...] = ("grid", "trajopt")  # initial guesses, tried until one succeeds

    def validate(self) -> None:
        self.require(
            self.via_points is None or self.via_points >= 0,
            f"via_points must be >= 1 (or None), got {self.via_points}",
        )
        self.positive("dt", allow_none=True)
        self.positive("tol")
        self.positive(
            "activation_distance", "sweep_margin", "joint_regularization", allow_zero=True
        )
        for name in ("max_rounds", "max_iter"):
            value = getattr(self, name)
            self.require(value >= 1, f"{name} must be >= 1, got {value}")
        self.require(
            self.verify_samples >= 0, f"verify_samples must be >= 0, got {self.verify_samples}"
        )
        self.require(
            len(self.guesses) > 0,
            f"guesses must be a non-empty tuple of {', '.join(GUESSES)}, got {self.guesses!r}",
        )


def arm_trajopt_settings(
    base: ArmTrajOptSettings | None = None, **overrides: Any
) -> ArmTrajOptSettings:
    """:class:`ArmTrajOptSettings` with keyword overrides (unknown keys raise
    :class:`~lyapunov_policy.errors.SettingsError`)."""
    return build_settings(ArmTrajOptSettings, base, **overrides)


@dataclass(frozen=True, eq=False)
class ArmTrajOptResult:
    """One joint-space optimization. ``success`` = IPOPT succeeded and verification passed."""

    start: FloatArray  # (3,) payload start, m
    joints: FloatArray  # (N+1, n) rad
    positions: FloatArray  # (N+1, 3) payload centre, m
    velocities: FloatArray  # (N+1, 3) m/s, (p[n+1] − p[n])/dt, last row 0
    dt: float  # s
    status: str  # IPOPT's return status of the last round
    solver_success: bool  # IPOPT's own verdict
    verification: ArmVerification
    solve_time: float  # s, IPOPT wall time over all rounds (with building the NLP)
    total_time: float  # s, the whole plan
    rounds: int = 0  # IPOPT solves (over every initial guess tried)
    pairs: int = 0  # (segment, hull, obstacle) hyperplanes in the last round
    # path_length (m); guess (the initial guess that gave the result); guess_time,
    # verify_time, cpu_time (s); iterations (IPOPT, every round)
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.solver_success and self.verification.ok

    @property
    def joint_velocities(self) -> FloatArray:
        """(N+1, n) rad/s, (q[n+1] − q[n])/dt, last row 0."""
        v = np.zeros_like(self.joints)
        v[:-1] = np.diff(self.joints, axis=0) / self.dt
        return v


class ArmPlanner:
    """Joint-space trajectory optimizer of ``robot`` carrying its payload in ``scene``.

    The NLP's blocks (one segment, the goal, one (hull, obstacle) hyperplane pair) and their
    first and second derivatives are CasADi functions built once per planner
    (:attr:`nlp`); a solve maps them over its segments and pairs and hands IPOPT the assembled
    sparse gradient, Jacobian and Hessian of the Lagrangian (``derivatives="assembled"``), so no
    symbolic differentiation runs per solve. ``derivatives="casadi"`` lets CasADi differentiate
    the whole NLP instead (the reference; the same problem, slower to build). Clearances come
    from :attr:`hull_clearance` (coal where a cheap lower bound does not settle a pair). Raises
    :class:`~lyapunov_policy.errors.SceneError` for a scene that is not 3D.
    """

    def __init__(
        self, scene: Scene, robot: RobotModel, settings: ArmTrajOptSettings | None = None
    ) -> None:
        if scene.dimension != 3:
            raise SceneError(f"scene {scene.name!r} is {scene.dimension}D; an arm needs 3D")
        self.scene = scene
        self.robot = robot
        self.settings = s = settings if settings is not None else ArmTrajOptSettings()
        self.N = int(s.via_points or scene.demonstrations.via_points)
        self.task_planner = get_planner(scene, trajopt_settings(via_points=self.N))
        self.hull_clearance = RobotClearance(robot, scene, s.robot_obstacles)
        self.hull_names = self.hull_clearance.names  # moving hulls: links 1..n, payload
        self.nlp = NLPBuilder(
            robot, scene, self.hull_clearance, self.N, s.joint_regularization, s.sweep_margin
        )

    # -- clearance and verification ------------------------------------------------------------
    def clearance(self, q: ArrayLike) -> FloatArray:
        """Signed distances (B, hulls, obstacles) at q (B, n), m (+inf: pairs that do not count),
        coal for every pair."""
        return self.hull_clearance.exact(q)

    def verify(self, joints: ArrayLike, dt: float) -> ArmVerification:
        """Check a joint trajectory (N+1, n), dt in s, with ``verify_samples`` sub-samples per
        segment (:func:`~lyapunov_policy.arm.verify.verify_joints`): clearance (coal), joint
        limits and speeds, the payload at the goal and at its held orientation."""
        return verify_joints(self.hull_clearance, joints, dt, self.settings.verify_samples)

    def _plane_guesses(
        self, joints: FloatArray, keys: list[Pair]
    ) -> dict[Pair, tuple[FloatArray, float]]:
        """Supporting plane (a, b) of obstacle j facing hull k at the midpoint of segment n, for
        each (n, k, j) of ``keys`` (coal's normal, a·c <= b on the obstacle)."""
        if not keys:
            return {}
        seg, k, j = (np.array(v, dtype=np.intp) for v in zip(*keys, strict=True))
        tf = self.robot.forward_kinematics((joints[seg] + joints[seg + 1]) / 2)
        out = {}
        for c, contact in enumerate(self.hull_clearance.contacts(tf, (np.arange(len(keys)), k, j))):
            a = np.asarray(contact.normal, dtype=np.float64)
            out[keys[c]] = (a, float(np.max(self.scene.obstacles[j[c]].hull.world_vertices @ a)))
        return out

    # -- solving -------------------------------------------------------------------------------
    def _nlp(
        self,
        guess: FloatArray,
        dt: float,
        pairs: list[Pair],
        planes: dict[Pair, tuple[FloatArray, float]],
        d_start: FloatArray | None = None,
    ) -> NLP:
        """The NLP with hyperplanes for ``pairs`` (:meth:`NLPBuilder.build`); ``d_start``
        (hulls, obstacles), the clearance at guess[0] in m, is computed when None."""
        if d_start is None:
            d_start = self.clearance(guess[0])[0]
        return self.nlp.build(guess, dt, pairs, planes, d_start)

    def _solve(
        self,
        guess: FloatArray,
        dt: float,
        pairs: list[Pair],
        planes: dict[Pair, tuple[FloatArray, float]],
        d_start: FloatArray | None = None,
    ) -> tuple[FloatArray, str, bool, dict[Pair, tuple[FloatArray, float]], int]:
        """One IPOPT solve of :meth:`_nlp`: (joints (N+1, n), status, success, the solved
        planes, iterations)."""
        import casadi as ca

        s, n, N = self.settings, self.robot.n_joints, self.N
        nlp = self._nlp(guess, dt, pairs, planes, d_start)
        opts: dict[str, Any] = {
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.sb": "yes",
            "ipopt.max_iter": s.max_iter,
            "ipopt.tol": s.tol,
            "ipopt.mu_strategy": "adaptive",
            "calc_lam_p": False,
        }
        if s.derivatives == "assembled":
            opts.update(nlp.derivatives)
        else:
            opts["expand"] = True
        solver = ca.nlpsol("arm_trajopt", "ipopt", nlp.problem, opts)
        sol = solver(x0=nlp.x0, p=nlp.p, lbx=nlp.lbx, ubx=nlp.ubx, lbg=nlp.lbg, ubg=nlp.ubg)
        stats = solver.stats()
        status = str(stats.get("return_status", "unknown"))
        w = np.asarray(sol["x"], dtype=np.float64).ravel()
        joints = np.vstack([nlp.p, w[: n * N].reshape(N, n)])  # ca.vec is column-major
        abv = w[n * N :].reshape(len(nlp.order), 4)
        solved = dict(planes)
        for c, key in enumerate(nlp.order):
            solved[key] = (abv[c, :3].copy(), float(abv[c, 3]))
        ok = bool(stats.get("success", False)) and status in IPOPT_SUCCESS
        return joints, status, ok, solved, int(stats.get("iter_count", 0))

    # -- plan --------------------------------------------------------------------------------
    def payload_path(
        self, start: ArrayLike, guess: str | None = None
    ) -> tuple[FloatArray, float] | None:
        """The payload's collision-free task-space path from ``start`` (3,) to the goal that
        :meth:`initial_guess` lifts, (positions (N+1, 3) m, dt s), or None when there is none.
        ``guess`` (default: the first of ``settings.guesses``): ``"grid"``, the task-space
        planner's occupancy-grid path (string-pulled, evenly resampled); ``"trajopt"``, its
        optimized demonstration (an IPOPT solve more). Both take the same dt."""
        tp, s = self.task_planner, self.settings
        kind = s.guesses[0] if guess is None else guess
        if kind not in GUESSES:
            raise TrajOptError(f"guess must be one of {GUESSES}, got {kind!r}")
        if kind == "trajopt":
            task = tp.plan(start, dt=s.dt)
            return (task.positions, task.dt) if task.success else None
        x0 = tp.check_start(start)
        dt = tp.default_dt(x0) if s.dt is None else float(s.dt)
        if not (dt > 0 and np.isfinite(dt)):
            raise TrajOptError(f"dt must be a positive number of seconds, got {s.dt!r}")
        path = tp.initial_guess(x0)
        return None if path is None else (path, dt)

    def initial_guess(
        self, start: ArrayLike, q_start: ArrayLike | None = None, guess: str | None = None
    ) -> tuple[FloatArray, float] | None:
        """(joints (N+1, n), dt s): :meth:`payload_path` (of ``guess``) lifted to joint space by
        IK, or None when there is no path. ``q_start`` (n,) is the IK solution at the start
        when known.

        Every path point is solved in one batch from the start's configuration; where that
        fails (a point unsolved, or a step faster than the joint speed limits: another IK
        branch), the points are solved one after the other, each warm-started at the last."""
        found = self.payload_path(start, guess)
        if found is None:
            return None
        path, dt = found
        r, ik = self.robot, IKSettings(free_yaw=False)  # the NLP holds the whole orientation
        q0 = solve_ik(r, path[0], settings=ik).q[0] if q_start is None else q_start
        q0 = np.asarray(q0, dtype=np.float64)
        batch = solve_ik(r, path[1:], q0=q0, settings=ik)
        q = np.vstack([q0, batch.q])
        if batch.success.all() and np.all(np.abs(np.diff(q, axis=0)) <= r.max_speed * dt):
            return q, dt
        seq = [q0]
        for p in path[1:]:
            seq.append(solve_ik(r, p, q0=seq[-1], settings=ik).q[0])
        return np.array(seq), dt

    def plan(self, start: ArrayLike) -> ArmTrajOptResult:
        """Optimize the joint trajectory that carries the payload from ``start`` (3,) to the goal.

        Tries the initial guesses of ``settings.guesses`` in order until one gives a verified
        plan (the result of the last one tried otherwise). Raises
        :class:`~lyapunov_policy.demos.trajopt.StartError` for a start that is not free or not
        reachable; solver failures come back as a failed result with IPOPT's status.
        """
        t0, c0 = time.perf_counter(), time.process_time()
        s, N, n = self.settings, self.N, self.robot.n_joints
        x0 = self.task_planner.check_start(start)
        ik0 = solve_ik(self.robot, x0, free_yaw=False)
        if not ik0.success[0]:
            raise StartError(
                f"start {x0.tolist()} is out of the arm's reach with the payload held "
                f"(IK error {ik0.position_error[0]:.3g} m)"
            )
        run = _Attempts(np.full((N + 1, n), np.nan), float(s.dt or np.nan))
        for kind in s.guesses:
            if self._attempt(kind, x0, ik0.q[0], run):
                break
        return run.result(x0, self.robot, t0, c0)

    def _attempt(self, kind: str, x0: FloatArray, q_start: FloatArray, run: _Attempts) -> bool:
        """Plan from the initial guess ``kind`` (``run`` keeps what the solves did); True for a
        verified plan. Rounds add the pairs the verification finds too close (``max_rounds``)."""
        s = self.settings
        t1 = time.perf_counter()
        init = self.initial_guess(x0, q_start, kind)
        run.guess_time += time.perf_counter() - t1
        if init is None:
            return False
        run.used = kind
        guess, run.dt = init
        pairs, planes, d_start = self._activate(guess)
        run.pairs = pairs
        for _ in range(s.max_rounds):
            run.rounds += 1
            t1 = time.perf_counter()
            run.joints, run.status, run.ok, planes, its = self._solve(
                guess, run.dt, pairs, planes, d_start
            )
            t2 = time.perf_counter()
            run.solve_time += t2 - t1
            run.iterations += its
            run.verification = self.verify(run.joints, run.dt)
            run.verify_time += time.perf_counter() - t2
            new = [key for key in run.verification.close_pairs if key not in pairs]
            if run.verification.ok or not new or not run.ok:
                break
            planes.update(self._plane_guesses(run.joints, new))
            pairs = sorted(set(pairs) | set(new))
            run.pairs = pairs
            guess = run.joints
        return run.ok and run.verification.ok

    def _activate(
        self, guess: FloatArray
    ) -> tuple[list[Pair], dict[Pair, tuple[FloatArray, float]], FloatArray]:
        """(pairs, their plane guesses, the clearance (hulls, obstacles) at the start): the
        pairs within ``activation_distance`` of d_safe along the joint-space ``guess``."""
        s, d_safe = self.settings, self.scene.safety_distance
        # Exact (coal) wherever the pair could be within the activation distance (or where
        # the start's clearance bounds its first segment's planes, see NLPBuilder._bounds).
        reach = max(s.activation_distance, s.sweep_margin + 1e-6)
        d, _ = self.hull_clearance.below(guess, d_safe + reach)
        near = np.nonzero(np.minimum(d[:-1], d[1:]) < d_safe + s.activation_distance)
        pairs = sorted({(int(a), int(b), int(c)) for a, b, c in zip(*near, strict=True)})
        return pairs, self._plane_guesses(guess, pairs), d[0]


@dataclass
class _Attempts:
    """What :meth:`ArmPlanner.plan` did so far over its initial guesses (the last solve's
    outcome, times in s and counts over all of them)."""

    joints: FloatArray  # (N+1, n) rad, of the last solve (NaN before any)
    dt: float  # s
    status: str = NO_PATH
    ok: bool = False  # IPOPT's verdict on the last solve
    verification: ArmVerification = field(
        default_factory=lambda: ArmVerification(
            False, -np.inf, "no task-space path for the initial guess"
        )
    )
    used: str = ""  # the last guess that gave a path ("" none)
    pairs: list[Pair] = field(default_factory=list)
    rounds: int = 0
    iterations: int = 0
    guess_time: float = 0.0
    solve_time: float = 0.0
    verify_time: float = 0.0

    def result(self, x0: FloatArray, robot: RobotModel, t0: float, c0: float) -> ArmTrajOptResult:
        """The plan's :class:`ArmTrajOptResult` from ``x0`` (3,); ``t0`` / ``c0`` are the
        wall-clock and CPU times (s) it started at."""
        if not self.used:
            nan = np.full((len(self.joints), 3), np.nan)
            return ArmTrajOptResult(
                start=x0,
                joints=self.joints,
                positions=nan,
                velocities=nan,
                dt=self.dt,
                status=self.status,
                solver_success=False,
                verification=self.verification,
                solve_time=0.0,
                total_time=time.perf_counter() - t0,
            )
        positions = robot.payload_position(self.joints)
        velocities = np.zeros_like(positions)
        velocities[:-1] = np.diff(positions, axis=0) / self.dt
        info = {
            "path_length": float(np.linalg.norm(np.diff(positions, axis=0), axis=1).sum()),
            "guess": self.used,
            "guess_time": self.guess_time,
            "verify_time": self.verify_time,
            "cpu_time": time.process_time() - c0,
            "iterations": self.iterations,
        }
        return ArmTrajOptResult(
            start=x0,
            joints=self.joints,
            positions=positions,
            velocities=velocities,
            dt=self.dt,
            status=self.status,
            solver_success=self.ok,
            verification=self.verification,
            solve_time=self.solve_time,
            total_time=time.perf_counter() - t0,
            rounds=self.rounds,
            pairs=len(self.pairs),
            info=info,
        )


def arm_demonstrations(
    results: list[ArmTrajOptResult], scene: Scene, robot: RobotModel
) -> tuple[Demonstrations, FloatArray]:
    """The successful results as task-space :class:`Demonstrations` (payload positions (M, 3)
    and velocities) and their joint trajectories stacked the same way, (M, n) rad."""
    good = [r for r in results if r.success]
    if not good:
        raise SceneError(f"scene {scene.name!r}: no successful arm demonstration to store")
    dts = sorted({round(r.dt, 12) for r in good})
    if len(dts) != 1:
        raise SceneError(f"arm demonstrations have different time steps {dts}")
    demos = Demonstrations.from_trajectories(
        [(r.positions, r.velocities) for r in good],
        scene.goal,
        good[0].dt,
        scene.source,
        {
            "robot": robot.name,
            "joints": [j.name for j in robot.joints],
            "formulation": "joint_space_segment",
            "failed_starts": [r.start.tolist() for r in results if not r.success],
        },
    )
    return demos, np.vstack([r.joints for r in good])


def save_arm_demonstrations(
    path: str | os.PathLike[str], demos: Demonstrations, joints: ArrayLike
) -> Path:
    """Write ``demos`` (atomically) with the joint trajectories as the extra array ``joints``
    (M, n), rad."""
    q = np.asarray(joints, dtype=np.float64)
    if q.ndim != 2 or len(q) != len(demos.positions):
        raise SceneError(
            f"joints must have one row per demonstration point ({len(demos.positions)}), "
            f"got shape {q.shape}"
        )
    return demos.save(path, joints=q)


__all__ = [
    "DERIVATIVES",
    "GUESSES",
    "ArmPlanner",
    "ArmTrajOptResult",
    "ArmTrajOptSettings",
    "ArmVerification",
    "FloatArray",
    "arm_demonstrations",
    "arm_trajopt_settings",
    "reachable_starts",
    "save_arm_demonstrations",
    "top_height",
]
