"""The LASA handwriting benchmark (the data: :mod:`lyapunov_policy.demos.lasa`).

The benchmark (:func:`run_lasa`, CLI ``lyapunov-policy lasa``) trains each method per shape
on some demonstrations and measures it on others with the metrics of
:mod:`lyapunov_policy.evaluation.metrics`. The training demonstrations lose their pen-down phase
(``trim_speed``, as the SEDS toolbox trims slow samples; the test demonstrations are used as
recorded). Time-aligned metrics depend on the speed along the path, so
every method's learned *directions* are rolled out with one speed law per shape fitted to the
training demonstrations' speeds (:func:`fit_speed_profile`, :class:`RetimedPolicy`);
:func:`evaluate_lasa_policy` measures any policy the same way.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.demos.dataset import Demonstrations, FloatArray
from lyapunov_policy.errors import DatasetError, LasaUnavailableError
from lyapunov_policy.policy import Policy, SpeedProfile
from lyapunov_policy.settings import build_settings, settings_dict

if TYPE_CHECKING:
    from lyapunov_policy.scene.scene import Scene

from lyapunov_policy.demos.lasa import (
    END_TOLERANCE,
    LASA_SHAPES,
    N_DEMOS,
    _dataset_module,
    _demo_numbers,
    load_lasa,
    parse_demo_range,
    shape_name,
)

# --------------------------------------------------------------------------------------------
# The benchmark: train per shape, roll out, measure
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LasaSettings:
    """Evaluation settings of :func:`run_lasa` (keyword overrides, unknown keys raise)."""

    train_subsample: int = 10  # keep every n-th sample of the training demonstrations
    train_trim_speed: float = 0.1  # training demos: trim the pen-down phase (load_lasa); 0: off
    grid_size: int = 16  # spurious attractors: rollouts from an n × n grid of starts
    grid_pad: float = 0.1  # the grid spans the shape's bounding box grown by this × its extent
    box_pad: float = 0.5  # rollout limits: the box grown by this × its extent (leaving: reported)
    tolerance: float = 1.0  # mm: a rollout has converged within this distance of the origin
    test_time_factor: float = 2.0  # test rollouts run at most this × their demo's duration
    grid_dt_factor: float = 5.0  # grid rollouts step by this × the shape's mean sample step
    grid_time_factor: float = 5.0  # grid rollouts run at most this × the longest demonstration
    stall_window: float = 0.1  # final speed: net displacement over this last fraction of steps
    stall_speed: float = 0.05  # stalled: final speed <= this × the mean demonstrated speed
    stream_resolution: int = 30  # figure: streamline field sampled on this many points per axis


def _lasa_settings(base: LasaSettings | None, overrides: dict[str, Any]) -> LasaSettings:
    """``base`` with ``overrides`` (unknown keys raise TypeError), checked."""
    s = build_settings(LasaSettings, base, **overrides)
    checks = [
        (s.train_subsample >= 1, f"train_subsample must be >= 1, got {s.train_subsample}"),
        (0 <= s.train_trim_speed < 1, f"train_trim_speed must be in [0, 1): {s.train_trim_speed}"),
        (s.grid_size >= 2, f"grid_size must be >= 2, got {s.grid_size}"),
        (0 <= s.grid_pad <= s.box_pad, "need 0 <= grid_pad <= box_pad (grid inside the box)"),
        (s.tolerance > 0, f"tolerance must be > 0 mm, got {s.tolerance}"),
        (s.test_time_factor > 0, "test_time_factor must be > 0"),
        (s.grid_dt_factor > 0, "grid_dt_factor must be > 0"),
        (s.grid_time_factor > 0, "grid_time_factor must be > 0"),
        (s.stream_resolution >= 2, "stream_resolution must be >= 2"),
        (0 < s.stall_window <= 1, "stall_window must be in (0, 1]"),
        (s.stall_speed > 0, "stall_speed must be > 0"),
    ]
    for ok, msg in checks:
        if not ok:
            raise DatasetError(f"LasaSettings: {msg}")
    return s


#: Per-method keyword settings of a full run (passed to
# :func:`~lyapunov_policy.learning.train.train`).
#: Lyapunov: the issue's target of <= 1 min per shape and one torch thread (on 2 shared cores two
#: are much slower); the guide condition (:func:`~lyapunov_policy.learning.lyapunov.fit_lyapunov`:
# 256
#: fresh random workspace points per mini-batch on which V must decrease along a field that
#: leads onto the nearest demonstration and along it to the goal) removes the local minima of
#: V away from the data that eq. 13 alone leaves (spurious attractors); ``goal_radius`` = the
#: benchmark's 1 mm tolerance exempts the last pairs, where recordings overshoot the origin by
#: a fraction of a millimetre and come back (BENCHMARKS.md, LASA). The older radial condition
#: (``workspace_points``) stays available through ``method_settings``.
DEFAULT_METHOD_SETTINGS: dict[str, dict[str, Any]] = {
    "lyapunov": {"time_budget": 55.0, "threads": 1, "guide_points": 256, "goal_radius": 1.0},
    "seds": {},
}
#: Quick mode (tests): two shapes, tiny networks and budgets, a coarse grid.
QUICK_SHAPES = ("Angle", "CShape")
QUICK_METHOD_SETTINGS: dict[str, dict[str, Any]] = {
    "lyapunov": {
        "epochs": 10,
        "hidden": (32, 32),
        "threads": 1,
        "guide_points": 32,
        "guide_hard": 8,
        "goal_radius": 1.0,
    },
    "seds": {"components": 2, "max_iterations": 10},
}
QUICK_SETTINGS: dict[str, Any] = {
    "train_subsample": 25,
    "grid_size": 6,
    "test_time_factor": 1.2,
    "grid_time_factor": 3.0,
    "stream_resolution": 16,
}
SPEED_VARIANT = (
    "fitted: every method's learned direction field is rolled out with one SpeedProfile per "
    "shape, speed(x) = v0 · min(1, ‖x‖ / R), with (v0, R) the least-squares fit of the "
    "training demonstrations' speeds as a function of the distance to the goal (R on a "
    "geometric grid of 48 values from 0.2% to 50% of the shape's extent, v0 in closed form)"
)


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
        v = self.base.batch_velocity(x)  # (B, d)
        n = np.linalg.norm(v, axis=1, keepdims=True)
        direction = np.divide(v, n, out=np.zeros_like(v), where=n > 0)
        return self.speed.apply(direction, x, self.goal)

    def batch_value(self, x: FloatArray) -> FloatArray:
        return self.base.batch_value(x)


@dataclass
class LasaRun:
    """What :func:`run_lasa` wrote: the content of ``lasa.json`` and the file paths."""

    results: dict[str, Any]
    json_path: Path
    markdown_path: Path
    figure_paths: list[Path] = field(default_factory=list)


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
            "velocity_limit = [1e9, 1e9]",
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
    """Measure ``policy`` (2D, goal at the origin, mm) on one LASA shape, as :func:`run_lasa` does.

    The policy is rolled out as given (its own speed; :func:`run_lasa` passes a
    :class:`RetimedPolicy`) in an obstacle-free scene over the shape's bounding box grown by
    ``box_pad``. Metrics (``docs/metrics.md``): for each test demonstration (1-based numbers),
    the rollout from its first point at its own dt for at most ``test_time_factor`` × its
    duration, cut after the step that reaches ``tolerance`` (later steps only repeat it),
    against the demonstration: ``dtw``, ``swept_area``, ``frechet`` (mean over the test
    demonstrations, and each in ``per_demo``); ``velocity_rmse`` and ``unit_vector_mse`` of
    policy(x) against the recorded velocities at every test demonstration point;
    ``spurious`` among rollouts from the ``grid_size``²
    :func:`~lyapunov_policy.evaluation.metrics.padded_grid`
    over all 7 demonstrations, at ``grid_dt_factor`` × the mean sample step for at most
    ``grid_time_factor`` × the longest demonstration; of those, ``spurious_stalled`` have a
    final speed (net displacement over the last ``stall_window`` of the steps / its duration)
    of at most ``stall_speed`` × the mean demonstrated speed (they sit at a spurious
    equilibrium), ``spurious_slow`` the rest (still moving when the time ran out).
    """
    from lyapunov_policy.evaluation.metrics import (
        compare_trajectories,
        padded_box,
        padded_grid,
        spurious_attractors,
        unit_vector_mse,
        velocity_rmse,
    )
    from lyapunov_policy.evaluation.rollout import rollout

    cfg = _lasa_settings(settings, overrides)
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

    predicted = policy(test_set.positions)  # (M, 2) mm/s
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
    metrics: dict[str, Any] = {
        "dtw": _mean(d["dtw"] for d in per_demo),
        "swept_area": _mean(d["swept_area"] for d in per_demo),
        "frechet": _mean(d["frechet"] for d in per_demo),
        "velocity_rmse": velocity_rmse(predicted, test_set.velocities),
        "unit_vector_mse": unit_vector_mse(predicted, test_set.velocities),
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
        "per_demo": per_demo,
    }

    n = cfg.stream_resolution
    glo, ghi = padded_box(everything.positions, cfg.grid_pad)
    xs, ys = np.linspace(glo[0], ghi[0], n), np.linspace(glo[1], ghi[1], n)
    mesh = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)  # (n·n, 2), x fastest
    drawing = {
        "demos": [p for p, _ in everything.trajectories()],
        "test_numbers": test_numbers,
        "rollouts": test_rollouts,
        "grid_x": xs,
        "grid_y": ys,
        "field": policy(mesh).reshape(n, n, 2),
        "spurious_ends": grid_run.final_positions[spurious.indices],
        "lower": glo,
        "upper": ghi,
    }
    return LasaEvaluation(metrics, drawing)


def _train_and_evaluate(
    name: str,
    method: str,
    train_numbers: tuple[int, ...],
    test_numbers: tuple[int, ...],
    cfg: LasaSettings,
    method_settings: dict[str, Any],
    seed: int,
) -> LasaEvaluation:
    """Train ``method`` on one shape, retime it with the fitted speed, evaluate it."""
    from threadpoolctl import threadpool_limits

    from lyapunov_policy.evaluation.metrics import padded_box
    from lyapunov_policy.learning.train import train

    train_set = load_lasa(
        name, train_numbers, subsample=cfg.train_subsample, trim_speed=cfg.train_trim_speed
    )
    settings = dict(method_settings)
    if (
        method == "lyapunov"
        and settings.get("workspace_points")
        and "workspace_box" not in settings
    ):
        # The workspace condition covers the spurious-attractor grid's box (all 7 demos).
        lo, hi = padded_box(load_lasa(name).positions, cfg.grid_pad)
        settings["workspace_box"] = (tuple(lo.tolist()), tuple(hi.tolist()))
    t0 = time.perf_counter()
    result = train(train_set, method=method, seed=seed, progress=False, **settings)
    train_time = time.perf_counter() - t0
    speed = fit_speed_profile(train_set)
    with threadpool_limits(limits=1):  # the rollouts: one BLAS thread (2 shared cores)
        ev = evaluate_lasa_policy(RetimedPolicy(result.policy, speed), name, test_numbers, cfg)
    ev.metrics.update(
        train_time=train_time,
        status=result.status,
        violations=dict(result.violations),
        training_points=int(train_set.positions.shape[0]),
        speed={"max_speed": speed.max_speed, "taper_radius": speed.taper_radius},
    )
    return ev


def _clean(obj: Any) -> Any:
    """JSON-safe copy: NaN/inf become null, NumPy scalars and arrays become Python values."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _machine() -> dict[str, Any]:
    import datetime
    import os
    import platform

    import torch

    from lyapunov_policy._version import __version__

    return {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "python": platform.python_version(),
        "lyapunov_policy": __version__,
    }


