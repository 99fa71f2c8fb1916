"""Batched rollouts: Euler integration of a policy from many starts at once.

:func:`rollout` integrates x_{k+1} = x_k + dt · π(x_k) for every start together, stops
integrating a run once it is within ``tolerance`` of the goal, and keeps the bookkeeping that
evaluation needs: the minimum signed distance to every obstacle over the run, when the goal was
reached, position- and velocity-limit violations, and (with ``record=True``) the positions,
velocities and Lyapunov values along the way. :class:`Rollouts` saves to ``.npz`` atomically.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.avoidance.modulation import (
    ModulatedPolicy,
    clearance_kernel,
)
from lyapunov_policy.avoidance.moving import MovingObstacles
from lyapunov_policy.errors import DatasetError, SceneMismatchError
from lyapunov_policy.files import atomic_path
from lyapunov_policy.policy import Policy
from lyapunov_policy.scene.scene import Scene

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Relative slack before a velocity counts as over the per-axis limit (rounding).
_VELOCITY_SLACK = 1e-9
_FORMAT = "lyapunov-policy-rollouts"


@dataclass(eq=False)
class Rollouts:
    """Results of :func:`rollout` for B starts, T steps of ``dt`` seconds.

    A run that reached the goal at step k stays at x_k afterwards (velocity 0). The full
    trajectories (``positions``, ``velocities``, ``values``) are ``None`` when the rollout was
    run with ``record=False``; every per-run summary is always there.
    """

    starts: FloatArray  # (B, d) m
    final_positions: FloatArray  # (B, d) m
    reached_step: NDArray[np.int64]  # (B,) first k with ‖x_k − x_g‖ <= tolerance; −1: never
    min_distance: FloatArray  # (B, n_obs) m, minimum signed distance to each obstacle
    max_value_increase: FloatArray  # (B,) max_k V(x_{k+1}) − V(x_k); > 0: V rose; −inf: no step
    final_speed: FloatArray  # (B,) m/s, ‖π(x)‖ at the last integrated position (0: reached)
    position_violation: BoolArray  # (B,) some x_k left [lower, upper]
    velocity_violation: BoolArray  # (B,) some |v_i| exceeded the scene's velocity limit
    diverged: BoolArray  # (B,) the policy returned a non-finite velocity; the run was stopped
    dt: float  # s
    steps: int  # T
    tolerance: float  # m
    goal: FloatArray  # (d,) m
    obstacle_names: tuple[str, ...] = ()
    positions: FloatArray | None = None  # (B, T+1, d) m
    velocities: FloatArray | None = None  # (B, T, d) m/s, v_k moves x_k to x_{k+1}
    values: FloatArray | None = None  # (B, T+1) V(x_k)
    info: dict[str, Any] = field(default_factory=dict)  # policy kind, scene, wall time (s)

    # -- summaries --------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.starts)

    @property
    def reached(self) -> BoolArray:
        """(B,) the run came within ``tolerance`` of the goal."""
        return self.reached_step >= 0

    @property
    def stuck(self) -> BoolArray:
        """(B,) the run had not reached the goal after ``steps`` steps (a saddle, a spurious
        attractor, a slow run, or a stopped diverged run; ``final_speed`` tells them apart)."""
        return ~self.reached

    @property
    def closest(self) -> FloatArray:
        """(B,) minimum signed distance to any obstacle over the run, m (inf: no obstacles)."""
        return np.min(self.min_distance, axis=1, initial=np.inf)

    def collided(self, tolerance: float = 0.0) -> BoolArray:
        """(B,) the robot came closer than −``tolerance`` to some obstacle (sd < −tol)."""
        return self.closest < -tolerance

    @property
    def reached_time(self) -> FloatArray:
        """(B,) time to reach the goal, s (NaN where it was not reached)."""
        return np.where(self.reached, self.reached_step * self.dt, np.nan)

    def summary(self) -> dict[str, int]:
        """Counts of runs: total, reached, collided (sd < 0), stuck, limit violations."""
        return {
            "runs": len(self),
            "reached": int(self.reached.sum()),
            "collided": int(self.collided().sum()),
            "stuck": int(self.stuck.sum()),
            "position_violations": int(self.position_violation.sum()),
            "velocity_violations": int(self.velocity_violation.sum()),
            "diverged": int(self.diverged.sum()),
        }

    # -- persistence --------------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write to ``path`` as ``.npz`` (uncompressed), atomically."""
        arrays: dict[str, Any] = {
            name: getattr(self, name) for name in _ARRAY_FIELDS if getattr(self, name) is not None
        }
        meta = {
            "format": _FORMAT,
            "dt": self.dt,
            "steps": self.steps,
            "tolerance": self.tolerance,
            "obstacle_names": list(self.obstacle_names),
            "info": self.info,
        }
        arrays["meta"] = np.array(json.dumps(meta))
        with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as f:
            np.savez(f, **arrays)
        return Path(path)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Rollouts:
        """Read a file written by :meth:`save`."""
        p = Path(path)
        if not p.is_file():
            raise DatasetError(f"{p}: no such rollouts file")
        try:
            with np.load(p, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
            meta = json.loads(str(arrays.pop("meta")))
        except (OSError, ValueError, KeyError) as exc:
            raise DatasetError(f"{p}: not a readable rollouts file ({exc})") from None
        if meta.get("format") != _FORMAT:
            raise DatasetError(f"{p}: not a rollouts file (format tag {meta.get('format')!r})")
        missing = [n for n in _REQUIRED_FIELDS if n not in arrays]
        if missing:
            raise DatasetError(f"{p}: rollouts file lacks {', '.join(missing)}")
        return cls(
            **{k: v for k, v in arrays.items() if k in _ARRAY_FIELDS},
            dt=float(meta["dt"]),
            steps=int(meta["steps"]),
            tolerance=float(meta["tolerance"]),
            obstacle_names=tuple(meta.get("obstacle_names", ())),
            info=dict(meta.get("info", {})),
        )


_REQUIRED_FIELDS = (
    "starts",
    "final_positions",
    "reached_step",
    "min_distance",
    "max_value_increase",
    "final_speed",
    "position_violation",
    "velocity_violation",
    "diverged",
    "goal",
)
_ARRAY_FIELDS = (*_REQUIRED_FIELDS, "positions", "velocities", "values")


def load_rollouts(path: str | os.PathLike[str]) -> Rollouts:
    """Read a rollouts ``.npz`` written by :meth:`Rollouts.save`."""
    return Rollouts.load(path)


def rollout(
    policy: Policy,
    scene: Scene,
    starts: ArrayLike,
    dt: float | None = None,
    steps: int | None = None,
    tolerance: float | None = None,
    record: bool = True,
    track_value: bool = True,
    start_time: float = 0.0,
) -> Rollouts:
    """Integrate ``policy`` from every start (B, d) with explicit Euler, all at once.

    ``dt`` (s), ``steps`` and ``tolerance`` (m) default to ``scene.evaluation``. A run stops
    once ‖x − x_g‖ <= tolerance (its later positions repeat the last one) or when the policy
    returns a non-finite velocity (``diverged``). Each step evaluates the policy and the
    obstacle distances only for the runs still moving; a :class:`ModulatedPolicy` on the same
    scene shares its distance query with the bookkeeping. With ``record=False`` only the
    per-run summaries are kept (memory O(B) instead of O(B·T)). With ``track_value=False`` V
    is not evaluated (``values`` is None, ``max_value_increase`` NaN): a policy whose V costs
    a second network pass then runs up to twice as fast. Bad arguments raise ``ValueError``.

    In a scene with moving obstacles (``scene.moving``) step k happens at time
    ``start_time + k·dt`` (s): every obstacle is at its pose then (for the modulation of a
    :class:`ModulatedPolicy` on the scene, which is put back as it was afterwards, and for the
    collision bookkeeping), so collisions are judged at every step against the obstacles'
    poses at that time (``docs/modulation.md#moving-obstacles``).
    """
    x, dt, steps, tol = _checked(policy, scene, starts, dt, steps, tolerance)
    if not np.isfinite(start_time):
        raise ValueError(f"rollout: start_time must be finite, got {start_time}")
    t0 = time.perf_counter()
    run = _Run(policy, scene, x, dt, steps, tol, record, track_value)
    clock = _Clock(policy, scene, float(start_time), dt)
    evaluate = _evaluator(policy, scene, track_value, clock)
    active = np.flatnonzero(run.reached_step < 0)
    k = 0
    try:
        for k in range(steps):
            if active.size == 0:
                break
            clock.set(k)
            active = run.step(k, active, evaluate)
        else:
            k = steps
        clock.set(k)
        run.finish(k, clock.distances)
    finally:
        clock.restore()
    out = run.result(starts, policy, scene, time.perf_counter() - t0)
    if scene.moving:
        out.info.update(moving=True, start_time=float(start_time))
    return out


def _checked(
    policy: Policy,
    scene: Scene,
    starts: ArrayLike,
    dt: float | None,
    steps: int | None,
    tolerance: float | None,
) -> tuple[FloatArray, float, int, float]:
    """The starts (B, d) as a fresh float64 array and dt, steps, tolerance with their defaults."""
    ev = scene.evaluation
    dt = float(ev.dt if dt is None else dt)
    steps = int(ev.steps if steps is None else steps)
    tol = float(ev.tolerance if tolerance is None else tolerance)
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"rollout: dt must be > 0, got {dt}")
    if steps < 1:
        raise ValueError(f"rollout: steps must be >= 1, got {steps}")
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"rollout: tolerance must be >= 0, got {tol}")
    if policy.dimension != scene.dimension:
        raise SceneMismatchError(
            f"rollout: the policy is {policy.dimension}D but scene {scene.name!r} is "
            f"{scene.dimension}D"
        )
    x = np.array(np.atleast_2d(np.asarray(starts, dtype=np.float64)))  # (B, d), updated
    if x.ndim != 2 or x.shape[1] != scene.dimension:
        raise ValueError(f"rollout: starts must have shape (B, {scene.dimension}), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("rollout: starts contain NaN or infinite values")
    return x, dt, steps, tol


Evaluator = Callable[[FloatArray], tuple[FloatArray, FloatArray, FloatArray]]


class _Run:
    """The state of one :func:`rollout`: positions and the per-run bookkeeping, updated in
    place by :meth:`step` for the runs still moving (``active``, indices into B)."""

    def __init__(
        self,
        policy: Policy,
        scene: Scene,
        x: FloatArray,
        dt: float,
        steps: int,
        tol: float,
        record: bool,
        track_value: bool,
    ) -> None:
        b, d = x.shape
        self.policy, self.x, self.dt, self.steps, self.tol = policy, x, dt, steps, tol
        self.track_value = track_value
        self.goal = np.asarray(policy.goal, dtype=np.float64)
        self.distances = clearance_kernel(scene)
        self.n_obs = len(scene.obstacles)
        self.vlim = np.asarray(scene.velocity_limit) * (1.0 + _VELOCITY_SLACK)
        self.lower, self.upper = scene.lower - 1e-9, scene.upper + 1e-9
        self.min_sd = np.full((b, self.n_obs), np.inf)
        self.reached_step = np.full(b, -1, dtype=np.int64)
        self.reached_step[np.linalg.norm(x - self.goal, axis=1) <= tol] = 0
        self.pos_viol = ~np.all((x >= self.lower) & (x <= self.upper), axis=1)
        self.vel_viol = np.zeros(b, dtype=bool)
        self.diverged = np.zeros(b, dtype=bool)
        self.final_speed = np.zeros(b)
        self.value = np.full(b, np.nan)  # (B,) V at the last evaluated position of each run
        self.last_eval = np.full(b, -1, dtype=np.int64)  # (B,) the step k of that position
        self.max_rise = np.full(b, -np.inf)
        self.traj: FloatArray | None = None  # (T+1, B, d), time first while integrating
        self.vel: FloatArray | None = None  # (T, B, d)
        self.vals: FloatArray | None = None  # (T+1, B)
        if record:
            self.traj = np.empty((steps + 1, b, d))
            self.vel = np.zeros((steps, b, d))
            self.vals = np.empty((steps + 1, b)) if track_value else None
            self.traj[0] = x

    def step(self, k: int, active: NDArray[np.int64], evaluate: Evaluator) -> NDArray[np.int64]:
        """One Euler step x_k -> x_{k+1} of the ``active`` runs; returns those still moving."""
        xa = self.x[active]
        va, value_a, sd = evaluate(xa)  # at x_k: velocity, V, distances, in one pass
        if self.n_obs:
            self.min_sd[active] = np.minimum(self.min_sd[active], sd)
        # NaN on the first step: fmax keeps the other operand
        self.max_rise[active] = np.fmax(self.max_rise[active], value_a - self.value[active])
        self.value[active] = value_a
        self.last_eval[active] = k
        if self.vals is not None:
            self.vals[k, active] = value_a
        bad = ~np.all(np.isfinite(va), axis=1)
        if bad.any():
            self.diverged[active[bad]] = True
            va = np.where(bad[:, None], 0.0, va)
        self.final_speed[active] = np.linalg.norm(va, axis=1)
        self.vel_viol[active] |= np.any(np.abs(va) > self.vlim, axis=1)
        xa = xa + self.dt * va
        self.x[active] = xa
        self.pos_viol[active] |= ~np.all((xa >= self.lower) & (xa <= self.upper), axis=1)
        hit = np.linalg.norm(xa - self.goal, axis=1) <= self.tol
        self.reached_step[active[hit]] = k + 1
        self.final_speed[active[hit]] = 0.0
        if self.traj is not None and self.vel is not None:
            self.traj[k + 1] = self.x
            self.vel[k, active] = va
        return active[~(hit | bad)]

    def finish(self, k: int, distances: Callable[[FloatArray], Any] | None = None) -> None:
        """After the last step ``k``: fill the trajectories and add the final positions."""
        x = self.x
        if self.traj is not None and k < self.steps:
            self.traj[k + 1 :] = x  # every run has stopped: the rest repeats the final positions
        # The final position of every run has not been evaluated yet (one batched call for all).
        if self.track_value:
            final_value = np.asarray(self.policy.batch_value(x), dtype=np.float64)
            rise = np.where(self.last_eval >= 0, final_value - self.value, -np.inf)
            self.max_rise = np.fmax(self.max_rise, rise)
        else:
            self.max_rise[:] = np.nan
        if self.vals is not None:
            later = np.arange(self.steps + 1)[:, None] > self.last_eval[None, :]  # (T+1, B)
            self.vals[later] = np.broadcast_to(final_value, self.vals.shape)[later]
        if self.n_obs:
            query = self.distances if distances is None else distances
            self.min_sd = np.minimum(self.min_sd, query(x)[0])

    def result(self, starts: ArrayLike, policy: Policy, scene: Scene, wall_time: float) -> Rollouts:
        """The :class:`Rollouts` (trajectories batch first)."""
        b, d = self.x.shape
        traj, vel, vals = self.traj, self.vel, self.vals
        return Rollouts(
            starts=np.asarray(starts, dtype=np.float64).reshape(b, d).copy(),
            final_positions=self.x,
            reached_step=self.reached_step,
            min_distance=self.min_sd,
            max_value_increase=self.max_rise,
            final_speed=self.final_speed,
            position_violation=self.pos_viol,
            velocity_violation=self.vel_viol,
            diverged=self.diverged,
            dt=self.dt,
            steps=self.steps,
            tolerance=self.tol,
            goal=self.goal.copy(),
            obstacle_names=tuple(o.name for o in scene.obstacles),
            positions=None if traj is None else np.ascontiguousarray(traj.transpose(1, 0, 2)),
            velocities=None if vel is None else np.ascontiguousarray(vel.transpose(1, 0, 2)),
            values=None if vals is None else np.ascontiguousarray(vals.T),
            info={"policy": policy.kind, "scene": scene.name, "wall_time": wall_time},
        )


class _Clock:
    """Time in a rollout of a scene with moving obstacles: :meth:`set` puts the obstacles
    (of a :class:`ModulatedPolicy` on the scene, and of the bookkeeping's own kernel) at
    their poses of step k; :meth:`restore` gives the policy back its state from before. In a
    static scene everything here does nothing."""

    def __init__(self, policy: Policy, scene: Scene, start_time: float, dt: float) -> None:
        self.scene, self.start_time, self.dt = scene, start_time, dt
        self.moving = scene.moving
        self.policy = (
            policy
            if self.moving and isinstance(policy, ModulatedPolicy) and _same_scene(policy, scene)
            else None
        )
        self.saved = None if self.policy is None else self.policy.obstacle_states
        self.tracker: MovingObstacles | None = None
        if self.moving and self.policy is None:
            self.tracker = MovingObstacles(scene, scene.pivots)
        self.distances: Callable[[FloatArray], Any] | None = None

    def set(self, k: int) -> None:
        if not self.moving:
            return
        states = self.scene.obstacle_states(self.start_time + k * self.dt)
        if self.policy is not None:
            self.policy.set_states(states)
            self.distances = self.policy.distances
        else:
            assert self.tracker is not None
            self.tracker.apply(states)
            self.distances = self.tracker.kernel

    def restore(self) -> None:
        if self.policy is not None and self.saved is not None:
            self.policy.set_states(self.saved)


def _same_scene(policy: ModulatedPolicy, scene: Scene) -> bool:
    """The policy is modulated around the same geometry (the same object or TOML text)."""
    return policy.scene is scene or (bool(scene.source) and policy.scene.source == scene.source)


def _evaluator(
    policy: Policy, scene: Scene, track_value: bool, clock: _Clock | None = None
) -> Evaluator:
    """x (B, d) -> (velocities (B, d), V (B,) or NaN, signed distances (B, n_obs)) for a step.

    A :class:`ModulatedPolicy` on the same scene (the same object or the same TOML text)
    already computes the distances; a policy with ``batch_velocity_and_value`` gives both in one
    pass (see :meth:`~lyapunov_policy.policy.Policy.batch_velocity_and_value`).
    """
    shared = isinstance(policy, ModulatedPolicy) and _same_scene(policy, scene)
    # the same geometry: the policy's own distance query serves the bookkeeping
    static_distances = clearance_kernel(scene)

    def evaluate(x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        if shared:
            assert isinstance(policy, ModulatedPolicy)
            if track_value:
                return policy.velocity_value_and_distances(x)
            v, sd = policy.velocity_and_distances(x)
            return v, np.full(len(x), np.nan), sd
        if track_value:
            v, value = policy.batch_velocity_and_value(x)
        else:
            v, value = policy.batch_velocity(x), np.full(len(x), np.nan)
        moving = clock is not None and clock.distances is not None
        query = clock.distances if moving else static_distances  # type: ignore[union-attr]
        assert query is not None
        return v, value, query(x)[0]

    return evaluate


__all__ = ["Rollouts", "load_rollouts", "rollout"]
