"""Measuring one policy on one LASA shape (:func:`evaluate_lasa_policy`), and the speed law
every method is rolled out with (:func:`fit_speed_profile`, :class:`RetimedPolicy`).

The metrics are defined in ``docs/metrics.md``; :mod:`lyapunov_policy.experiments.lasa` runs
the whole benchmark.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.demos.dataset import Demonstrations, FloatArray
from lyapunov_policy.demos.lasa import _demo_numbers, load_lasa, shape_name
from lyapunov_policy.errors import DatasetError
from lyapunov_policy.numerics import unit_rows
from lyapunov_policy.policy import Policy, SpeedProfile
from lyapunov_policy.settings import Settings, build_settings

if TYPE_CHECKING:
    from lyapunov_policy.evaluation.rollout import Rollouts
    from lyapunov_policy.scene.scene import Scene


@dataclass(frozen=True)
class LasaSettings(Settings):
    """Evaluation settings of :func:`~lyapunov_policy.experiments.lasa.run_lasa` (keyword
    overrides; bad or unknown keys raise :class:`~lyapunov_policy.errors.SettingsError`)."""

    train_subsample: int = 10  # keep every n-th sample of the training demonstrations
    train_trim_speed: float = 0.1  # training demos: trim the pen-down phase (load_lasa); 0: off
    grid_size: int = 16  # spurious attractors: rollouts from an n × n grid of starts
    grid_pad: float = 0.1  # the grid spans the shape's bounding box grown by this × its extent
    box_pad: float = 0.5  # rollout limits: the box grown by this × its extent (leaving: reported)
    tolerance: float = 1.0  # mm: a rollout has converged within this distance of the origin
    standard_tolerance: float = 0.5  # mm: the same for the standard definitions (lasa_standard)
    test_time_factor: float = 2.0  # test rollouts run at most this × their demo's duration
    grid_dt_factor: float = 5.0  # grid rollouts step by this × the shape's mean sample step
    grid_time_factor: float = 5.0  # grid rollouts run at most this × the longest demonstration
    stall_window: float = 0.1  # final speed: net displacement over this last fraction of steps
    stall_speed: float = 0.05  # stalled: final speed <= this × the mean demonstrated speed
    stream_resolution: int = 30  # figure: streamline field sampled on this many points per axis

    def validate(self) -> None:
        self.require(
            self.train_subsample >= 1, f"train_subsample must be >= 1, got {self.train_subsample}"
        )
        self.require(
            0 <= self.train_trim_speed < 1,
            f"train_trim_speed must be in [0, 1): {self.train_trim_speed}",
        )
        self.require(self.grid_size >= 2, f"grid_size must be >= 2, got {self.grid_size}")
        self.require(
            0 <= self.grid_pad <= self.box_pad,
            "need 0 <= grid_pad <= box_pad (grid inside the box)",
        )
        self.require(self.tolerance > 0, f"tolerance must be > 0 mm, got {self.tolerance}")
        self.positive("standard_tolerance")
        self.positive("test_time_factor", "grid_dt_factor", "grid_time_factor")
        self.require(self.stream_resolution >= 2, "stream_resolution must be >= 2")
        self.require(0 < self.stall_window <= 1, "stall_window must be in (0, 1]")
        self.positive("stall_speed")


def lasa_settings(base: LasaSettings | None = None, **overrides: Any) -> LasaSettings:
    """``base`` (default :class:`LasaSettings`) with ``overrides``, checked."""
    return build_settings(LasaSettings, base, **overrides)


def fit_speed_profile(demos: Demonstrations, n_radii: int = 48) -> SpeedProfile:
    """The :class:`SpeedProfile` whose speed v0 · min(1, r / R), r = ‖x − x_g‖, best fits the
    demonstrated speeds ‖v‖ in least squares (no per-axis limit).

    R runs over ``n_radii`` geometric values from 0.2% to 50% of the demonstrations' largest
    extent; for each, v0 = Σ φ‖v‖ / Σ φ² with φ = min(1, r / R) is exact; the pair with the
    smallest squared error wins. Units: those of ``demos`` (mm/s, mm for LASA).
    """
    r = np.linalg.norm(demos.positions - demos.goal, axis=1)  # (M,)
    speed = np.linalg.norm(demos.velocities, axis=1)  # (M,)
    extent = float(np.max(demos.positions.max(axis=0) - demos.positions.min(axis=0)))
    if not (extent > 0 and speed.max() > 0):
        raise DatasetError("cannot fit a speed profile: the demonstrations do not move")
    radii = extent * np.geomspace(0.002, 0.5, n_radii)  # (R,)
    phi = np.minimum(1.0, r[None, :] / radii[:, None])  # (R, M)
    v0 = (phi @ speed) / np.maximum(np.sum(phi * phi, axis=1), 1e-300)  # (R,)
    sse = np.sum((v0[:, None] * phi - speed[None, :]) ** 2, axis=1)
    k = int(np.argmin(sse))
    return SpeedProfile(float(v0[k]), float(radii[k]), None)


class RetimedPolicy(Policy):
    """Another policy's directions with a different :class:`SpeedProfile`.

    π(x) = speed(x) · u(x), u = base(x) / ‖base(x)‖ (0 where the base velocity is 0); V is the
    base's. Used to roll out every method with the same speed law, so that time-aligned
    metrics (SEA) compare the learned directions, not each method's default speed. Not a
    registered kind: it is not saved.
    """

    def __init__(self, base: Policy, speed: SpeedProfile) -> None:
        self.base = base
        self.speed = speed
        self.goal = np.asarray(base.goal, dtype=np.float64)

    def batch_velocity(self, x: FloatArray) -> FloatArray:
        direction = unit_rows(self.base.batch_velocity(x))  # (B, d), 0 where the base is
        return self.speed.apply(direction, x, self.goal)

    def batch_value(self, x: FloatArray) -> FloatArray:
        return self.base.batch_value(x)


def _free_scene(lower: FloatArray, upper: FloatArray, cfg: LasaSettings, name: str) -> Scene:
    """An obstacle-free 2D scene over [lower, upper] mm with the goal at the origin."""
    from lyapunov_policy.scene.scene import parse_scene

    def vec(a: ArrayLike) -> str:
        return "[" + ", ".join(repr(float(v)) for v in np.ravel(a)) + "]"

    r = 1e-3  # mm: the robot is a point in LASA; the scene format wants a hull around it
    text = "\n".join(
        [
            f'name = "lasa-{name}"',
            "dimension = 2",
            "goal = [0.0, 0.0]",
            f"lower = {vec(lower)}",
            f"upper = {vec(upper)}",
            "velocity_limit = [1e5, 1e5]",  # mm/s: no limit in practice (LASA peaks ~ 1e3)
            "safety_distance = 0.0",
            "[robot]",
            f"vertices = [[{-r}, {-r}], [{r}, {-r}], [{r}, {r}], [{-r}, {r}]]",
            "[evaluation]",
            f"tolerance = {cfg.tolerance!r}",
            "",
        ]
    )
    return parse_scene(text, where=f"lasa:{name}")


def _mean(values: Iterable[float | None]) -> float:
    arr = np.array([np.nan if v is None else v for v in values], dtype=np.float64)
    arr = arr[np.isfinite(arr)]
    return float(arr.mean()) if arr.size else float("nan")


@dataclass
class LasaEvaluation:
    """One policy measured on one LASA shape (:func:`evaluate_lasa_policy`)."""

    metrics: dict[str, Any]  # the numbers (a row of lasa.json)
    drawing: dict[str, Any]  # the arrays the figure panel needs (plotting.lasa.draw_lasa_grid)


def evaluate_lasa_policy(
    policy: Policy,
    shape: str,
    test_demos: Sequence[int] = (5, 6, 7),
    settings: LasaSettings | None = None,
    **overrides: Any,
) -> LasaEvaluation:
    """Measure ``policy`` (2D, goal at the origin, mm) on one LASA shape, as
    :func:`~lyapunov_policy.experiments.lasa.run_lasa` does.

    The policy is rolled out as given (its own speed; ``run_lasa`` passes a
    :class:`RetimedPolicy`) in an obstacle-free scene over the shape's bounding box grown by
    ``box_pad``. Metrics (``docs/metrics.md#lasa-benchmark``): for each test demonstration
    (1-based numbers), the rollout from its first point at its own dt for at most
    ``test_time_factor`` × its duration, cut after the step that reaches ``tolerance``,
    against the demonstration: ``dtw``, ``swept_area``, ``frechet`` (mean over the test
    demonstrations, and each in ``per_demo``); ``velocity_rmse`` and ``unit_vector_mse`` of
    policy(x) against the recorded velocities at every test demonstration point; ``spurious``
    among rollouts from the ``grid_size``² :func:`~lyapunov_policy.evaluation.metrics.padded_grid`
    over all 7 demonstrations, split into ``spurious_stalled`` and ``spurious_slow``.
    A policy that is not 2D with its goal at the origin raises
    :class:`~lyapunov_policy.errors.DatasetError`; a bad setting
    :class:`~lyapunov_policy.errors.SettingsError`.
    """
    from lyapunov_policy.evaluation.metrics import padded_box, unit_vector_mse, velocity_rmse

    cfg = lasa_settings(settings, **overrides)
    name = shape_name(shape)
    test_numbers = _demo_numbers(test_demos)
    if policy.dimension != 2 or not np.allclose(policy.goal, 0.0):
        raise DatasetError(
            f"LASA needs a 2D policy with its goal at the origin, got goal {policy.goal.tolist()}"
        )
    everything = load_lasa(name)
    test_set = load_lasa(name, test_numbers)
    lower, upper = padded_box(everything.positions, cfg.box_pad)
    scene = _free_scene(lower, upper, cfg, name)

    per_demo, test_rollouts = _test_rollouts(policy, scene, test_set, test_numbers, cfg)
    predicted = policy(test_set.positions)  # (M, 2) mm/s
    grid_metrics, grid_run, spurious_ends = _grid_rollouts(policy, scene, everything, cfg)
    metrics: dict[str, Any] = {
        "dtw": _mean(d["dtw"] for d in per_demo),
        "swept_area": _mean(d["swept_area"] for d in per_demo),
        "frechet": _mean(d["frechet"] for d in per_demo),
        "velocity_rmse": velocity_rmse(predicted, test_set.velocities),
        "unit_vector_mse": unit_vector_mse(predicted, test_set.velocities),
        **grid_metrics,
        "per_demo": per_demo,
    }
    drawing = _drawing(policy, everything, test_numbers, test_rollouts, cfg)
    drawing["spurious_ends"] = grid_run.final_positions[spurious_ends]
    return LasaEvaluation(metrics, drawing)


def _test_rollouts(
    policy: Policy,
    scene: Scene,
    test_set: Demonstrations,
    test_numbers: tuple[int, ...],
    cfg: LasaSettings,
) -> tuple[list[dict[str, Any]], list[FloatArray]]:
    """Per test demonstration: the rollout from its first point at its own dt (cut after the
    step that reaches the tolerance: later steps only repeat it) and its errors against the
    demonstration. Returns (the ``per_demo`` rows, the rollouts (T_k, 2) mm)."""
    from lyapunov_policy.evaluation.metrics import compare_trajectories
    from lyapunov_policy.evaluation.rollout import rollout

    per_demo = []
    test_rollouts = []
    for k, (pos, _) in enumerate(test_set.trajectories()):
        dt_k = float(test_set.metadata["dt_per_demo"][k])
        steps = math.ceil(cfg.test_time_factor * (len(pos) - 1))
        run = rollout(policy, scene, pos[:1], dt=dt_k, steps=steps, tolerance=cfg.tolerance)
        assert run.positions is not None
        traj = run.positions[0]
        reached = int(run.reached_step[0])
        if reached >= 0:
            traj = traj[: reached + 1]
        errors = compare_trajectories(traj, pos)
        per_demo.append(
            {
                "demo": test_numbers[k],
                **errors.as_dict(),
                "reached": reached >= 0,
                "arrival_time": reached * dt_k if reached >= 0 else None,
                "demo_duration": (len(pos) - 1) * dt_k,
                "dt": dt_k,
                "left_box": bool(run.position_violation[0]),
            }
        )
        test_rollouts.append(traj)
    return per_demo, test_rollouts


def _grid_rollouts(
    policy: Policy, scene: Scene, everything: Demonstrations, cfg: LasaSettings
) -> tuple[dict[str, Any], Rollouts, Any]:
    """Spurious attractors among rollouts from the padded grid over all demonstrations, at
    ``grid_dt_factor`` × the mean sample step for at most ``grid_time_factor`` × the longest
    demonstration; a stalled one has a final speed (net displacement over the last
    ``stall_window`` of the steps / its duration) of at most ``stall_speed`` × the mean
    demonstrated speed. Returns (the grid metrics, the rollouts, the spurious indices)."""
    from lyapunov_policy.evaluation.metrics import padded_grid, spurious_attractors
    from lyapunov_policy.evaluation.rollout import rollout

    grid = padded_grid(everything.positions, cfg.grid_size, cfg.grid_pad)
    durations = [
        (n - 1) * dt
        for n, dt in zip(everything.lengths, everything.metadata["dt_per_demo"], strict=True)
    ]
    grid_dt = cfg.grid_dt_factor * everything.dt
    grid_steps = math.ceil(cfg.grid_time_factor * max(durations) / grid_dt)
    grid_run = rollout(
        policy, scene, grid, dt=grid_dt, steps=grid_steps, tolerance=cfg.tolerance, record=True
    )
    assert grid_run.positions is not None
    # A normalised direction field never slows down at a spurious minimum of V: the Euler
    # rollout chatters across it. The net displacement over the last window tells a stalled
    # run (≈ 0) from a slow one still on its way.
    window = max(1, min(grid_steps, math.ceil(cfg.stall_window * grid_steps)))
    moved = grid_run.positions[:, -1] - grid_run.positions[:, -1 - window]  # (B, 2) mm
    final_speed = moved / (window * grid_dt)  # (B, 2) mm/s, mean velocity over the window
    speeds = np.linalg.norm(everything.velocities, axis=1)
    stall_speed = cfg.stall_speed * float(np.mean(speeds[speeds > 0]))  # mm/s
    spurious = spurious_attractors(
        grid_run.final_positions, np.zeros(2), cfg.tolerance, final_speed, stall_speed
    )
    assert spurious.stalled is not None
    arrival = grid_run.reached_time
    metrics = {
        "spurious": spurious.count,
        "spurious_fraction": spurious.fraction,
        "spurious_stalled": spurious.stalled,
        "spurious_slow": spurious.count - spurious.stalled,
        "stall_speed": stall_speed,
        "stall_window_steps": window,
        "spurious_indices": spurious.indices.tolist(),
        "grid_starts": len(grid),
        "grid_max_final_distance": float(spurious.distances.max()),
        "grid_left_box": int(grid_run.position_violation.sum()),
        "grid_median_arrival_time": float(np.nanmedian(arrival))
        if np.isfinite(arrival).any()
        else None,
        "grid_dt": grid_dt,
        "grid_steps": grid_steps,
    }
    return metrics, grid_run, spurious.indices


def _drawing(
    policy: Policy,
    everything: Demonstrations,
    test_numbers: tuple[int, ...],
    test_rollouts: list[FloatArray],
    cfg: LasaSettings,
) -> dict[str, Any]:
    """What the figure panel needs (without ``spurious_ends``): the demonstrations, the test
    rollouts and the field on a ``stream_resolution``² grid over the padded box."""
    from lyapunov_policy.evaluation.metrics import padded_box

    n = cfg.stream_resolution
    glo, ghi = padded_box(everything.positions, cfg.grid_pad)
    xs, ys = np.linspace(glo[0], ghi[0], n), np.linspace(glo[1], ghi[1], n)
    mesh = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)  # (n·n, 2), x fastest
    return {
        "demos": [p for p, _ in everything.trajectories()],
        "test_numbers": test_numbers,
        "rollouts": test_rollouts,
        "grid_x": xs,
        "grid_y": ys,
        "field": policy(mesh).reshape(n, n, 2),
        "spurious_ends": None,
        "lower": glo,
        "upper": ghi,
    }


__all__ = [
    "LasaEvaluation",
    "LasaSettings",
    "RetimedPolicy",
    "evaluate_lasa_policy",
    "fit_speed_profile",
    "lasa_settings",
]
