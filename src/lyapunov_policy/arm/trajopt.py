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
in the 2D planner (:mod:`lyapunov_policy.demos.trajopt`): ‖a‖² ≤ 1, a·v − b ≥ d_safe + sweep_margin
for the vertices v of hull k placed at q[n] *and* at q[n+1], a·c − b ≤ 0 for the obstacle's
vertices c. This keeps the convex hull of the two placements d_safe away; a rotating link sweeps
slightly outside that hull between via points (a sagitta of at most r·Δθ²/8, about 1 mm here),
which ``sweep_margin`` absorbs and the verification (coal at sub-samples of the joint-space
segments) checks. Pairs are added lazily: those within ``activation_distance`` of d_safe along
the initial guess, then any pair the verification finds too close (at most ``max_rounds``).

The initial guess is a collision-free path of the payload alone lifted to joint space by IK
along the path: first the task-space planner's occupancy-grid path (``"grid"``, string-pulled
and evenly resampled; :func:`lyapunov_policy.demos.trajopt.get_planner`), then, should that plan
fail, its optimized task-space demonstration (``"trajopt"``: an IPOPT solve more, a better guess
where the arm has to work round an obstacle, about the same joint-space optima on the shelf at
a third more time per start; ``guesses`` sets the order). The stored demonstrations are the
payload's task-space positions and velocities; the joint trajectories travel with them
(:func:`arm_demonstrations`, :func:`save_arm_demonstrations`).

Speed (the pair set differs per start and per round, so the NLP's structure does too): the
NLP's three kinds of blocks (a segment, the goal, a hyperplane pair) and their derivatives are
CasADi functions built once per planner; a solve only maps them over its instances and scatters
their nonzeros into IPOPT's sparse gradient, Jacobian and Hessian of the Lagrangian (no
symbolic differentiation per solve, about 10x cheaper to set up than letting CasADi
differentiate the whole NLP, the same iterates). Clearances go to coal only where a cheap
lower bound (:meth:`ArmPlanner._lower_bounds`: separating gaps along facet normals, batched
NumPy) does not already settle the question, so activation and verification see the same
numbers coal alone would give.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.arm.robot import IKSettings, RobotModel, solve_ik
from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.demos.trajopt import (
    IPOPT_SUCCESS,
    NO_PATH,
    VERIFY_TOL,
    StartError,
    TrajOptError,
    get_planner,
    trajopt_settings,
)
from lyapunov_policy.errors import SceneError
from lyapunov_policy.scene.geometry import ConvexHull, signed_distance
from lyapunov_policy.scene.scene import Scene
from lyapunov_policy.settings import build_settings

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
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
    from lyapunov_policy.arm.sim import robot_clearance

    x = scene.valid_starts(step)
    h = top_height(scene) if min_height is None else float(min_height)
    x = x[x[:, 2] >= h - 1e-9]
    res = solve_ik(robot, x, settings=IKSettings(free_yaw=False), **ik)  # the NLP holds it
    x, q = x[res.success], res.q[res.success]
    if check_links and len(x):
        d = robot_clearance(robot, scene, q, robot_obstacles)  # (K, hulls, obstacles)
        keep = d.min(axis=(1, 2)) >= scene.safety_distance
        x, q = x[keep], q[keep]
    return x, q


#: How :class:`ArmPlanner` differentiates its NLP (see there).
DERIVATIVES = ("assembled", "casadi")
#: The payload path :meth:`ArmPlanner.initial_guess` lifts to joint space.
GUESSES = ("grid", "trajopt")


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
    derivatives: str = "assembled"  # "assembled" (block derivatives) or "casadi" (AD per solve)
    guesses: tuple[str, ...] = ("grid", "trajopt")  # initial guesses, tried until one succeeds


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


@dataclass(frozen=True, eq=False)
class _Block:
    """One kind of block of the joint-space NLP as CasADi functions of its local variables z
    (built once per planner, mapped over the block's instances in each solve), with the local
    sparsity of its derivatives."""

    value: Any  # (z, *data) -> (f (1, 1), g (m, 1))
    first: Any  # (z, *data) -> (f, g, ∇f (len(z), 1) dense, nonzeros of ∂g/∂z)
    second: Any  # (z, *data, σ, λ (m, 1)) -> nonzeros of triu ∇²_zz (σ f + λ·g)
    n_g: int  # m, constraint rows of one instance
    jac: tuple[IntArray, IntArray]  # local (row, col) of the ∂g/∂z nonzeros
    hess: tuple[IntArray, IntArray]  # local (row, col) of the triu Hessian nonzeros


