"""The LASA handwriting benchmark (the data: :mod:`lyapunov_policy.demos.lasa`).

The benchmark (:func:`run_lasa`, CLI ``lyapunov-policy lasa``) trains each method per shape
on some demonstrations and measures it on others with the metrics of
:mod:`lyapunov_policy.evaluation.metrics`. The training demonstrations lose their pen-down phase
(``trim_speed``, as the SEDS toolbox trims slow samples; the test demonstrations are used as
recorded). Time-aligned metrics depend on the speed along the path, so
every method's learned *directions* are rolled out with one speed law per shape fitted to the
training demonstrations' speeds (:func:`fit_speed_profile`, :func:`rollout_policy`) unless the
model learned its own speed (``learned_speed``, the Lyapunov default here);
:func:`evaluate_lasa_policy` measures any policy the same way, and
:func:`~lyapunov_policy.experiments.lasa_standard.evaluate_lasa_standard` with the standard
definitions of the literature. Each shape's models are saved as ``<outdir>/<Shape>/<method>.lp``.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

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
from lyapunov_policy.errors import DatasetError, LasaUnavailableError
from lyapunov_policy.experiments.lasa_evaluate import (
    LasaEvaluation,
    LasaSettings,
    RetimedPolicy,
    _mean,
    evaluate_lasa_policy,
    fit_speed_profile,
    lasa_settings,
)
from lyapunov_policy.experiments.lasa_report import render_lasa_report
from lyapunov_policy.experiments.lasa_standard import PROTOCOLS, standard_summary
from lyapunov_policy.files import jsonable, write_text
from lyapunov_policy.policy import Policy
from lyapunov_policy.settings import build_settings, settings_dict

if TYPE_CHECKING:
    from lyapunov_policy.learning.train import Method

# --------------------------------------------------------------------------------------------
# The benchmark: train per shape, roll out, measure
# --------------------------------------------------------------------------------------------

#: Per-method keyword settings of a full run (passed to
#: :func:`~lyapunov_policy.learning.train.train`).
#: Lyapunov: the issue's target of <= 1 min of CPU per shape (``cpu_budget``: the CPU time of
#: the whole fit, so a loaded machine does not cut it short as a wall-time budget would) on one
#: torch thread; ``patience``/``tol``: keep improving the directions while the objective
#: (~0.02–0.05 here) still falls by 1e-4 within 150 epochs (the library's 1e-3 in 50 stops at
#: a third of the budget with the directions unfinished; BENCHMARKS.md, LASA); the learned
#: speed (docs/learning.md) follows the speed along each path; the guide condition
#: (:func:`~lyapunov_policy.learning.lyapunov.fit_lyapunov`: 256 fresh random workspace points
#: per mini-batch on which V must decrease along a field that leads onto the nearest
#: demonstration and along it to the goal) removes the local minima of V away from the data
#: that eq. 13 alone leaves (spurious attractors), at the library's weight (2.0: a quarter of
#: it fits the four shapes of issue #20 slightly better but left 142 of Line's 256 grid starts
#: at spurious attractors; BENCHMARKS.md, LASA); ``goal_radius`` = the benchmark's 1 mm
#: tolerance exempts the last pairs, where recordings overshoot the origin by a fraction of a
#: millimetre and come back; ``init_gain`` 3 starts φ's first layer 3× sharper (docs/learning.md:
#: the same architecture, finer detail early; on the four shapes of issue #20, all 7 demos, it
#: fit slightly better in less CPU time with 0 spurious attractors there and on Line, where 6
#: fit worse; BENCHMARKS.md, LASA). The older radial condition
#: (``workspace_points``) stays available through ``method_settings``.
DEFAULT_METHOD_SETTINGS: dict[str, dict[str, Any]] = {
    "lyapunov": {
        "cpu_budget": 55.0,
        "threads": 1,
        "patience": 150,
        "tol": 1e-4,
        "learned_speed": True,
        "guide_points": 256,
        "guide_weight": 2.0,
        "goal_radius": 1.0,
        "init_gain": 3.0,
    },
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
        "learned_speed": True,
        "learned_speed_steps": 20,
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
    "each model is rolled out (and saved) with the speed it is measured with: a Lyapunov model "
    "trained with learned_speed keeps its learned speed (speed(x) = v_max · min(1, ‖x‖ / R) · "
    "σ(x), σ ∈ [floor, 1] a small network fitted to the training demonstrations' speeds); "
    "every other model's learned direction field gets one SpeedProfile per shape, speed(x) = "
    "v0 · min(1, ‖x‖ / R), with (v0, R) the least-squares fit of the training demonstrations' "
    "speeds as a function of the distance to the goal (R on a geometric grid of 48 values from "
    "0.2% to 50% of the shape's extent, v0 in closed form)"
)


@dataclass
class LasaRun:
    """What :func:`run_lasa` wrote: the content of ``lasa.json`` and the file paths."""

    results: dict[str, Any]
    json_path: Path
    markdown_path: Path
    figure_paths: list[Path] = field(default_factory=list)


def _train_and_evaluate(
    name: str,
    method: Method,
    train_numbers: tuple[int, ...],
    test_numbers: tuple[int, ...],
    cfg: LasaSettings,
    method_settings: dict[str, Any],
    seed: int,
    model_dir: Path | None = None,
) -> LasaEvaluation:
    """Train ``method`` on one shape, give it the rollout speed, evaluate it (the library's
    definitions and the standard ones) and save the model as ``model_dir/<method>.lp``."""
    from threadpoolctl import threadpool_limits

    from lyapunov_policy.evaluation.metrics import padded_box
    from lyapunov_policy.experiments.lasa_standard import evaluate_lasa_standard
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
    t0, c0 = time.perf_counter(), time.process_time()
    result = train(train_set, method=method, seed=seed, progress=False, **settings)
    train_time, train_cpu = time.perf_counter() - t0, time.process_time() - c0
    policy = rollout_policy(result.policy, train_set)
    with threadpool_limits(limits=1):  # the rollouts: one BLAS thread (2 shared cores)
        ev = evaluate_lasa_policy(policy, name, test_numbers, cfg)
        standard = evaluate_lasa_standard(policy, name, test_numbers, cfg)
    model_path = None
    if model_dir is not None:
        model_dir.mkdir(parents=True, exist_ok=True)
        model_path = policy.save(model_dir / f"{method}.lp")
    ev.metrics.update(
        train_time=train_time,
        train_cpu_time=train_cpu,
        status=result.status,
        violations=dict(result.violations),
        training_points=int(train_set.positions.shape[0]),
        speed=_speed_record(policy.speed),  # type: ignore[attr-defined]
        standard=standard,
        model=None if model_path is None else str(model_path),
    )
    return ev


def rollout_policy(trained: Policy, train_set: Any) -> Policy:
    """The policy the benchmark rolls out and saves: ``trained`` itself when it carries a
    learned speed (:class:`~lyapunov_policy.policy.LearnedSpeed`), else a copy whose speed
    profile is the one law per shape fitted to the training demonstrations
    (:func:`fit_speed_profile`), in the data's units (mm, mm/s)."""
    import copy

    speed = getattr(trained, "speed", None)
    if speed is None:
        raise DatasetError(f"a {trained.kind} policy has no speed profile to set")
    if getattr(speed, "learned", None) is not None:
        return trained
    out = copy.copy(trained)
    out.speed = fit_speed_profile(train_set)  # type: ignore[attr-defined]
    return out


