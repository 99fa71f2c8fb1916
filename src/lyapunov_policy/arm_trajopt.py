"""Demonstrations for an arm: starts on top of the scene, joint-space trajectory optimization.

The task-space robot of an arm scene (``shelf``) is the payload held at the flange. Its start
grid is the scene's grid of free positions *above* every obstacle that the arm can reach with
the payload at its held orientation (:func:`reachable_starts`).

:class:`ArmPlanner` optimizes in joint space (x = q, v = q̇), with N via points and a fixed dt:

    min  Σ_n ‖p(q[n+1]) − p(q[n])‖² + λ Σ_n ‖q[n+1] − q[n]‖²
    s.t. q[0] = IK(start),  p(q[N]) = x_g,  R(q[n]) = R_payload  (orientation held),
         q− ≤ q[n] ≤ q+,  |q[n+1] − q[n]| ≤ q̇_max·dt,
         sd(hull_k, O_j) ≥ d_safe for every moving link hull and the payload k, obstacle j,

where p(q) is the payload centre (CasADi forward kinematics of the robot model). Clearance is
certified per segment by a separating hyperplane (a, b) per (segment n, hull k, obstacle j), as
in the 2D planner (:mod:`lyapunov_policy.trajopt`): ‖a‖² ≤ 1, a·v − b ≥ d_safe + sweep_margin
for the vertices v of hull k placed at q[n] *and* at q[n+1], a·c − b ≤ 0 for the obstacle's
vertices c. This keeps the convex hull of the two placements d_safe away; a rotating link sweeps
slightly outside that hull between via points (a sagitta of at most r·Δθ²/8, about 1 mm here),
which ``sweep_margin`` absorbs and the verification (coal at sub-samples of the joint-space
segments) checks. Pairs are added lazily: those within ``activation_distance`` of d_safe along
the initial guess, then any pair the verification finds too close (at most ``max_rounds``).

The initial guess is the task-space demonstration of the payload alone
(:func:`lyapunov_policy.trajopt.get_planner`) lifted to joint space by IK along the path. The
stored demonstrations are the payload's task-space positions and velocities; the joint
trajectories travel with them (:func:`arm_demonstrations`, :func:`save_arm_demonstrations`).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .dataset import Demonstrations
from .errors import SceneError
from .geometry import ConvexHull, signed_distance
from .robot import IKSettings, RobotModel, solve_ik
from .scene import Scene
from .settings import build_settings
from .trajopt import IPOPT_SUCCESS, NO_PATH, VERIFY_TOL, StartError, get_planner, trajopt_settings

FloatArray = NDArray[np.float64]
Pair = tuple[int, int, int]  # (segment, moving hull, obstacle)


def top_height(scene: Scene, exclude: tuple[str, ...] = ("table", "robot_base")) -> float:
    """Lowest payload height (m) above every obstacle but ``exclude``: the top of the highest
    one plus the payload's half height plus d_safe."""
    tops = [o.hull.world_vertices[:, 2].max() for o in scene.obstacles if o.name not in exclude]
    if scene.dimension != 3 or not tops:
        raise SceneError(f"scene {scene.name!r}: needs to be 3D with obstacles to stand on")
    half = -float(scene.robot.world_vertices[:, 2].min())
    return float(max(tops)) + half + scene.safety_distance


def reachable_starts(
    scene: Scene,
    robot: RobotModel,
    step: float | None = None,
    min_height: float | None = None,
    check_links: bool = True,
    robot_obstacles: tuple[str, ...] = ("robot_base",),
    **ik: Any,
) -> tuple[FloatArray, FloatArray]:
    """Grid starts (K, 3) on top of the scene and their IK configurations (K, n).

    The scene's valid starts (free, at ``step``, default ``[demonstrations] grid_step``) at or
    above ``min_height`` (default :func:`top_height`) for which damped least-squares IK puts the
    payload there at its held orientation, within the joint limits (``ik``: IKSettings keys),
    and, with ``check_links``, every link keeps d_safe from the obstacles too (coal; links
    against ``robot_obstacles`` do not count).
    """
    from .sim import robot_clearance

    x = scene.valid_starts(step)
    h = top_height(scene) if min_height is None else float(min_height)
    x = x[x[:, 2] >= h - 1e-9]
    res = solve_ik(robot, x, settings=IKSettings(), **ik)
    x, q = x[res.success], res.q[res.success]
    if check_links and len(x):
        d = robot_clearance(robot, scene, q, robot_obstacles)  # (K, hulls, obstacles)
        keep = d.min(axis=(1, 2)) >= scene.safety_distance
        x, q = x[keep], q[keep]
    return x, q