_SUMMARY_KEYS = ("dtw", "swept_area", "frechet", "velocity_rmse", "unit_vector_mse")


def _summary(rows: dict[str, dict[str, Any]], wall_time: float) -> dict[str, Any]:
    statuses: dict[str, int] = {}
    for r in rows.values():
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    out: dict[str, Any] = {k: _mean(r[k] for r in rows.values()) for k in _SUMMARY_KEYS}
    out.update(
        shapes=len(rows),
        spurious_total=int(sum(r["spurious"] for r in rows.values())),
        spurious_stalled_total=int(sum(r.get("spurious_stalled") or 0 for r in rows.values())),
        spurious_slow_total=int(sum(r.get("spurious_slow") or 0 for r in rows.values())),
        shapes_with_spurious=[s for s, r in rows.items() if r["spurious"] > 0],
        train_time_total=float(sum(r["train_time"] for r in rows.values())),
        train_time_mean=_mean(r["train_time"] for r in rows.values()),
        train_time_max=float(max(r["train_time"] for r in rows.values())),
        wall_time=wall_time,
        statuses=statuses,
    )
    return out


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, float):
        return f"{v:.{digits}g}" if abs(v) < 1e4 else f"{v:.0f}"
    return str(v)


def _markdown(results: dict[str, Any]) -> str:
    cfg = results["config"]
    lines = [
        "# LASA handwriting benchmark",
        "",
        f"{len(cfg['shapes'])} shape(s); trained on demonstrations {cfg['train_demos']} "
        f"(every {cfg['settings']['train_subsample']}th sample), tested on "
        f"{cfg['test_demos']} (all samples); seed {cfg['seed']}"
        + (", **quick mode** (tiny budgets: not a benchmark)" if cfg["quick"] else "")
        + ".",
        "",
        f"Machine: {results['machine']['platform']}, {results['machine']['cpu_count']} CPU(s), "
        f"torch threads {results['machine']['torch_threads']}; {results['machine']['date']}.",
        "",
        f"Speed for the rollouts: {cfg['speed']}.",
        "",
        "Metrics (exact definitions in docs/metrics.md): DTW (mm, mean distance along the "
        "optimal alignment), SEA (mm², swept error area), Fréchet (mm) between the rollout from "
        "each test demonstration's first point (at its own dt) and that demonstration, averaged "
        "over the test demonstrations; velocity RMSE (mm/s) and unit-vector MSE at every test "
        "demonstration point; spurious = grid rollouts ending farther than "
        f"{cfg['settings']['tolerance']} mm from the target, out of "
        f"{cfg['settings']['grid_size']}² starts (the headline count), split into stalled = "
        "those whose final speed (net displacement over the last "
        f"{cfg['settings']['stall_window']:g} of the steps divided by its duration) is at most "
        f"{cfg['settings']['stall_speed']:g} × the shape's mean demonstrated speed (they sit "
        "at a spurious equilibrium) and slow = the rest (still moving when the time ran out); "
        "training time (s) per shape.",
        "",
        "## Means over shapes",
        "",
        "| method | DTW | SEA | Fréchet | v RMSE | unit MSE | spurious (total) | stalled / "
        "slow | shapes with spurious | train time mean / max (s) | wall time (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for method, summ in results["summary"].items():
        lines.append(
            f"| {method} | {_fmt(summ['dtw'])} | {_fmt(summ['swept_area'])} | "
            f"{_fmt(summ['frechet'])} | {_fmt(summ['velocity_rmse'])} | "
            f"{_fmt(summ['unit_vector_mse'])} | {summ['spurious_total']} | "
            f"{summ['spurious_stalled_total']} / {summ['spurious_slow_total']} | "
            f"{len(summ['shapes_with_spurious'])} | {_fmt(summ['train_time_mean'])} / "
            f"{_fmt(summ['train_time_max'])} | {_fmt(summ['wall_time'])} |"
        )
    for method, rows in results["results"].items():
        lines += [
            "",
            f"## {method}",
            "",
            f"Settings: `{json.dumps(cfg['method_settings'][method])}`.",
            "",
            "| shape | DTW | SEA | Fréchet | v RMSE | unit MSE | spurious | stalled / slow | "
            "train (s) | status | v0 (mm/s) | R (mm) |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for shape, r in rows.items():
            lines.append(
                f"| {shape} | {_fmt(r['dtw'])} | {_fmt(r['swept_area'])} | {_fmt(r['frechet'])} "
                f"| {_fmt(r['velocity_rmse'])} | {_fmt(r['unit_vector_mse'])} | "
                f"{r['spurious']}/{r['grid_starts']} | {r.get('spurious_stalled')} / "
                f"{r.get('spurious_slow')} | {_fmt(r['train_time'])} | {r['status']} | "
                f"{_fmt(r['speed']['max_speed'])} | {_fmt(r['speed']['taper_radius'])} |"
            )
        summ = results["summary"][method]
        lines.append(
            f"| **mean** | {_fmt(summ['dtw'])} | {_fmt(summ['swept_area'])} | "
            f"{_fmt(summ['frechet'])} | {_fmt(summ['velocity_rmse'])} | "
            f"{_fmt(summ['unit_vector_mse'])} | {summ['spurious_total']} (total) | "
            f"{summ['spurious_stalled_total']} / {summ['spurious_slow_total']} | "
            f"{_fmt(summ['train_time_mean'])} | | | |"
        )
    lines.append("")
    return "\n".join(lines)


def _method_list(methods: Iterable[str]) -> tuple[str, ...]:
    from lyapunov_policy.learning.train import METHODS

    out = tuple(methods)
    if not out:
        raise DatasetError("no methods selected")
    for m in out:
        if m not in METHODS:
            raise DatasetError(f"unknown method {m!r} (choose from {', '.join(METHODS)})")
    if len(set(out)) != len(out):
        raise DatasetError(f"methods repeat: {list(out)}")
    return out


def run_lasa(
    outdir: str | os.PathLike[str],
    shapes: Sequence[str] | None = None,
    methods: Sequence[str] = ("lyapunov", "seds"),
    train_demos: Sequence[int] = (1, 2, 3, 4),
    test_demos: Sequence[int] = (5, 6, 7),
    quick: bool = False,
    seed: int = 0,
    progress: bool = True,
    method_settings: dict[str, dict[str, Any]] | None = None,
    settings: LasaSettings | None = None,
    **overrides: Any,
) -> LasaRun:
    """Train each method on each LASA shape and evaluate it; write the report to ``outdir``.

    Per shape and method: train on ``train_demos`` (1-based, subsampled by
    ``train_subsample``, the pen-down phase trimmed by ``train_trim_speed``), then roll the
    learned directions out with a speed profile fitted to the training demonstrations
    (:func:`fit_speed_profile`, the same for every method) and measure (``docs/metrics.md``):
    DTW, swept error area and Fréchet distance of the rollout from each test demonstration's
    first point at that demonstration's own dt (for at most ``test_time_factor`` × its
    duration) against the demonstration; velocity RMSE and unit-vector MSE at every test
    demonstration point; spurious attractors among rollouts from a ``grid_size``² grid over
    the shape's bounding box (all 7 demonstrations) grown by ``grid_pad``; the training time.

    Writes, each atomically: ``lasa.json`` (every number, rewritten after each shape so an
    interrupted run keeps what it finished, ``"complete": false`` until the end), ``lasa.md``
    (a table per method with the means) and ``lasa_<method>.png`` (one panel per shape:
    demonstrations grey, test rollouts coloured, the field's streamlines faint, spurious end
    points as red crosses).

    ``quick=True``: :data:`QUICK_SHAPES` (unless ``shapes`` is given), the tiny budgets of
    :data:`QUICK_METHOD_SETTINGS` and :data:`QUICK_SETTINGS`, for tests. ``method_settings``
    adds keyword settings per method on top of the defaults; ``overrides`` are
    :class:`LasaSettings` fields.
    """
    from lyapunov_policy.files import write_text
    from lyapunov_policy.plotting.lasa import draw_lasa_grid

    base = build_settings(LasaSettings, settings, **(QUICK_SETTINGS if quick else {}))
    cfg = _lasa_settings(base, overrides)
    names = [
        shape_name(s)
        for s in (shapes if shapes is not None else (QUICK_SHAPES if quick else LASA_SHAPES))
    ]
    if not names:
        raise DatasetError("no LASA shapes selected")
    if len(set(names)) != len(names):
        raise DatasetError(f"LASA shapes repeat: {names}")
    chosen = _method_list(methods)
    train_numbers, test_numbers = _demo_numbers(train_demos), _demo_numbers(test_demos)
    defaults = QUICK_METHOD_SETTINGS if quick else DEFAULT_METHOD_SETTINGS
    per_method = {m: {**defaults.get(m, {}), **(method_settings or {}).get(m, {})} for m in chosen}
    unknown = sorted(set(method_settings or {}) - set(chosen))
    if unknown:
        raise DatasetError(f"method_settings for methods not run: {', '.join(unknown)}")
    _dataset_module()  # fail early, before any training, when the data package is missing

    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    json_path, md_path = out / "lasa.json", out / "lasa.md"
    results: dict[str, Any] = {
        "complete": False,
        "config": {
            "shapes": names,
            "methods": list(chosen),
            "train_demos": list(train_numbers),
            "test_demos": list(test_numbers),
            "test_overlaps_training": bool(set(train_numbers) & set(test_numbers)),
            "quick": quick,
            "seed": seed,
            "settings": settings_dict(cfg),
            "method_settings": per_method,
            "speed": SPEED_VARIANT,
            "units": {"length": "mm", "velocity": "mm/s", "area": "mm^2", "time": "s"},
        },
        "machine": _machine(),
        "results": {m: {} for m in chosen},
        "summary": {},
    }
    drawings: dict[str, dict[str, Any]] = {m: {} for m in chosen}
    wall: dict[str, float] = dict.fromkeys(chosen, 0.0)

    from tqdm import tqdm

    jobs = [(s, m) for s in names for m in chosen]
    bar = tqdm(jobs, desc="lasa", unit="fit", disable=None if progress else True, file=sys.stderr)
    t_run = time.perf_counter()
    for shape, method in bar:
        bar.set_postfix_str(f"{shape} / {method}")
        t0 = time.perf_counter()
        ev = _train_and_evaluate(
            shape, method, train_numbers, test_numbers, cfg, per_method[method], seed
        )
        row, drawing = ev.metrics, ev.drawing
        row["wall_time"] = time.perf_counter() - t0
        wall[method] += row["wall_time"]
        results["results"][method][shape] = row
        drawings[method][shape] = drawing
        results["summary"] = {
            m: _summary(results["results"][m], wall[m]) for m in chosen if results["results"][m]
        }
        write_text(json_path, json.dumps(_clean(results), indent=1, allow_nan=False) + "\n")
    bar.close()
    results["complete"] = True
    results["wall_time"] = time.perf_counter() - t_run
    figures = []
    for method in chosen:
        path = out / f"lasa_{method}.png"
        draw_lasa_grid(drawings[method], results["results"][method], method, path)
        figures.append(path)
    write_text(json_path, json.dumps(_clean(results), indent=1, allow_nan=False) + "\n")
    write_text(md_path, _markdown(_clean(results)))
    return LasaRun(_clean(results), json_path, md_path, figures)


__all__ = [
    "DEFAULT_METHOD_SETTINGS",
    "END_TOLERANCE",
    "LASA_SHAPES",
    "N_DEMOS",
    "QUICK_SHAPES",
    "LasaEvaluation",
    "LasaRun",
    "LasaSettings",
    "LasaUnavailableError",
    "RetimedPolicy",
    "evaluate_lasa_policy",
    "fit_speed_profile",
    "load_lasa",
    "parse_demo_range",
    "run_lasa",
    "shape_name",
]