def _speed_record(speed: Any) -> dict[str, Any]:
    rec: dict[str, Any] = {"max_speed": speed.max_speed, "taper_radius": speed.taper_radius}
    learned = getattr(speed, "learned", None)
    rec["learned"] = learned is not None
    if learned is not None:
        rec["learned_hidden"] = list(learned.hidden)
        rec["learned_rmse"] = learned.train_rmse
    return rec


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
        train_cpu_time_mean=_mean(r.get("train_cpu_time") for r in rows.values()),
        train_cpu_time_max=float(max(r.get("train_cpu_time") or 0.0 for r in rows.values())),
        standard=standard_summary(rows),
        wall_time=wall_time,
        statuses=statuses,
    )
    return out


def _method_list(methods: Iterable[str]) -> tuple[Method, ...]:
    """``methods`` as a tuple, checked: known, not empty, no repeats (else ``DatasetError``)."""
    from lyapunov_policy.learning.train import METHODS

    out = tuple(methods)
    if not out:
        raise DatasetError("no methods selected")
    for m in out:
        if m not in METHODS:
            raise DatasetError(f"unknown method {m!r} (choose from {', '.join(METHODS)})")
    if len(set(out)) != len(out):
        raise DatasetError(f"methods repeat: {list(out)}")
    return cast("tuple[Method, ...]", out)  # every name was checked against METHODS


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
    from lyapunov_policy.plotting.lasa import draw_lasa_grid

    base = build_settings(LasaSettings, settings, **(QUICK_SETTINGS if quick else {}))
    cfg = lasa_settings(base, **overrides)
    names = _shape_list(shapes, quick)
    chosen = _method_list(methods)
    train_numbers, test_numbers = _demo_numbers(train_demos), _demo_numbers(test_demos)
    defaults = QUICK_METHOD_SETTINGS if quick else DEFAULT_METHOD_SETTINGS
    per_method: dict[str, dict[str, Any]] = {
        m: {**defaults.get(m, {}), **(method_settings or {}).get(m, {})} for m in chosen
    }
    unknown = sorted(set(method_settings or {}) - set(chosen))
    if unknown:
        raise DatasetError(f"method_settings for methods not run: {', '.join(unknown)}")
    _dataset_module()  # fail early, before any training, when the data package is missing

    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    json_path, md_path = out / "lasa.json", out / "lasa.md"
    results = _new_results(
        names, chosen, (train_numbers, test_numbers), quick, seed, cfg, per_method
    )
    t_run = time.perf_counter()
    drawings = _run_all(
        results, json_path, (train_numbers, test_numbers), cfg, per_method, seed, progress
    )
    results["complete"] = True
    results["wall_time"] = time.perf_counter() - t_run
    figures = []
    for method in chosen:
        path = out / f"lasa_{method}.png"
        draw_lasa_grid(drawings[method], results["results"][method], method, path)
        figures.append(path)
    _write_json(json_path, results)
    write_text(md_path, render_lasa_report(jsonable(results)))
    return LasaRun(jsonable(results), json_path, md_path, figures)