@dataclass(frozen=True)
class ArmTrajOptSettings:
    """Joint-space trajectory optimization settings (see the module docstring)."""

    via_points: int | None = None  # N; None: scene.demonstrations.via_points
    dt: float | None = None  # s; None: the task-space planner's dt for the scene
    activation_distance: float = 0.03  # pairs within d_safe + this along the guess get planes, m
    sweep_margin: float = 1e-3  # extra clearance for the sweep between via points, m
    joint_regularization: float = 1e-3  # λ: weight of Σ‖Δq‖² (rad²) against Σ‖Δp‖² (m²)
    max_rounds: int = 3  # solves with added pairs when verification finds new close pairs
    max_iter: int = 500  # IPOPT iteration limit
    tol: float = 1e-7  # IPOPT tolerance
    verify_samples: int = 4  # coal sub-samples per joint-space segment
    robot_obstacles: tuple[str, ...] = ("robot_base",)  # obstacles that are part of the robot


def arm_trajopt_settings(
    base: ArmTrajOptSettings | None = None, **overrides: Any
) -> ArmTrajOptSettings:
    """:class:`ArmTrajOptSettings` with keyword overrides (unknown keys raise)."""
    return build_settings(ArmTrajOptSettings, base, **overrides)


@dataclass(frozen=True)
class ArmVerification:
    """Coal check of a joint trajectory (clearance at sub-samples, limits, speeds, goal)."""

    ok: bool
    min_distance: float  # m, smallest signed distance of any moving hull to any obstacle
    message: str = ""  # what failed ("" when ok)
    close_pairs: tuple[Pair, ...] = ()  # (segment, hull, obstacle) closer than d_safe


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
    rounds: int = 0  # IPOPT solves
    pairs: int = 0  # (segment, hull, obstacle) hyperplanes in the last round
    info: dict[str, Any] = field(default_factory=dict)  # path_length (m)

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
    """Joint-space trajectory optimizer of ``robot`` carrying its payload in ``scene``."""

    def __init__(
        self, scene: Scene, robot: RobotModel, settings: ArmTrajOptSettings | None = None
    ) -> None:
        if scene.dimension != 3:
            raise SceneError(f"scene {scene.name!r} is {scene.dimension}D; an arm needs 3D")
        self.scene = scene
        self.robot = robot
        self.settings = settings if settings is not None else ArmTrajOptSettings()
        self.N = int(self.settings.via_points or scene.demonstrations.via_points)
        self.task_planner = get_planner(scene, trajopt_settings(via_points=self.N))
        self.hull_names = robot.hull_names[1:]  # moving hulls: links 1..n, payload
        self._hulls = [*robot.links[1:], robot.payload_hull]
        self._tf_index = [*range(1, robot.n_joints + 1), robot.n_joints]
        own = set(self.settings.robot_obstacles)
        self._checked = np.array(
            [
                [name == "payload" or o.name not in own for o in scene.obstacles]
                for name in self.hull_names
            ]
        )  # (hulls, obstacles): the pairs that count
        self._rows = np.cumsum([0] + [len(h.vertices) for h in self._hulls])
        self._fk: Any = None

    # -- geometry (NumPy / coal) -------------------------------------------------------------
    def clearance(self, q: ArrayLike) -> FloatArray:
        """Signed distances (B, hulls, obstacles) at q (B, n), m (+inf: pairs that do not count)."""
        qa = np.atleast_2d(np.asarray(q, dtype=np.float64))
        tf = self.robot.forward_kinematics(qa)  # (B, n+1, 4, 4)
        out = np.full((len(qa), len(self._hulls), len(self.scene.obstacles)), np.inf)
        for b in range(len(qa)):
            for k, (h, i) in enumerate(zip(self._hulls, self._tf_index, strict=True)):
                placed = h.at(tf[b, i, :3, 3], tf[b, i, :3, :3])  # shares the coal geometry
                for j, obs in enumerate(self.scene.obstacles):
                    if self._checked[k, j]:
                        out[b, k, j] = signed_distance(placed, obs.hull).distance
        return out

    def verify(self, joints: ArrayLike, dt: float) -> ArmVerification:
        """Check a joint trajectory (N+1, n): coal clearance ≥ d_safe − 1e-6 at every via point
        and at ``verify_samples`` linear sub-samples of every segment, joint limits and speeds,
        the payload at the goal and at its held orientation."""
        r, s = self.robot, self.settings
        q = np.asarray(joints, dtype=np.float64)
        msgs = []
        if np.any(q < r.lower - 1e-7) or np.any(q > r.upper + 1e-7):
            msgs.append("joint limits exceeded")
        speed = np.abs(np.diff(q, axis=0)) / dt
        if np.any(speed > r.max_speed * (1 + 1e-6) + 1e-9):
            msgs.append(f"joint speed {float((speed / r.max_speed).max()):.3g}x the limit")
        miss = float(np.linalg.norm(r.payload_position(q[-1]) - self.scene.goal))
        if miss > 1e-5:
            msgs.append(f"payload ends {miss:.3g} m from the goal")
        if np.abs(r.flange(q)[:, :3, :3] - r.payload_rotation).max() > 1e-4:
            msgs.append("payload orientation not held")
        m = s.verify_samples + 1
        t = np.arange(m) / m
        steps = np.diff(q, axis=0)
        dense = (q[:-1, None, :] + t[None, :, None] * steps[:, None, :]).reshape(-1, r.n_joints)
        dense = np.vstack([dense, q[-1]])
        d = self.clearance(dense)  # (N·m + 1, hulls, obstacles)
        seg = np.minimum(np.arange(len(dense)) // m, len(q) - 2)
        bad = np.nonzero(d < self.scene.safety_distance - VERIFY_TOL)
        close = sorted({(int(seg[i]), int(k), int(j)) for i, k, j in zip(*bad, strict=True)})
        if close:
            n, k, j = close[0]
            msgs.append(
                f"{len(close)} (segment, hull, obstacle) pairs closer than d_safe, first "
                f"{self.hull_names[k]} / {self.scene.obstacles[j].name} on segment {n}"
            )
        return ArmVerification(not msgs, float(d.min()), "; ".join(msgs), tuple(close))

    def _plane_guess(self, joints: FloatArray, key: Pair) -> tuple[FloatArray, float]:
        """Supporting plane (a, b) of obstacle j facing hull k at the segment's midpoint."""
        seg, k, j = key
        q_mid = (joints[seg] + joints[seg + 1]) / 2
        v = self.robot.link_vertices(q_mid[None])[k + 1][0]
        obs = self.scene.obstacles[j].hull
        a = np.asarray(signed_distance(ConvexHull(v), obs).normal, dtype=np.float64)
        return a, float(np.max(obs.world_vertices @ a))

    # -- CasADi ------------------------------------------------------------------------------
    def _casadi_fk(self) -> Any:
        """CasADi function q -> (stacked hull vertices (V, 3), payload centre (3,), R (3, 3))."""
        if self._fk is None:
            import casadi as ca

            q = ca.SX.sym("q", self.robot.n_joints)
            tf = self.robot.casadi_forward_kinematics(q)
            verts = []
            for h, i in zip(self._hulls, self._tf_index, strict=True):
                t = tf[i]
                verts.append(
                    ca.DM(h.vertices) @ t[:3, :3].T + ca.repmat(t[:3, 3].T, len(h.vertices), 1)
                )
            f = tf[-1]
            p = f[:3, :3] @ ca.DM(self.robot.payload.offset) + f[:3, 3]
            self._fk = ca.Function("arm_fk", [q], [ca.vertcat(*verts), p, f[:3, :3]])
        return self._fk

    def _solve(
        self,
        guess: FloatArray,
        dt: float,
        pairs: list[Pair],
        planes: dict[Pair, tuple[FloatArray, float]],
    ) -> tuple[FloatArray, str, bool, dict[Pair, tuple[FloatArray, float]]]:
        """One IPOPT solve with hyperplanes for ``pairs``: (joints (N+1, n), status, success,
        the solved planes)."""
        import casadi as ca

        r, s, N = self.robot, self.settings, self.N
        n = r.n_joints
        fk = self._casadi_fk()
        rows = self._rows
        q0 = guess[0]
        qv = ca.SX.sym("q", n, N)  # q[1..N]
        ab = ca.SX.sym("ab", 4, len(pairs))
        cols = [ca.DM(q0)] + [qv[:, i] for i in range(N)]
        outs = [fk(c) for c in cols]
        obj: Any = 0
        g: list[Any] = []
        lbg: list[float] = []
        ubg: list[float] = []
        r_t = ca.DM(r.payload_rotation.T)
        lim = (r.max_speed * dt).tolist()
        for i in range(N):
            dq = cols[i + 1] - cols[i]
            obj += ca.sumsqr(outs[i + 1][1] - outs[i][1]) + s.joint_regularization * ca.sumsqr(dq)
            g.append(dq)
            lbg += [-v for v in lim]
            ubg += lim
            m = r_t @ outs[i + 1][2]  # identity when the payload orientation is held
            g.append(ca.vertcat(m[1, 0], m[2, 0], m[2, 1]))
            lbg += [0.0] * 3
            ubg += [0.0] * 3
        g.append(outs[N][1] - ca.DM(self.scene.goal))
        lbg += [0.0] * 3
        ubg += [0.0] * 3
        target = self.scene.safety_distance + s.sweep_margin
        d_start = self.clearance(q0)[0]  # a valid start may sit closer than d_safe + margin
        w0_ab = np.zeros((4, len(pairs)))
        for c, (seg, k, j) in enumerate(pairs):
            a, b = ab[:3, c], ab[3, c]
            g.append(ca.sumsqr(a))
            lbg.append(-np.inf)
            ubg.append(1.0)
            for end in (seg, seg + 1):
                v = outs[end][0][int(rows[k]) : int(rows[k + 1]), :]  # (v, 3)
                g.append(v @ a - b)
                lo = target if end > 0 else min(target, float(d_start[k, j]) - 1e-6)
                lbg += [lo] * v.shape[0]
                ubg += [np.inf] * v.shape[0]
            cv = self.scene.obstacles[j].hull.world_vertices
            g.append(ca.DM(cv) @ a - b)
            lbg += [-np.inf] * len(cv)
            ubg += [0.0] * len(cv)
            a0, b0 = planes[(seg, k, j)]
            w0_ab[:3, c], w0_ab[3, c] = a0, b0
        w = ca.vertcat(ca.vec(qv), ca.vec(ab))
        lbx = np.concatenate(
            [np.tile(r.lower, N), np.tile([-1.0, -1.0, -1.0, -np.inf], len(pairs))]
        )
        ubx = np.concatenate([np.tile(r.upper, N), np.tile([1.0, 1.0, 1.0, np.inf], len(pairs))])
        w0 = np.concatenate([guess[1:].ravel(), w0_ab.ravel(order="F")])
        opts: dict[str, Any] = {
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.sb": "yes",
            "ipopt.max_iter": s.max_iter,
            "ipopt.tol": s.tol,
            "ipopt.mu_strategy": "adaptive",
        }
        solver = ca.nlpsol("arm_trajopt", "ipopt", {"x": w, "f": obj, "g": ca.vertcat(*g)}, opts)
        sol = solver(x0=w0, lbx=lbx, ubx=ubx, lbg=np.array(lbg), ubg=np.array(ubg))
        stats = solver.stats()
        status = str(stats.get("return_status", "unknown"))
        x = np.asarray(sol["x"], dtype=np.float64).ravel()
        joints = np.vstack([q0, x[: n * N].reshape(N, n)])  # ca.vec is column-major: q[i] rows
        abv = x[n * N :].reshape(len(pairs), 4)
        solved = dict(planes)
        for c, key in enumerate(pairs):
            solved[key] = (abv[c, :3].copy(), float(abv[c, 3]))
        ok = bool(stats.get("success", False)) and status in IPOPT_SUCCESS
        return joints, status, ok, solved

    # -- plan --------------------------------------------------------------------------------
    def initial_guess(self, start: FloatArray) -> tuple[FloatArray, float] | None:
        """(joints (N+1, n), dt s) from the payload's task-space demonstration lifted by IK
        along the path (warm-started), or None when the task-space planner fails."""
        task = self.task_planner.plan(start, dt=self.settings.dt)
        if not task.success:
            return None
        ik = IKSettings()
        q = [solve_ik(self.robot, task.positions[0], settings=ik).q[0]]
        for p in task.positions[1:]:
            q.append(solve_ik(self.robot, p, q0=q[-1], settings=ik).q[0])
        return np.array(q), task.dt

    def plan(self, start: ArrayLike) -> ArmTrajOptResult:
        """Optimize the joint trajectory that carries the payload from ``start`` (3,) to the goal.

        Raises :class:`~lyapunov_policy.trajopt.StartError` for a start that is not free or not
        reachable; solver failures come back as a failed result with IPOPT's status.
        """
        t0 = time.perf_counter()
        s, N, n = self.settings, self.N, self.robot.n_joints
        x0 = self.task_planner.check_start(start)
        ik0 = solve_ik(self.robot, x0)
        if not ik0.success[0]:
            raise StartError(
                f"start {x0.tolist()} is out of the arm's reach with the payload held "
                f"(IK error {ik0.position_error[0]:.3g} m)"
            )
        init = self.initial_guess(x0)
        if init is None:
            nan = np.full((N + 1, 3), np.nan)
            return ArmTrajOptResult(
                x0,
                np.full((N + 1, n), np.nan),
                nan,
                nan,
                float(s.dt or np.nan),
                NO_PATH,
                False,
                ArmVerification(False, -np.inf, "no task-space path for the initial guess"),
                0.0,
                time.perf_counter() - t0,
            )
        guess, dt = init
        d = self.clearance(guess)  # (N+1, hulls, obstacles)
        near = np.nonzero(
            np.minimum(d[:-1], d[1:]) < self.scene.safety_distance + s.activation_distance
        )
        pairs = sorted({(int(a), int(b), int(c)) for a, b, c in zip(*near, strict=True)})
        planes = {key: self._plane_guess(guess, key) for key in pairs}
        solve_time = 0.0
        joints, status, ok = guess, "not solved", False
        verification = ArmVerification(False, -np.inf, "not solved")
        rounds = 0
        while rounds < s.max_rounds:
            rounds += 1
            t1 = time.perf_counter()
            joints, status, ok, planes = self._solve(guess, dt, pairs, planes)
            solve_time += time.perf_counter() - t1
            verification = self.verify(joints, dt)
            new = [key for key in verification.close_pairs if key not in pairs]
            if verification.ok or not new or not ok:
                break
            for key in new:
                planes[key] = self._plane_guess(joints, key)
            pairs = sorted(set(pairs) | set(new))
            guess = joints
        positions = self.robot.payload_position(joints)
        velocities = np.zeros_like(positions)
        velocities[:-1] = np.diff(positions, axis=0) / dt
        return ArmTrajOptResult(
            x0,
            joints,
            positions,
            velocities,
            dt,
            status,
            ok,
            verification,
            solve_time,
            time.perf_counter() - t0,
            rounds,
            len(pairs),
            {"path_length": float(np.linalg.norm(np.diff(positions, axis=0), axis=1).sum())},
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


# --------------------------------------------------------------------------------------------
# Collection (process pool, one planner per worker)
# --------------------------------------------------------------------------------------------

_WORKER: dict[str, ArmPlanner] = {}


def _init_arm_worker(
    source: str, where: str, robot: RobotModel, settings: ArmTrajOptSettings
) -> None:
    import signal

    from .scene import parse_scene

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    _WORKER["planner"] = ArmPlanner(parse_scene(source, where), robot, settings)


def _plan_one(planner: ArmPlanner, start: FloatArray) -> ArmTrajOptResult:
    """Plan from ``start``; an exception becomes a failed result (one bad start never ends a
    collection)."""
    try:
        return planner.plan(start)
    except Exception as exc:  # recorded as a failure with its message
        n, N = planner.robot.n_joints, planner.N
        nan = np.full((N + 1, 3), np.nan)
        msg = f"Error: {type(exc).__name__}: {exc}"
        return ArmTrajOptResult(
            np.asarray(start, dtype=np.float64),
            np.full((N + 1, n), np.nan),
            nan,
            nan,
            float("nan"),
            msg,
            False,
            ArmVerification(False, -np.inf, msg),
            0.0,
            0.0,
        )


def _plan_chunk(starts: FloatArray) -> list[ArmTrajOptResult]:
    planner = _WORKER["planner"]
    return [_plan_one(planner, x) for x in starts]


@dataclass(frozen=True, eq=False)
class ArmCollection:
    """Outcome of :func:`collect_arm`."""

    results: list[ArmTrajOptResult]  # one per start, in order
    demonstrations: Demonstrations | None  # the successful ones (None: none succeeded)
    joints: FloatArray  # (M, n) rad, stacked like demonstrations.positions
    wall_time: float  # s
    workers: int

    @property
    def n_success(self) -> int:
        return sum(r.success for r in self.results)


def collect_arm(
    scene: Scene,
    robot: RobotModel,
    starts: ArrayLike | None = None,
    limit: int | None = None,
    workers: int = 1,
    settings: ArmTrajOptSettings | None = None,
    **overrides: Any,
) -> ArmCollection:
    """Joint-space demonstrations from ``starts`` (K, 3) (default: :func:`reachable_starts`),
    thinned to ``limit`` evenly spread ones, on ``workers`` processes (``spawn`` pool, one
    :class:`ArmPlanner` per process, rebuilt from the scene TOML)."""
    from concurrent.futures import ProcessPoolExecutor

    from .collect import select_starts

    s = build_settings(ArmTrajOptSettings, settings, **overrides)
    t0 = time.perf_counter()
    x = reachable_starts(scene, robot)[0] if starts is None else starts
    x = select_starts(scene, x, limit)
    if workers <= 1:
        planner = ArmPlanner(scene, robot, s)
        results = [_plan_one(planner, xi) for xi in x]
    else:
        import multiprocessing

        if not scene.source:
            raise SceneError(f"scene {scene.name!r} has no TOML source for the workers")
        size = max(1, min(8, len(x) // (8 * workers) or 1))
        chunks = [x[i : i + size] for i in range(0, len(x), size)]
        ctx = multiprocessing.get_context("spawn")
        args = (scene.source, scene.path or scene.name, robot, s)
        with ProcessPoolExecutor(workers, ctx, _init_arm_worker, args) as pool:
            results = [r for chunk in pool.map(_plan_chunk, chunks) for r in chunk]
    good = [r for r in results if r.success]
    if good:
        demos, joints = arm_demonstrations(results, scene, robot)
    else:
        demos, joints = None, np.zeros((0, robot.n_joints))
    return ArmCollection(results, demos, joints, time.perf_counter() - t0, max(1, workers))


__all__ = [
    "ArmCollection",
    "ArmPlanner",
    "ArmTrajOptResult",
    "ArmTrajOptSettings",
    "ArmVerification",
    "arm_demonstrations",
    "arm_trajopt_settings",
    "collect_arm",
    "reachable_starts",
    "save_arm_demonstrations",
    "top_height",
]
