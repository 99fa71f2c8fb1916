"""The fixed-rate control loop: a task-space policy driving a velocity-controlled arm.

Each cycle of :func:`run_policy`, at absolute deadlines t0 + k/rate on ``time.perf_counter``:
read the joint state → payload position by FK → the (modulated) policy's velocity v and V →
the via point p + v·dt through a few damped least-squares IK iterations (free yaw, joint
clamping, as the tracker of :mod:`lyapunov_policy.arm.sim`) → joint speeds limited → the
:class:`~lyapunov_policy.arm.sim.LinkGuard` keeps the links off the obstacles → the joint
velocity command (Δq/dt) → the :class:`~lyapunov_policy.control.supervisor.Supervisor`
checks it one step ahead → command, record. A simulated robot runs on simulated time (no
sleeping; ``realtime=True`` makes it keep wall-clock deadlines too). The robot is never left
moving: on any way out the loop commands zero velocity and stops it.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.arm.ik import IKSettings, solve_ik
from lyapunov_policy.arm.robot import FloatArray, RobotModel
from lyapunov_policy.arm.sim import LinkGuard
from lyapunov_policy.control.result import RunResult
from lyapunov_policy.control.robot import DryRunRobot, Robot, RobotBackendError
from lyapunov_policy.control.supervisor import (
    Stop,
    StopReason,
    Supervisor,
    SupervisorSettings,
)
from lyapunov_policy.errors import LyapunovPolicyError, SettingsError
from lyapunov_policy.policy import Policy
from lyapunov_policy.scene.scene import Scene
from lyapunov_policy.settings import Settings, build_settings


@dataclass(frozen=True)
class LoopSettings(Settings):
    """How :func:`run_policy` turns the policy's velocity into joint velocity commands."""

    tolerance: float | None = None  # reached within this distance of the goal, m; None: scene's
    ik_iterations: int = 2  # damped least-squares iterations per cycle (the step is tiny)
    ik_damping: float = 1e-3  # λ of the damped least squares
    link_guard: bool = True  # keep every link off the obstacles (velocity damper)
    guard_distance: float = 0.003  # clearance the links keep, m (above the stop distance)
    guard_activation: float = 0.02  # pairs closer than this get a constraint, m
    guard_gain: float = 0.5  # share of the gap to guard_distance a link may close per cycle
    joint_margin: float = 0.01  # rad: commands keep the joints this far inside their limits
    # (more than the supervisor's stop margin, so a push toward a limit is steered back, not
    # stopped)
    realtime: bool | None = None  # sleep to wall-clock deadlines; None: unless simulated
    stop_at_goal: bool = True  # end the run once the payload is within the tolerance
    compiled: bool = True  # run the control law compiled (deploy.fast_arm) where Numba is

    def validate(self) -> None:
        self.positive("tolerance", allow_none=True)
        self.positive("ik_damping", "joint_margin", allow_zero=True)
        self.require(self.ik_iterations >= 1, f"ik_iterations must be >= 1: {self.ik_iterations}")
        d, a, g = self.guard_distance, self.guard_activation, self.guard_gain
        self.require(
            0.0 <= d < a and 0.0 < g <= 1.0,
            f"the link guard needs 0 <= guard_distance < guard_activation and 0 < guard_gain "
            f"<= 1, got {d}, {a}, {g}",
        )


#: Control rates the loop accepts, Hz.
RATE_RANGE = (1.0, 1000.0)