def _shape_list(shapes: Sequence[str] | None, quick: bool) -> list[str]:
    """The canonical names of ``shapes`` (default: all, or :data:`QUICK_SHAPES` when quick)."""
    names = [
        shape_name(s)
        for s in (shapes if shapes is not None else (QUICK_SHAPES if quick else LASA_SHAPES))
    ]
    if not names:
        raise DatasetError("no LASA shapes selected")
    if len(set(names)) != len(names):
        raise DatasetError(f"LASA shapes repeat: {names}")
    return names


def _new_results(
    names: list[str],
    chosen: tuple[str, ...],
    demos: tuple[tuple[int, ...], tuple[int, ...]],
    quick: bool,
    seed: int,
    cfg: LasaSettings,
    per_method: dict[str, dict[str, Any]],
) -> dict[str, Any]:
    """The content of ``lasa.json`` before the first shape: configuration and machine."""
    train_numbers, test_numbers = demos
    return {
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


def _run_all(
    results: dict[str, Any],
    json_path: Path,
    demos: tuple[tuple[int, ...], tuple[int, ...]],
    cfg: LasaSettings,
    per_method: dict[str, dict[str, Any]],
    seed: int,
    progress: bool,
) -> dict[str, dict[str, Any]]:
    """Train and evaluate every (shape, method) of ``results["config"]`` into ``results``,
    rewriting ``json_path`` after each; returns the figure data per method and shape."""
    from tqdm import tqdm

    names, chosen = results["config"]["shapes"], results["config"]["methods"]
    drawings: dict[str, dict[str, Any]] = {m: {} for m in chosen}
    wall: dict[str, float] = dict.fromkeys(chosen, 0.0)
    jobs = [(s, m) for s in names for m in chosen]
    bar = tqdm(jobs, desc="lasa", unit="fit", disable=None if progress else True, file=sys.stderr)
    for shape, method in bar:
        bar.set_postfix_str(f"{shape} / {method}")
        t0 = time.perf_counter()
        ev = _train_and_evaluate(
            shape, method, *demos, cfg, per_method[method], seed, json_path.parent / shape
        )
        row, drawing = ev.metrics, ev.drawing
        row["wall_time"] = time.perf_counter() - t0
        wall[method] += row["wall_time"]
        results["results"][method][shape] = row
        drawings[method][shape] = drawing
        results["summary"] = {
            m: _summary(results["results"][m], wall[m]) for m in chosen if results["results"][m]
        }
        _write_json(json_path, results)
    bar.close()
    return drawings


def _write_json(path: Path, results: dict[str, Any]) -> None:
    """``lasa.json``: strict JSON (NaN and inf as null), atomically."""
    write_text(path, json.dumps(jsonable(results), indent=1, allow_nan=False) + "\n")


__all__ = [
    "DEFAULT_METHOD_SETTINGS",
    "END_TOLERANCE",
    "LASA_SHAPES",
    "N_DEMOS",
    "PROTOCOLS",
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
    "rollout_policy",
    "run_lasa",
    "shape_name",
]
