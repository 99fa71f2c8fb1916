"""Tracking a task-space policy with the arm: IK via points, joint speeds, the link guard.

:func:`track` runs any task-space :class:`~lyapunov_policy.policy.Policy` through IK in a
:class:`~lyapunov_policy.arm.simulator.Simulator`, with an optional push of the payload
mid-rollout, while a :class:`~lyapunov_policy.arm.guard.LinkGuard` keeps the links (which the
obstacle module does not see) off the obstacles; :func:`track_batch` runs many starts in
lockstep. The simulator judges every step of every run (its contacts are reported).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.arm.guard import LinkGuard
from lyapunov_policy.arm.ik import IKSettings, solve_ik, tilt_and_yaw
from lyapunov_policy.arm.ik_backends import IK_BACKENDS, ik_backend
from lyapunov_policy.arm.ik_backends import limit_joint_step as _limit_joint_step
from lyapunov_policy.arm.robot import FloatArray, RobotModel
from lyapunov_policy.arm.simulator import SimContact, Simulator
from lyapunov_policy.errors import SimulationError
from lyapunov_policy.policy import Policy
from lyapunov_policy.scene.scene import Scene
from lyapunov_policy.settings import Settings, build_settings


@dataclass(frozen=True)
class TrackSettings(Settings):
    """How :func:`track` drives the arm with a task-space policy."""

    dt: float | None = None  # control period, s; None: scene.evaluation.dt
    steps: int | None = None  # maximum number of steps; None: scene.evaluation.steps
    tolerance: float | None = None  # reached within this distance of the goal, m; None: scene's
    ik_iterations: int = 4  # damped least-squares iterations per via point
    ik_damping: float = 1e-3  # λ of the damped least squares of the tracking steps
    ik: str = "builtin"  # IK back end of the tracking steps (arm.ik_backends.IK_BACKENDS)
    perturb_step: int | None = None  # step at which the payload is pushed (None: never)
    perturbation: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the push, m (world)
    link_guard: bool = True  # keep every link off the obstacles (velocity damper, see LinkGuard)
    guard_distance: float = 0.002  # clearance the links keep, m
    guard_activation: float = 0.02  # pairs closer than this get a constraint, m
    guard_gain: float = 0.5  # share of the gap to guard_distance a link may close per step

    def validate(self) -> None:
        self.positive("dt", "tolerance", allow_none=True)
        self.positive("ik_damping", allow_zero=True)
        self.require(self.ik in IK_BACKENDS, f"ik must be one of {IK_BACKENDS}, got {self.ik!r}")
        self.require(self.steps is None or self.steps >= 0, f"steps must be >= 0, got {self.steps}")
        self.require(
            self.ik_iterations >= 0, f"ik_iterations must be >= 0, got {self.ik_iterations}"
        )
        self.require(
            self.perturb_step is None or self.perturb_step >= 0,
            f"perturb_step must be >= 0 or None, got {self.perturb_step}",
        )
        self.require(
            all(np.isfinite(self.perturbation)),
            f"perturbation must be finite, got {self.perturbation}",
        )
        if self.link_guard:
            d, a, g = self.guard_distance, self.guard_activation, self.guard_gain
            self.require(
                0.0 <= d < a and 0.0 < g <= 1.0,
                "the link guard needs 0 <= guard_distance < guard_activation and "
                f"0 < guard_gain <= 1, got {d}, {a}, {g}",
            )


@dataclass
class TrackResult:
    """One simulated rollout of a task-space policy."""

    payload: FloatArray  # (T+1, 3) payload centre as the simulator reports it, m
    targets: FloatArray  # (T+1, 3) via points commanded to IK, m
    joints: FloatArray  # (T+1, n) rad
    contacts: list[SimContact] = field(default_factory=list)  # robot-obstacle contacts
    reached: bool = False  # ‖payload − goal‖ <= tolerance at the end
    steps: int = 0  # steps taken (T)
    max_tracking_error: float = 0.0  # largest ‖payload − via point‖ after IK, m
    dt: float = 0.01  # s

    @property
    def collided(self) -> bool:
        """Whether the simulator reported any penetrating or touching contact."""
        return any(c.distance <= 0.0 for c in self.contacts)


def _free_pushes(scene: Scene, p: FloatArray, push: FloatArray) -> FloatArray:
    """push (B, 3) turned about z in steps of 45° until p + push is free and inside the
    limits; NaN rows where no direction is."""
    out = np.full_like(push, np.nan)
    todo = np.arange(len(p))
    for k in range(8):
        if todo.size == 0:
            break
        a = k * np.pi / 4
        c, s_ = np.cos(a), np.sin(a)
        d = push[todo].copy()
        d[:, 0], d[:, 1] = (
            c * push[todo, 0] - s_ * push[todo, 1],
            s_ * push[todo, 0] + c * push[todo, 1],
        )
        x = p[todo] + d
        ok = scene.is_free(x) & np.all((x >= scene.lower) & (x <= scene.upper), axis=1)
        out[todo[ok]] = d[ok]
        todo = todo[~ok]
    return out


def track(
    sim: Simulator,
    policy: Policy,
    start: ArrayLike,
    settings: TrackSettings | None = None,
    **overrides: Any,
) -> TrackResult:
    """Drive the payload with ``policy`` from ``start`` (3,) in ``sim`` until it reaches the goal.

    Each step reads the payload position p from the simulator, asks the policy for v(p), and
    tracks the via point p + v·dt with a few damped least-squares IK iterations warm-started at
    the current joints (or one QP step of mink or pink, ``ik``; see
    :mod:`~lyapunov_policy.arm.ik_backends`) (payload orientation held, up to a turn about the
    vertical when ``robot.free_yaw``; joint limits and speeds respected), lets the
    :class:`LinkGuard` correct the step so that no link closes in on an obstacle
    (``link_guard``), then limits the joint change to the joint speeds. With ``perturb_step``
    the payload is pushed by
    ``perturbation`` (m) at that step: the arm is moved there by IK at once (a push is not
    bound by the joint speeds) and the policy resumes from wherever the push left it. This is
    :func:`track_batch` for one start, with the whole joint path kept.
    """
    x0 = np.asarray(start, dtype=np.float64)
    if x0.shape != (3,):
        raise SimulationError(f"track needs a 3D start (3,), got shape {np.shape(start)}")
    res = track_batch(sim, policy, x0[None], settings, record=True, **overrides)
    k = int(res.steps[0])
    assert res.targets is not None and res.joints is not None  # record=True
    return TrackResult(
        res.payload[: k + 1, 0],
        res.targets[: k + 1, 0],
        res.joints[: k + 1, 0],
        res.contacts[0],
        bool(res.reached[0]),
        k,
        float(res.max_tracking_error[0]),
        res.dt,
    )


@dataclass
class BatchTrackResult:
    """Simulated rollouts of a task-space policy from B starts (:func:`track_batch`)."""

    starts: FloatArray  # (B, 3) m
    payload: (
        FloatArray  # (T+1, B, 3) payload centre as the simulator reports it (frozen at the end)
    )
    reached: NDArray[np.bool_]  # (B,) within the tolerance of the goal at the end
    steps: NDArray[np.int64]  # (B,) steps each run took
    contacts: list[list[SimContact]]  # per run, every robot-obstacle contact the simulator saw
    max_tracking_error: FloatArray  # (B,) largest ‖payload − via point‖ after IK, m
    final_joints: FloatArray  # (B, n) rad
    dt: float  # s
    wall_time: float  # s
    pushes: FloatArray | None = None  # (B, 3) m, the push each run got (NaN: none)
    targets: FloatArray | None = None  # (T+1, B, 3) m, via points sent to IK (record=True)
    joints: FloatArray | None = None  # (T+1, B, n) rad, the joint path (record=True)
    guarded_steps: NDArray[np.int64] | None = None  # (B,) steps the link guard changed
    max_yaw: FloatArray | None = None  # (B,) largest |yaw| of the payload (free yaw), rad

    def __len__(self) -> int:
        return len(self.starts)

    @property
    def collided(self) -> NDArray[np.bool_]:
        """(B,) whether the simulator reported a touching or penetrating contact in the run."""
        return np.array([any(c.distance <= 0.0 for c in cs) for cs in self.contacts], dtype=bool)

    def contact_counts(self) -> dict[str, int]:
        """Runs with at least one touching/penetrating contact, per robot part."""
        out: dict[str, int] = {}
        for cs in self.contacts:
            for part in {c.robot_part for c in cs if c.distance <= 0.0}:
                out[part] = out.get(part, 0) + 1
        return out

    def summary(self) -> dict[str, Any]:
        """Counts for reports: runs, reached, collided, contacts per part, steps, wall time."""
        return {
            "runs": len(self),
            "reached": int(self.reached.sum()),
            "collided": int(self.collided.sum()),
            "contacts_by_part": self.contact_counts(),
            "median_steps": float(np.median(self.steps)) if len(self) else 0.0,
            "max_tracking_error_m": float(self.max_tracking_error.max()) if len(self) else 0.0,
            "runs_guarded": int(np.count_nonzero(self.guarded_steps))
            if self.guarded_steps is not None
            else 0,
            "max_yaw_deg": float(np.degrees(self.max_yaw.max()))
            if self.max_yaw is not None and len(self)
            else 0.0,
            "wall_time_s": self.wall_time,
        }


def track_batch(
    sim: Simulator,
    policy: Policy,
    starts: ArrayLike,
    settings: TrackSettings | None = None,
    perturbations: ArrayLike | None = None,
    free_pushes: bool = False,
    record: bool = False,
    **overrides: Any,
) -> BatchTrackResult:
    """:func:`track` from every start (B, 3) at once: the same control law, vectorised.

    All runs advance in lockstep: one batched policy call and one batched damped least-squares
    IK step per control period for the runs still going, then the simulator is set to each run's
    joints in turn to read its payload position and its contacts (the simulator stays the
    judge of every step of every run). A run stops when it reaches the goal or after ``steps``
    steps. The push of ``perturb_step`` applies to every run that is still going then: the
    settings' ``perturbation`` (3,) for all, or ``perturbations`` (B, 3), one per run, m. With
    ``free_pushes`` a push that would put the payload where it is not free (closer than d_safe
    to an obstacle, or outside the limits) is turned about the vertical axis in steps of 45°
    until it does not (a push test is about recovering from a displacement, not about being
    shoved into the shelf); a run with no such direction is not pushed. ``pushes`` in the
    result holds the push each run got (NaN: none, or not running at that step). ``record``
    keeps the joint path and the commanded via points too (``joints``, ``targets``). Raises
    :class:`~lyapunov_policy.errors.SimulationError` for bad starts or pushes, or a start out
    of the arm's reach.
    """
    t0 = time.perf_counter()
    s = build_settings(TrackSettings, settings, **overrides)
    x0 = np.atleast_2d(np.asarray(starts, dtype=np.float64))
    if x0.ndim != 2 or x0.shape[1] != 3 or policy.dimension != 3:
        raise SimulationError(
            f"track_batch needs starts (B, 3) and a 3D policy, got starts {np.shape(starts)} "
            f"and a {policy.dimension}D policy"
        )
    if not np.all(np.isfinite(x0)):
        raise SimulationError("track_batch: starts contain NaN or infinite values")
    runs = _Lockstep(sim, policy, s, x0, perturbations, free_pushes, record)
    k = 0
    while k < runs.steps and not runs.done.all():
        runs.advance(k)
        k += 1
    return runs.result(time.perf_counter() - t0)


def _start_joints(robot: RobotModel, x0: FloatArray, ik: IKSettings) -> FloatArray:
    """Joints (B, n) that put the payload at the starts x0 (B, 3): at its held orientation
    where IK can (the demonstrations' start configurations), with a free yaw where it cannot.
    Raises :class:`SimulationError` for a start out of reach."""
    init = solve_ik(robot, x0, settings=ik, free_yaw=False)
    if robot.free_yaw and not init.success.all():
        miss = ~init.success
        again = solve_ik(robot, x0[miss], q0=init.q[miss], settings=ik)
        init.q[miss], init.success[miss] = again.q, again.success
        init.position_error[miss] = again.position_error
    if not init.success.all():
        bad = int(np.flatnonzero(~init.success)[0])
        raise SimulationError(
            f"{int((~init.success).sum())} of {len(x0)} starts are out of the arm's reach, "
            f"first {x0[bad].tolist()} (IK error {init.position_error[bad]:.3g} m)"
        )
    return init.q


def _push_table(s: TrackSettings, perturbations: ArrayLike | None, count: int) -> FloatArray:
    """The push (count, 3) of each run, m: ``perturbations`` or the settings' one for all."""
    if perturbations is None:
        return np.broadcast_to(np.asarray(s.perturbation, dtype=np.float64).reshape(3), (count, 3))
    push = np.asarray(perturbations, dtype=np.float64)
    if push.shape != (count, 3) or not np.all(np.isfinite(push)):
        raise SimulationError(
            f"perturbations must be finite with shape ({count}, 3), got {np.shape(perturbations)}"
        )
    return push


class _Lockstep:
    """The B runs of :func:`track_batch`: the control law (:meth:`advance`, one step of the
    runs still going) and the bookkeeping of what they did (:meth:`result`)."""

    def __init__(
        self,
        sim: Simulator,
        policy: Policy,
        s: TrackSettings,
        x0: FloatArray,
        perturbations: ArrayLike | None,
        free_pushes: bool,
        record: bool,
    ) -> None:
        scene, robot = sim.scene, sim.robot
        ev = scene.evaluation
        self.sim, self.policy, self.s, self.scene, self.robot = sim, policy, s, scene, robot
        self.dt = float(ev.dt if s.dt is None else s.dt)
        self.steps = int(ev.steps if s.steps is None else s.steps)
        self.tol = float(ev.tolerance if s.tolerance is None else s.tolerance)
        self.x0, self.free_pushes, self.record = x0, free_pushes, record
        B = len(x0)
        self.ik_full = IKSettings()  # placing the arm (start, push): converge tightly
        q = _start_joints(robot, x0, self.ik_full)
        # the tracking steps: the builtin's few damped least-squares iterations, or a QP library
        self.ik_step = (
            ik_backend("builtin", robot, damping=s.ik_damping, iterations=s.ik_iterations)
            if s.ik == "builtin"
            else ik_backend(s.ik, robot)
        )
        self.guard = (
            LinkGuard(robot, scene, s.guard_distance, s.guard_activation, s.guard_gain)
            if s.link_guard
            else None
        )
        self.goal = np.asarray(policy.goal, dtype=np.float64)
        self.push = _push_table(s, perturbations, B)
        self.q = q.copy()  # (B, n) rad
        self.applied = np.full((B, 3), np.nan)  # the push each run got
        self.p = np.empty((B, 3))  # payload centres, as the simulator reports them
        self.contacts: list[list[SimContact]] = [[] for _ in range(B)]
        everyone = np.arange(B)
        self._observe(everyone, 0)
        self.path = [self.p.copy()]
        self.via = [x0.copy()] if record else []  # the via point each run was sent to
        self.jpath = [self.q.copy()] if record else []
        self.n_steps = np.zeros(B, dtype=np.int64)
        self.worst = np.zeros(B)
        self.guarded = np.zeros(B, dtype=np.int64)
        self.yaw = np.zeros(B)
        self._turned(everyone)
        self.done = np.linalg.norm(self.p - self.goal, axis=1) <= self.tol

    def advance(self, k: int) -> None:
        """Step k -> k + 1 of the runs still going: command, simulate, book-keep."""
        idx = np.flatnonzero(~self.done)
        target, q_new = self._command(idx, k)
        self.q[idx] = q_new
        k += 1
        self._observe(idx, k)
        p = self.p
        self.worst[idx] = np.maximum(self.worst[idx], np.linalg.norm(p[idx] - target, axis=1))
        self._turned(idx)
        self.n_steps[idx] = k
        self.done[idx] = np.linalg.norm(p[idx] - self.goal, axis=1) <= self.tol
        self.path.append(p.copy())
        if self.record:
            self.via.append(self.via[-1].copy())
            self.via[-1][idx] = target
            self.jpath.append(self.q.copy())

    def _command(self, idx: NDArray[np.intp], k: int) -> tuple[FloatArray, FloatArray]:
        """(via points (b, 3), new joints (b, n)) of the runs ``idx`` at step k: the push of
        ``perturb_step`` (IK at once, not bound by the joint speeds), else the policy's via
        point p + v·dt through a few IK iterations, the joint speeds and the link guard."""
        s, robot = self.s, self.robot
        pa, qa = self.p[idx], self.q[idx]
        if s.perturb_step is not None and k == s.perturb_step:
            dx = self.push[idx].copy()
            if self.free_pushes:
                dx = _free_pushes(self.scene, pa, dx)
            self.applied[idx] = dx
            dx = np.nan_to_num(dx)
            target = pa + dx
            return target, solve_ik(robot, target, q0=qa, settings=self.ik_full).q
        v = np.asarray(self.policy(pa), dtype=np.float64).reshape(len(idx), 3)
        target = pa + v * self.dt
        q_new = self.ik_step.step(qa, target, self.dt)  # within the joint limits and speeds
        if self.guard is not None:
            dq, changed = self.guard(qa, q_new - qa)
            q_new = _limit_joint_step(robot, qa, qa + dq, self.dt)
            self.guarded[idx] += changed
        return target, q_new

    def _observe(self, idx: NDArray[np.intp], k: int) -> None:
        """Set the simulator to each run of ``idx`` in turn: its payload position, contacts."""
        for b in idx:
            self.sim.set_joints(self.q[b])
            self.p[b] = self.sim.payload_position()
            self.contacts[b].extend(self.sim.contacts(k))

    def _turned(self, idx: NDArray[np.intp]) -> None:
        """Update the largest |yaw| of the payload of the runs ``idx`` (free yaw only)."""
        robot = self.robot
        if robot.free_yaw:
            r = robot.flange(self.q[idx])[:, :3, :3]
            yaw = np.abs(tilt_and_yaw(r, robot.payload_rotation)[1])
            self.yaw[idx] = np.maximum(self.yaw[idx], yaw)

    def result(self, wall_time: float) -> BatchTrackResult:
        return BatchTrackResult(
            self.x0,
            np.array(self.path),
            self.done.copy(),
            self.n_steps,
            self.contacts,
            self.worst,
            self.q.copy(),
            self.dt,
            wall_time,
            self.applied,
            np.array(self.via) if self.record else None,
            np.array(self.jpath) if self.record else None,
            self.guarded,
            self.yaw,
        )


__all__ = ["BatchTrackResult", "TrackResult", "TrackSettings", "track", "track_batch"]