class Controller:
    """The control law of one cycle: joint velocities (n,) from measured joints (n,)."""

    def __init__(
        self, policy: Policy, scene: Scene, model: RobotModel, dt: float, s: LoopSettings
    ) -> None:
        self.policy, self.model, self.dt = policy, model, dt
        self.margin = s.joint_margin
        # IK (and its joint clamping) works inside the margin, so a joint pushed toward a limit
        # is locked there and the other joints take over, instead of the step being cut
        model = _inset(model, s.joint_margin)
        self.ik = IKSettings(damping=s.ik_damping, iterations=s.ik_iterations, tolerance=1e-9)
        self.guard = (
            LinkGuard(model, scene, s.guard_distance, s.guard_activation, s.guard_gain)
            if s.link_guard
            else None
        )
        self.ik_model = model
        self.cycle = _fast_cycle(policy, scene, model, dt, s) if s.compiled else None

    def __call__(self, q: FloatArray) -> tuple[FloatArray, FloatArray, float]:
        """(payload position (3,) m, joint velocities (n,) rad/s, V) at measured q (n,)."""
        m, dt = self.model, self.dt
        if self.cycle is not None:  # the same law, compiled (deploy.fast_arm, to ~1e-12 rad)
            pc = self.cycle.payload_position(q)  # (3,) m
            q_next = self.cycle(pc, q)[None]  # (1, n)
            q_next = _limit_speed(m, q[None], q_next, dt, self.margin)
            value = self.cycle.step.value  # V from the same network pass
            if value is None:
                value = float(self.policy.batch_value(pc[None])[0])
            return pc, (q_next[0] - q) / dt, value
        qb = q[None]  # (1, n)
        p = m.payload_position(qb)  # (1, 3)
        v, value = self.policy.velocity_and_value(p)  # (1, 3) m/s, (1,)
        q_new = solve_ik(self.ik_model, p + v * dt, q0=qb, settings=self.ik).q  # (1, n)
        q_new = _limit_speed(m, qb, q_new, dt, self.margin)
        if self.guard is not None:
            step, _ = self.guard(qb, q_new - qb)
            q_new = _limit_speed(m, qb, qb + step, dt, self.margin)
        return p[0], (q_new[0] - q) / dt, float(value[0])


def _inset(model: RobotModel, margin: float) -> RobotModel:
    """``model`` with every joint's limits moved ``margin`` rad inward (same geometry)."""
    if margin <= 0:
        return model
    joints = [
        dataclasses.replace(j, lower=j.lower + margin, upper=j.upper - margin) for j in model.joints
    ]
    return RobotModel(
        model.name,
        joints,
        list(model.links),
        model.payload,
        T_world_base=model.T_world_base,
        link_names=list(model.link_names),
        payload_rotation=model.payload_rotation,
        rest=np.clip(model.rest, model.lower + margin, model.upper - margin),
        free_yaw=model.free_yaw,
    )


def _fast_cycle(policy: Policy, scene: Scene, model: RobotModel, dt: float, s: LoopSettings) -> Any:
    """The compiled twin of :class:`Controller`'s law (:class:`ArmControlCycle`), or None when
    the policy has no compiled step (not a Lyapunov or modulated policy) or Numba is missing."""
    from lyapunov_policy.arm.tracker import TrackSettings
    from lyapunov_policy.deploy.fast_arm import ArmControlCycle

    track = TrackSettings(
        dt=dt,
        ik_iterations=s.ik_iterations,
        ik_damping=s.ik_damping,
        link_guard=s.link_guard,
        guard_distance=s.guard_distance,
        guard_activation=s.guard_activation,
        guard_gain=s.guard_gain,
    )
    try:
        cycle = ArmControlCycle(model, scene, policy, track)
    except TypeError:  # a policy kind without a compiled step
        return None
    return cycle if cycle.compiled else None


def _limit_speed(
    model: RobotModel, q: FloatArray, q_new: FloatArray, dt: float, margin: float = 0.0
) -> FloatArray:
    """q_new (B, n) moved back toward q so that no joint beats its top speed, and kept
    ``margin`` rad inside the joint limits (a joint already outside that band, e.g. after a
    push, is only ever moved back in)."""
    dq = q_new - q
    ratio = np.max(np.abs(dq) / (model.max_speed * dt), axis=1, keepdims=True)
    target = model.clip(q + dq / np.maximum(ratio, 1.0))
    lo, hi = model.lower + margin, model.upper - margin
    inward_lo = np.minimum(lo, np.maximum(q, target))  # never pull a joint further below lo
    inward_hi = np.maximum(hi, np.minimum(q, target))
    return np.clip(target, inward_lo, inward_hi)