def _block(name: str, z: Any, f: Any, g: Any, data: tuple[Any, ...] = ()) -> _Block:
    """The :class:`_Block` of objective term ``f`` and constraints ``g`` (SX in ``z``, ``data``)."""
    import casadi as ca

    sigma = ca.SX.sym("sigma")
    lam = ca.SX.sym("lam", g.shape[0])
    jac: Any = ca.jacobian(g, z)
    hess: Any = ca.triu(ca.hessian(sigma * f + ca.dot(lam, g), z)[0])
    grad = ca.densify(ca.gradient(f, z))
    jr, jc = jac.sparsity().get_triplet()
    hr, hc = hess.sparsity().get_triplet()
    return _Block(
        ca.Function(f"{name}_value", [z, *data], [f, g]),
        ca.Function(f"{name}_first", [z, *data], [f, g, grad, jac.nz[:]]),
        ca.Function(f"{name}_second", [z, *data, sigma, lam], [hess.nz[:]]),
        int(g.shape[0]),
        (np.asarray(jr, dtype=np.intp), np.asarray(jc, dtype=np.intp)),
        (np.asarray(hr, dtype=np.intp), np.asarray(hc, dtype=np.intp)),
    )


def _scatter(
    values: list[Any], rows: list[IntArray], cols: list[IntArray], shape: tuple[int, int]
) -> Any:
    """Sparse MX matrix of ``shape`` whose entry (r, c) is the sum of the ``values`` nonzeros
    placed there (entries with a negative index, the fixed start, are dropped).

    ``values`` are MX column vectors, ``rows``/``cols`` their global indices (same lengths)."""
    import casadi as ca

    v = ca.vertcat(*values)
    r, c = np.concatenate(rows), np.concatenate(cols)
    keep = np.flatnonzero((r >= 0) & (c >= 0))
    key = c[keep].astype(np.int64) * shape[0] + r[keep]  # column-major: CCS order once sorted
    unique, slot = np.unique(key, return_inverse=True)
    gather = ca.DM(ca.Sparsity.triplet(len(unique), v.shape[0], slot.tolist(), keep.tolist()), 1.0)
    sp = ca.Sparsity.triplet(
        shape[0], shape[1], (unique % shape[0]).tolist(), (unique // shape[0]).tolist()
    )
    return ca.MX(sp, ca.mtimes(gather, v))


@dataclass(frozen=True, eq=False)
class _NLP:
    """One solve's NLP (:meth:`ArmPlanner._nlp`): CasADi expressions, assembled derivatives,
    bounds and the starting point."""

    problem: dict[str, Any]  # nlpsol's {"x", "p", "f", "g"}, MX
    derivatives: dict[str, Any]  # nlpsol's "grad_f", "jac_g", "hess_lag" options (Functions)
    p: FloatArray  # (n,) q[0], rad
    x0: FloatArray  # (n·N + 4·P,) q[1..N], then (a, b) per pair
    lbx: FloatArray
    ubx: FloatArray
    lbg: FloatArray
    ubg: FloatArray
    order: list[Pair]  # the pairs in the order of their (a, b) in x


class ArmPlanner:
    """Joint-space trajectory optimizer of ``robot`` carrying its payload in ``scene``.

    The NLP's blocks (one segment, the goal, one (hull, obstacle) hyperplane pair) and their
    first and second derivatives are CasADi functions built once per planner; a solve maps them
    over its segments and pairs and hands IPOPT the assembled sparse gradient, Jacobian and
    Hessian of the Lagrangian (``derivatives="assembled"``), so no symbolic differentiation runs
    per solve. ``derivatives="casadi"`` lets CasADi differentiate the whole NLP instead (the
    reference; the same problem, slower to build).
    """

    def __init__(
        self, scene: Scene, robot: RobotModel, settings: ArmTrajOptSettings | None = None
    ) -> None:
        if scene.dimension != 3:
            raise SceneError(f"scene {scene.name!r} is {scene.dimension}D; an arm needs 3D")
        self.scene = scene
        self.robot = robot
        self.settings = settings if settings is not None else ArmTrajOptSettings()
        if self.settings.derivatives not in DERIVATIVES:
            raise TrajOptError(
                f"derivatives must be one of {DERIVATIVES}, got {self.settings.derivatives!r}"
            )
        if not self.settings.guesses or set(self.settings.guesses) - set(GUESSES):
            raise TrajOptError(
                f"guesses must be a non-empty tuple of {GUESSES}, got {self.settings.guesses!r}"
            )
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
        self._blocks: dict[Any, _Block] = {}
        self._bounds_data()

    # -- geometry (NumPy / coal) -------------------------------------------------------------
    def _bounds_data(self) -> None:
        """Padded vertices and facets of the moving hulls (own frames) and of the obstacles
        (world) for :meth:`_lower_bounds`; a padded row repeats the first (never changes a min
        or a max)."""

        def pad(blocks: list[FloatArray]) -> FloatArray:
            m = max(len(b) for b in blocks)
            return np.stack([np.concatenate([b, np.repeat(b[:1], m - len(b), 0)]) for b in blocks])

        def facets(h: ConvexHull) -> FloatArray:
            eq = np.column_stack([h.facet_normals, h.facet_offsets])  # n·x <= o, hull frame
            return np.unique(np.round(eq, 12), axis=0)  # qhull repeats a split facet

        obstacles = [ConvexHull(o.hull.world_vertices) for o in self.scene.obstacles]
        self._hull_v = pad([h.vertices for h in self._hulls])  # (K, V, 3)
        hull_f = pad([facets(h) for h in self._hulls])  # (K, F, 4)
        self._hull_n = np.ascontiguousarray(hull_f[..., :3])  # (K, F, 3), unit, hull frame
        self._obs_v = pad([o.vertices for o in obstacles])  # (J, M, 3)
        obs_f = pad([facets(o) for o in obstacles])  # (J, G, 4)
        self._obs_n = np.ascontiguousarray(obs_f[..., :3])  # (J, G, 3), unit, world
        self._obs_o = np.ascontiguousarray(obs_f[..., 3])  # (J, G), m
        # (A view that is neither C- nor F-ordered sends a matrix product down NumPy's slow
        # path: every array here is contiguous.)
        self._obs_c = np.stack([o.vertices.mean(axis=0) for o in obstacles])  # (J, 3)
        self._n_obs_v = [len(o.vertices) for o in obstacles]

    def _placements(self, q: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Transforms (B, n+1, 4, 4), world vertices (B, K, V, 3) and rotations (B, K, 3, 3)
        of the moving hulls at q (B, n)."""
        tf = self.robot.forward_kinematics(q)
        t = tf[:, self._tf_index]  # (B, K, 4, 4)
        rot = t[..., :3, :3]
        verts = np.einsum("bkij,kvj->bkvi", rot, self._hull_v) + t[:, :, None, :3, 3]
        return tf, verts, rot

    def _lower_bounds(self, verts: FloatArray, rot: FloatArray) -> FloatArray:
        """Lower bounds (B, K, J) of the signed distance of each moving hull (world vertices
        (B, K, V, 3), rotations (B, K, 3, 3)) to each obstacle, m; +inf where the pair does not
        count.

        For a unit direction u, min_v u·v − max_c u·c over the hull's vertices v and the
        obstacle's c is at most the signed distance (equality for the best u when the sets
        are apart; inside, the best u only overestimates the penetration depth), so the
        largest such gap over a few directions is a sound lower bound: the obstacle's facet
        normals, the hull's facet normals and the direction between their centres.
        """
        b, k, v, _ = verts.shape
        j = len(self._obs_n)
        # (Reductions run over the leading axis of contiguous arrays: much faster in NumPy.)
        by_vertex = np.ascontiguousarray(np.moveaxis(verts, 2, 0))  # (V, B, K, 3)
        # Obstacle facets: min over the hull's vertices of n·v − o.
        proj = by_vertex.reshape(-1, 3) @ self._obs_n.reshape(-1, 3).T  # (V·B·K, J·G)
        lb = (proj.reshape(v, b * k, -1).min(axis=0).reshape(b, k, j, -1) - self._obs_o).max(-1)
        # Hull facets, in the world: min over the obstacle's vertices of m·c − max_v m·v.
        normals = rot @ np.swapaxes(self._hull_n, 1, 2)  # (B, K, 3, F)
        top = (verts @ normals).max(axis=2)  # (B, K, F)
        flat = np.moveaxis(normals, 2, 0).reshape(3, -1)  # (3, B·K·F)
        low = (self._obs_v.reshape(-1, 3) @ flat).reshape(j, -1, b * k * top.shape[-1]).min(1)
        gap = (low.reshape(j, b, k, -1) - top).max(axis=-1)  # (J, B, K)
        lb = np.maximum(lb, np.moveaxis(gap, 0, -1))
        # Centre to centre.
        centre = verts.mean(axis=2)  # (B, K, 3): the mean of the (padded) vertices is inside
        u = centre[:, :, None, :] - self._obs_c  # (B, K, J, 3)
        u /= np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), 1e-12)
        hv = np.min(u @ np.swapaxes(verts, 2, 3), axis=-1)  # (B, K, J)
        oc = np.stack([u[:, :, i] @ self._obs_v[i].T for i in range(j)], axis=2).max(axis=-1)
        lb = np.maximum(lb, hv - oc)
        return np.where(self._checked[None], lb, np.inf)

    def _coal(self, tf: FloatArray, which: tuple[Any, ...]) -> list[Any]:
        """coal :class:`~lyapunov_policy.scene.geometry.Contact` of hull k at configuration b
        (transforms ``tf`` (B, n+1, 4, 4)) with obstacle j, for each (b, k, j) of ``which``."""
        out = []
        for b, k, j in zip(*which, strict=True):
            t = tf[b, self._tf_index[k]]
            placed = self._hulls[k].at(t[:3, 3], t[:3, :3])  # shares the coal geometry
            out.append(signed_distance(placed, self.scene.obstacles[j].hull))
        return out

    def _distances_below(self, q: FloatArray, threshold: float) -> tuple[FloatArray, FloatArray]:
        """(distances, lower bounds) (B, K, J) at q (B, n), m: coal's exact distance wherever
        the lower bound is below ``threshold``, the lower bound (>= threshold) elsewhere."""
        tf, verts, rot = self._placements(q)
        lb = self._lower_bounds(verts, rot)
        d = lb.copy()
        need = np.nonzero(lb < threshold)
        d[need] = [c.distance for c in self._coal(tf, need)]
        return d, lb

    def clearance(self, q: ArrayLike) -> FloatArray:
        """Signed distances (B, hulls, obstacles) at q (B, n), m (+inf: pairs that do not count),
        coal for every pair."""
        qa = np.atleast_2d(np.asarray(q, dtype=np.float64))
        b, k, j = np.nonzero(np.broadcast_to(self._checked, (len(qa), *self._checked.shape)))
        out = np.full((len(qa), *self._checked.shape), np.inf)
        out[b, k, j] = [
            c.distance for c in self._coal(self.robot.forward_kinematics(qa), (b, k, j))
        ]
        return out

    def verify(self, joints: ArrayLike, dt: float) -> ArmVerification:
        """Check a joint trajectory (N+1, n): clearance ≥ d_safe − 1e-6 at every via point and
        at ``verify_samples`` linear sub-samples of every segment, joint limits and speeds, the
        payload at the goal and at its held orientation.

        A (sample, hull, obstacle) pair whose cheap lower bound (:meth:`_lower_bounds`) already
        clears d_safe needs no coal query; every other one gets coal's exact distance, and the
        smallest distance is found by querying in increasing order of the bounds until the next
        bound exceeds the smallest distance found (so ``min_distance`` is coal's, as before).
        """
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
        limit = self.scene.safety_distance - VERIFY_TOL
        tf, verts, rot = self._placements(dense)
        lb = self._lower_bounds(verts, rot)  # (N·m + 1, hulls, obstacles)
        d = np.full(lb.shape, np.inf)
        need = np.nonzero(lb < limit)
        d[need] = [c.distance for c in self._coal(tf, need)]
        best = float(d.min())
        # The smallest distance: a pair whose bound is below the best found so far may hold it.
        bound = np.where(np.isfinite(d), np.inf, lb).ravel()
        for i in np.argsort(bound, kind="stable"):
            if not bound[i] < best:
                break
            b, k, j = np.unravel_index(i, lb.shape)
            d[b, k, j] = self._coal(tf, ([b], [k], [j]))[0].distance
            best = min(best, float(d[b, k, j]))
        seg = np.minimum(np.arange(len(dense)) // m, len(q) - 2)
        bad = np.nonzero(d < limit)
        close = sorted({(int(seg[i]), int(k), int(j)) for i, k, j in zip(*bad, strict=True)})
        if close:
            n, k, j = close[0]
            msgs.append(
                f"{len(close)} (segment, hull, obstacle) pairs closer than d_safe, first "
                f"{self.hull_names[k]} / {self.scene.obstacles[j].name} on segment {n}"
            )
        return ArmVerification(not msgs, best, "; ".join(msgs), tuple(close))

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
        for c, contact in enumerate(self._coal(tf, (np.arange(len(keys)), k, j))):
            a = np.asarray(contact.normal, dtype=np.float64)
            out[keys[c]] = (a, float(np.max(self.scene.obstacles[j[c]].hull.world_vertices @ a)))
        return out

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

    def _block_of(self, kind: Any) -> _Block:
        """The NLP block ``"segment"`` (z = [q[n], q[n+1]]: objective term, speed rows, the held
        orientation at q[n+1]), ``"goal"`` (z = q[N]: p(q[N]) − x_g) or ``(k, m)`` (z =
        [q[n], q[n+1], a, b], data: the (m, 3) obstacle vertices: ‖a‖², the hull's vertex rows
        a·v − b at both ends, the obstacle's rows a·c − b), built on first use."""
        if kind in self._blocks:
            return self._blocks[kind]
        import casadi as ca

        r, n = self.robot, self.robot.n_joints
        fk = self._casadi_fk()
        qa, qb = ca.SX.sym("qa", n), ca.SX.sym("qb", n)
        va, pa, _ = fk(qa)
        vb, pb, rb = fk(qb)
        if kind == "segment":
            obj = ca.sumsqr(pb - pa) + self.settings.joint_regularization * ca.sumsqr(qb - qa)
            m = ca.DM(r.payload_rotation.T) @ rb  # identity when the payload orientation is held
            g = ca.vertcat(qb - qa, m[1, 0], m[2, 0], m[2, 1])
            block = _block("segment", ca.vertcat(qa, qb), obj, g)
        elif kind == "goal":
            block = _block("goal", qb, ca.SX(0), pb - ca.DM(self.scene.goal))
        else:
            k, n_c = kind
            ab, c = ca.SX.sym("ab", 4), ca.SX.sym("c", n_c, 3)
            a, b = ab[:3], ab[3]
            lo, hi = int(self._rows[k]), int(self._rows[k + 1])
            g = ca.vertcat(ca.sumsqr(a), va[lo:hi, :] @ a - b, vb[lo:hi, :] @ a - b, c @ a - b)
            block = _block(f"pair_{k}_{n_c}", ca.vertcat(qa, qb, ab), ca.SX(0), g, (c,))
        self._blocks[kind] = block
        return block

    def _nlp(
        self,
        guess: FloatArray,
        dt: float,
        pairs: list[Pair],
        planes: dict[Pair, tuple[FloatArray, float]],
        d_start: FloatArray | None = None,
    ) -> _NLP:
        """The NLP with hyperplanes for ``pairs``, started at ``guess`` (N+1, n) and ``planes``
        (a (3,), b per pair). ``d_start`` (hulls, obstacles) is the clearance at guess[0] (m;
        computed when None; it needs to be exact only where below d_safe + sweep_margin)."""
        import casadi as ca

        r, s, N = self.robot, self.settings, self.N
        n = r.n_joints
        q0 = guess[0]
        if d_start is None:
            d_start = self.clearance(q0)[0]
        n_c = self._n_obs_v
        # Pairs grouped by block kind (hull, obstacle vertex count): one map call per group.
        order = sorted(pairs, key=lambda key: (key[1], n_c[key[2]], key))
        P = len(order)
        x = ca.MX.sym("x", n * N + 4 * P)
        p = ca.MX.sym("p", n)  # q[0]
        lam_f = ca.MX.sym("lam_f")
        q = ca.horzcat(p, ca.reshape(x[: n * N], n, N))  # (n, N+1): column i is q[i]
        ab = ca.reshape(x[n * N :], 4, P)
        var_q = np.hstack([np.full((n, 1), -1), np.arange(n * N).reshape(N, n).T])  # (n, N+1)
        var_ab = (n * N + np.arange(4 * P)).reshape(P, 4).T  # (4, P)
        instances: list[tuple[_Block, Any, IntArray, list[Any], bool]] = [
            (
                self._block_of("segment"),
                ca.vertcat(q[:, :N], q[:, 1:]),
                np.vstack([var_q[:, :N], var_q[:, 1:]]),
                [],
                True,
            ),
            (self._block_of("goal"), q[:, N], var_q[:, N:], [], False),
        ]
        start = 0
        while start < P:
            kind = (order[start][1], n_c[order[start][2]])
            stop = start
            while stop < P and (order[stop][1], n_c[order[stop][2]]) == kind:
                stop += 1
            seg = np.array([key[0] for key in order[start:stop]])
            cv = np.hstack([self._obs_v[key[2], : kind[1]] for key in order[start:stop]])
            instances.append(
                (
                    self._block_of(kind),
                    ca.vertcat(q[:, seg.tolist()], q[:, (seg + 1).tolist()], ab[:, start:stop]),
                    np.vstack([var_q[:, seg], var_q[:, seg + 1], var_ab[:, start:stop]]),
                    [ca.DM(cv)],
                    False,
                )
            )
            start = stop
        n_g = sum(blk.n_g * var.shape[1] for blk, _, var, _, _ in instances)
        lam_g = ca.MX.sym("lam_g", n_g)
        f: Any = 0
        f_first: Any = 0
        g, g_first, grad = [], [], []
        jac: tuple[list[Any], list[IntArray], list[IntArray]] = ([], [], [])
        hess: tuple[list[Any], list[IntArray], list[IntArray]] = ([], [], [])
        grad_at: list[IntArray] = []
        row = 0
        for blk, z, var, data, objective in instances:
            count = var.shape[1]
            rows = row + blk.n_g * np.arange(count)  # first row of each instance
            fv, gv = blk.value.map(count)(z, *data)
            f1, g1, gr, jnz = blk.first.map(count)(z, *data)
            lam = ca.reshape(lam_g[row : row + blk.n_g * count], blk.n_g, count)
            hnz = blk.second.map(count)(z, *data, lam_f, lam)
            g.append(ca.vec(gv))
            g_first.append(ca.vec(g1))
            if objective:
                f = ca.sum2(fv)
                f_first = ca.sum2(f1)
                grad.append(ca.vec(gr))
                grad_at.append(var.ravel(order="F"))
            jr, jc = blk.jac
            jac[0].append(ca.vec(jnz))
            jac[1].append((jr[:, None] + rows[None, :]).ravel(order="F"))
            jac[2].append(var[jc].ravel(order="F"))
            hr, hc = blk.hess
            hess[0].append(ca.vec(hnz))
            hi, hj = var[hr].ravel(order="F"), var[hc].ravel(order="F")
            hess[1].append(np.minimum(hi, hj))  # upper triangle: local order is global order
            hess[2].append(np.maximum(hi, hj))
            row += blk.n_g * count
        n_x = x.shape[0]
        zeros = [np.zeros_like(v) for v in grad_at]
        derivatives = {
            "grad_f": ca.Function(
                "grad_f",
                [x, p],
                [f_first, ca.densify(_scatter(grad, grad_at, zeros, (n_x, 1)))],
                ["x", "p"],
                ["f", "grad_f_x"],
            ),
            "jac_g": ca.Function(
                "jac_g",
                [x, p],
                [ca.vertcat(*g_first), _scatter(*jac, (n_g, n_x))],
                ["x", "p"],
                ["g", "jac_g_x"],
            ),
            "hess_lag": ca.Function(
                "hess_lag",
                [x, p, lam_f, lam_g],
                [_scatter(*hess, (n_x, n_x))],
                ["x", "p", "lam_f", "lam_g"],
                ["triu_hess_gamma_x_x"],
            ),
        }
        # Bounds, in the row order above: segments, goal, pair groups.
        target = self.scene.safety_distance + s.sweep_margin
        lim = r.max_speed * dt
        lbg = [np.tile(np.concatenate([-lim, np.zeros(3)]), N), np.zeros(3)]
        ubg = [np.tile(np.concatenate([lim, np.zeros(3)]), N), np.zeros(3)]
        w0_ab = np.zeros((4, P))
        for c, key in enumerate(order):
            seg_c, k, j = key
            n_v = int(self._rows[k + 1] - self._rows[k])
            # A valid start may sit closer than d_safe + margin: never ask for more than it has.
            lo = target if seg_c > 0 else min(target, float(d_start[k, j]) - 1e-6)
            lbg.append(
                np.concatenate(
                    [[-np.inf], np.full(n_v, lo), np.full(n_v, target), [-np.inf] * n_c[j]]
                )
            )
            ubg.append(np.concatenate([[1.0], np.full(2 * n_v, np.inf), np.zeros(n_c[j])]))
            a0, b0 = planes[key]
            w0_ab[:3, c], w0_ab[3, c] = a0, b0
        lbx = np.concatenate([np.tile(r.lower, N), np.tile([-1.0, -1.0, -1.0, -np.inf], P)])
        ubx = np.concatenate([np.tile(r.upper, N), np.tile([1.0, 1.0, 1.0, np.inf], P)])
        w0 = np.concatenate([guess[1:].ravel(), w0_ab.ravel(order="F")])
        return _NLP(
            {"x": x, "p": p, "f": f, "g": ca.vertcat(*g)},
            derivatives,
            q0.copy(),
            w0,
            lbx,
            ubx,
            np.concatenate(lbg),
            np.concatenate(ubg),
            order,
        )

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
        nan = np.full((N + 1, 3), np.nan)
        joints, dt, status, ok = np.full((N + 1, n), np.nan), float(s.dt or np.nan), NO_PATH, False
        verification = ArmVerification(False, -np.inf, "no task-space path for the initial guess")
        times = {"guess_time": 0.0, "solve_time": 0.0, "verify_time": 0.0}
        rounds = iterations = 0
        pairs: list[Pair] = []
        used = ""
        for kind in s.guesses:
            t1 = time.perf_counter()
            init = self.initial_guess(x0, ik0.q[0], kind)
            times["guess_time"] += time.perf_counter() - t1
            if init is None:
                continue
            used = kind
            guess, dt = init
            # Exact (coal) wherever the pair could be within the activation distance (or where
            # the start's clearance bounds its first segment's planes, see _nlp).
            reach = max(s.activation_distance, s.sweep_margin + 1e-6)
            d, _ = self._distances_below(guess, self.scene.safety_distance + reach)
            near = np.nonzero(
                np.minimum(d[:-1], d[1:]) < self.scene.safety_distance + s.activation_distance
            )
            pairs = sorted({(int(a), int(b), int(c)) for a, b, c in zip(*near, strict=True)})
            planes = self._plane_guesses(guess, pairs)
            for _ in range(s.max_rounds):
                rounds += 1
                t1 = time.perf_counter()
                joints, status, ok, planes, its = self._solve(guess, dt, pairs, planes, d[0])
                t2 = time.perf_counter()
                times["solve_time"] += t2 - t1
                iterations += its
                verification = self.verify(joints, dt)
                times["verify_time"] += time.perf_counter() - t2
                new = [key for key in verification.close_pairs if key not in pairs]
                if verification.ok or not new or not ok:
                    break
                planes.update(self._plane_guesses(joints, new))
                pairs = sorted(set(pairs) | set(new))
                guess = joints
            if ok and verification.ok:
                break
        if not used:
            return ArmTrajOptResult(
                x0,
                joints,
                nan,
                nan,
                dt,
                status,
                False,
                verification,
                0.0,
                time.perf_counter() - t0,
            )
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
            times["solve_time"],
            time.perf_counter() - t0,
            rounds,
            len(pairs),
            {
                "path_length": float(np.linalg.norm(np.diff(positions, axis=0), axis=1).sum()),
                "guess": used,
                "guess_time": times["guess_time"],
                "verify_time": times["verify_time"],
                "cpu_time": time.process_time() - c0,
                "iterations": iterations,
            },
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
    "ArmPlanner",
    "ArmTrajOptResult",
    "ArmTrajOptSettings",
    "ArmVerification",
    "arm_demonstrations",
    "arm_trajopt_settings",
    "reachable_starts",
    "save_arm_demonstrations",
    "top_height",
]