def run_policy(
    policy: Policy,
    scene: Scene,
    robot: Robot | RobotModel,
    rate_hz: float = 100.0,
    duration_s: float = 30.0,
    dry_run: bool = False,
    log_path: str | None = None,
    supervisor: Supervisor | SupervisorSettings | None = None,
    start: ArrayLike | None = None,
    on_cycle: Callable[[int, float], None] | None = None,
    settings: LoopSettings | None = None,
    **overrides: Any,
) -> RunResult:
    """Drive ``robot`` with the task-space ``policy`` (3D, e.g. :func:`avoid` of a learned one)
    at ``rate_hz`` (1-1000 Hz) for at most ``duration_s`` s, or until the payload is within the
    tolerance of the goal.

    ``dry_run`` connects to nothing: a :class:`DryRunRobot` of the robot's model, started at
    ``start`` (n,) rad (default: the robot's rest), integrates the commands. ``supervisor``
    (default :class:`SupervisorSettings`) decides when to stop; ``on_cycle(k, t)`` is called
    before each cycle's read (tests push the arm from it). ``settings``/``overrides``:
    :class:`LoopSettings`. The log (``log_path``, see :meth:`RunResult.save`) is written
    whatever the outcome. Returns a :class:`RunResult`; raises :class:`SettingsError` for a
    bad rate, duration or a policy that is not 3D.
    """
    s = build_settings(LoopSettings, settings, **overrides)
    if not RATE_RANGE[0] <= rate_hz <= RATE_RANGE[1] or not duration_s > 0:
        raise SettingsError(
            f"run_policy: rate_hz must be in [{RATE_RANGE[0]:g}, {RATE_RANGE[1]:g}] and "
            f"duration_s > 0, got {rate_hz} and {duration_s}"
        )
    model = robot if isinstance(robot, RobotModel) else robot.model
    if policy.dimension != 3 or scene.dimension != 3:
        raise SettingsError(
            f"run_policy drives a 3D payload: got a {policy.dimension}D policy and the "
            f"{scene.dimension}D scene {scene.name!r}"
        )
    if dry_run or isinstance(robot, RobotModel):
        robot = DryRunRobot(model, start)
        dry_run = True
    dt = 1.0 / rate_hz
    sup = (
        supervisor
        if isinstance(supervisor, Supervisor)
        else Supervisor(model, scene, dt, supervisor)
    )
    sup.dt = dt
    sup.reset()
    realtime = (not robot.simulated) if s.realtime is None else s.realtime
    ev = scene.evaluation
    tol = float(ev.tolerance if s.tolerance is None else s.tolerance)
    run = _Run(robot, Controller(policy, scene, model, dt, s), sup, dt, duration_s, realtime)
    tol = tol if s.stop_at_goal else -1.0
    run.goal = np.asarray(policy.goal, dtype=np.float64)
    with sup.signals():
        run.loop(tol, on_cycle)
    result = run.result(dry_run)
    if log_path is not None:
        result.save(log_path)
    return result


class _Run:
    """The bookkeeping of one run: clock, deadlines, the per-cycle log, the stop."""

    def __init__(
        self,
        robot: Robot,
        control: Controller,
        sup: Supervisor,
        dt: float,
        duration: float,
        realtime: bool,
    ) -> None:
        self.robot, self.control, self.sup, self.dt = robot, control, sup, dt
        self.realtime = realtime
        self.max_cycles = math.ceil(duration / dt) + 1
        n = robot.model.n_joints
        cap = self.max_cycles
        self.log: dict[str, FloatArray] = {
            "t": np.zeros(cap),
            "lateness": np.zeros(cap),
            "q": np.zeros((cap, n)),
            "dq": np.zeros((cap, n)),
            "q_cmd": np.zeros((cap, n)),
            "dq_cmd": np.zeros((cap, n)),
            "payload": np.zeros((cap, 3)),
            "value": np.zeros(cap),
            "clearance": np.full(cap, np.inf),
        }
        self.k = 0  # cycles recorded
        self.missed = 0
        self.stop: Stop | None = None
        self.status = "duration"
        self.goal = np.zeros(3)
        self.wall = 0.0
        self.contacts: list[Any] = []

    def loop(self, tol: float, on_cycle: Callable[[int, float], None] | None) -> None:
        robot, dt = self.robot, self.dt
        t_wall = time.perf_counter()
        t0 = time.perf_counter()
        deadline_index = 0
        sim_t = 0.0
        try:
            while deadline_index < self.max_cycles:  # k <= deadline_index: time-bound
                if self.realtime:
                    deadline = t0 + deadline_index * dt
                    _sleep_until(deadline)
                    now = time.perf_counter()
                    t, late = now - t0, now - deadline
                else:
                    t, late = sim_t, 0.0
                if on_cycle is not None:
                    on_cycle(self.k, t)
                if self._cycle(t, late, tol):
                    break
                robot.advance(dt)
                sim_t += dt
                deadline_index += 1
                if self.realtime:
                    behind = (time.perf_counter() - t0) / dt - deadline_index
                    if behind > 0:  # the work ran past the next deadline: skip to the one ahead
                        skipped = math.floor(behind) + 1
                        self.missed += skipped
                        deadline_index += skipped
        except Exception as exc:  # any failure stops the robot and is reported
            reason = (
                StopReason.BACKEND_ERROR
                if isinstance(exc, RobotBackendError)
                else StopReason.EXCEPTION
            )
            kind = "" if isinstance(exc, LyapunovPolicyError) else f"{type(exc).__name__}: "
            self._stopped(Stop(reason, f"{kind}{exc}", self.k))
        finally:
            _halt(robot)
            self.contacts.extend(robot.contacts())
            self.wall = time.perf_counter() - t_wall

    def _cycle(self, t: float, late: float, tol: float) -> bool:
        """One cycle at loop time t; True when the run is over."""
        robot, k = self.robot, self.k
        state = robot.read_state()
        err = robot.error()
        p, dq_cmd, value = self.control(state.q)
        reached = bool(np.linalg.norm(p - self.goal) <= tol)
        if err is not None:
            stop: Stop | None = Stop(StopReason.BACKEND_ERROR, f"the robot is in error: {err}", k)
        elif reached:
            stop = None
        else:
            stop = self.sup.check(k, state, dq_cmd, value, self.missed)
        if reached or stop is not None:
            dq_cmd = np.zeros_like(dq_cmd)
        log = self.log
        log["t"][k], log["lateness"][k] = t, late
        log["q"][k], log["dq"][k] = state.q, state.dq
        log["q_cmd"][k], log["dq_cmd"][k] = state.q + dq_cmd * self.dt, dq_cmd
        log["payload"][k], log["value"][k] = p, value
        log["clearance"][k] = self.sup.last_clearance
        self.k += 1
        if stop is not None:
            self._stopped(stop)
            return True
        if reached:
            self.status = "reached"
            return True
        robot.command_velocity(dq_cmd)
        self.contacts.extend(robot.contacts())
        return False

    def _stopped(self, stop: Stop) -> None:
        self.stop = stop
        self.status = "stopped"

    def result(self, dry_run: bool) -> RunResult:
        k = self.k
        log = {name: a[:k].copy() for name, a in self.log.items()}
        return RunResult(
            status=self.status,  # type: ignore[arg-type]
            stop=self.stop,
            rate_hz=1.0 / self.dt,
            **log,
            missed_deadlines=self.missed,
            dry_run=dry_run,
            realtime=self.realtime,
            wall_time=self.wall,
            contacts=self.contacts,
            goal=self.goal,
        )


def _halt(robot: Robot) -> None:
    """Zero velocity, then stop: each attempted even if the other fails."""
    try:
        robot.command_velocity(np.zeros(robot.model.n_joints))
    except Exception:  # stop() below is the one that must happen
        pass
    robot.stop()


def _sleep_until(deadline: float) -> None:
    """Sleep until perf_counter() >= deadline: coarse sleep, then a short spin."""
    while True:
        left = deadline - time.perf_counter()
        if left <= 0:
            return
        if left > 0.0015:
            time.sleep(left - 0.001)
        elif left > 0.0002:
            time.sleep(0)


__all__ = ["RATE_RANGE", "Controller", "LoopSettings", "run_policy"]
