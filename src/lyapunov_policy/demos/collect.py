"""Collecting demonstrations: one trajectory optimization per start, in parallel.

:func:`collect` solves :func:`~lyapunov_policy.demos.trajopt.plan_demonstration` from every valid
start of a scene's grid (or the given starts) and stacks the verified solutions into a
:class:`~lyapunov_policy.demos.dataset.Demonstrations` dataset. The starts are spread over the
back ends of :func:`~lyapunov_policy.parallel.run_parallel`:

* ``workers=1``: in this process;
* ``workers=N`` (default: the CPUs available): a process pool; each worker rebuilds the scene
  from its TOML text and builds the IPOPT solver once (pool initializer). Workers start with
  ``spawn``, so a script calling :func:`collect` needs the ``if __name__ == "__main__":`` guard;
* ``scheduler="tcp://host:port"`` (or a ``distributed.Client``): a Dask distributed cluster;
  each worker process builds the solver once and reuses it across tasks.

Every start that is not solved *and* verified is reported: on the terminal and in the dataset's
metadata (``failures``: start, status, reason), never silently dropped. One time step ``dt``
serves the whole dataset (the dataset format has one), chosen before any solve.
"""

from __future__ import annotations

import functools
import time
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy._version import __version__
from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.demos.planner import Planner, check_start
from lyapunov_policy.demos.problem import TrajOptResult, TrajOptSettings, trajopt_settings
from lyapunov_policy.demos.trajopt import get_planner
from lyapunov_policy.demos.verify import Verification
from lyapunov_policy.errors import CollectionError, SceneError, StartError, TrajOptError
from lyapunov_policy.log import get_logger
from lyapunov_policy.parallel import available_cpus, run_parallel
from lyapunov_policy.scene.scene import Scene, parse_scene
from lyapunov_policy.settings import settings_dict

FloatArray = NDArray[np.float64]
logger = get_logger(__name__)

#: Failures printed on the terminal (all of them are in the metadata).
MAX_PRINTED_FAILURES = 20


# --------------------------------------------------------------------------------------------
# Worker side: one planner per process, rebuilt from the scene TOML
# --------------------------------------------------------------------------------------------


def _worker_planner(source: str, where: str, settings: TrajOptSettings) -> Planner:
    """The planner of a worker process (the runner's ``init``), its IPOPT solver built."""
    planner = Planner(parse_scene(source, where), settings)
    planner.solver  # noqa: B018 - build IPOPT now, not inside the first task
    return planner


def _solve_one(planner: Planner, start: FloatArray, dt: float) -> TrajOptResult:
    """Plan from ``start``; an unexpected exception becomes a failed result, so that one bad
    solve never ends the whole collection."""
    try:
        return planner.plan(start, dt)
    except Exception as exc:  # recorded as a failure with its message
        empty = np.zeros((planner.N + 1, len(start)))
        return TrajOptResult(
            start=np.asarray(start, dtype=np.float64),
            positions=empty,
            velocities=empty,
            dt=dt,
            status=f"Error: {type(exc).__name__}: {exc}",
            solver_success=False,
            iterations=0,
            solve_time=0.0,
            total_time=0.0,
            verification=Verification(False, -np.inf, 0, "not solved"),
            formulation=planner.settings.formulation,
        )


def _tally(r: TrajOptResult) -> str:
    return "solved" if r.success else "failed"


# --------------------------------------------------------------------------------------------
# Driver
# --------------------------------------------------------------------------------------------


def select_starts(scene: Scene, starts: ArrayLike | None, limit: int | None) -> FloatArray:
    """(K, d) starts to solve: ``starts`` (validated) or the scene's valid grid starts, thinned
    to ``limit`` evenly spread ones (deterministic). Raises :class:`StartError` naming the first
    start outside the limits or closer than d_safe to an obstacle."""
    if starts is None:
        x = scene.valid_starts()
    else:
        x = np.asarray(starts, dtype=np.float64)
        if x.ndim == 1:
            x = x.reshape(1, -1)
        if x.ndim != 2 or x.shape[1] != scene.dimension:
            raise StartError(
                f"starts must have shape (K, {scene.dimension}) for scene {scene.name!r}, "
                f"got {np.shape(starts)}"
            )
        for k, xk in enumerate(x):
            try:
                check_start(scene, xk)
            except SceneError as exc:
                raise type(exc)(f"starts[{k}]: {exc}") from None
    if len(x) == 0:
        raise SceneError(f"scene {scene.name!r}: no start to solve")
    if limit is not None:
        if limit < 1:
            raise TrajOptError(f"limit must be >= 1, got {limit}")
        if limit < len(x):
            x = x[np.unique(np.round(np.linspace(0, len(x) - 1, limit)).astype(int))]
    return x


def solve_starts(
    scene: Scene,
    starts: FloatArray,
    dt: float,
    settings: TrajOptSettings,
    workers: int = 1,
    scheduler: Any = None,
    on_result: Callable[[TrajOptResult], None] | None = None,
    progress: bool = False,
    desc: str = "",
) -> list[TrajOptResult]:
    """Results for ``starts`` (K, d) in the same order, on the chosen back end (``progress``:
    a bar titled ``desc`` with solved/failed counts on stderr)."""
    parallel = scheduler is not None or workers > 1
    if parallel and not scene.source:
        raise CollectionError(
            f"scene {scene.name!r} has no TOML source text: parallel workers rebuild the "
            "scene from it (load the scene from a file, or use workers=1)"
        )
    return run_parallel(
        _worker_planner,
        (scene.source, scene.path or scene.name, settings),
        functools.partial(_solve_one, dt=dt),
        list(starts),  # (d,) rows
        workers=workers,
        scheduler=scheduler,
        state=None if parallel else get_planner(scene, settings),
        on_result=on_result,
        progress=progress,
        desc=desc,
        unit="start",
        tally=_tally,
    )


def collect(
    scene: Scene,
    starts: ArrayLike | None = None,
    workers: int | None = None,
    scheduler: Any = None,
    settings: TrajOptSettings | None = None,
    progress: bool = True,
    limit: int | None = None,
    **overrides: Any,
) -> Demonstrations:
    """Optimize one demonstration per start and return the verified ones as a dataset.

    ``starts`` (K, d): default ``scene.valid_starts()`` (grid inside the limits, ≥ d_safe from
    every obstacle); each given start is checked first (:class:`StartError` names the first bad
    one). ``limit`` keeps that many evenly spread starts. ``workers``: processes (default: the
    CPUs available; 1: this process). ``scheduler``: a Dask scheduler address
    (``"tcp://host:port"``) or a ``distributed.Client``; ``workers`` then only sets the chunking.
    ``settings`` / keyword ``overrides``: :class:`~lyapunov_policy.demos.trajopt.TrajOptSettings`.
    ``progress``: a tqdm bar with solved/failed counts on stderr.

    Returns :class:`Demonstrations` with positions/velocities (N+1 rows per trajectory, last
    velocity 0), one ``dt``, the scene TOML and metadata (settings, failures, counts, timing,
    library version). Failures are also printed on stderr. Raises :class:`CollectionError` when
    no start is solved and verified, :class:`TrajOptError` for bad ``workers`` or ``limit``.
    """
    t0 = time.perf_counter()
    s = trajopt_settings(settings, **overrides)
    x = select_starts(scene, starts, limit)
    n_workers = _worker_count(workers, scheduler, len(x))
    planner = get_planner(scene, s)  # the grid graph only; IPOPT is built where it is used
    duration = planner.duration_for(x)
    dt = duration / planner.N
    results = solve_starts(
        scene, x, dt, s, n_workers, scheduler, progress=progress, desc=f"collect {scene.name}"
    )
    wall = time.perf_counter() - t0
    kept = [r for r in results if r.success]
    failed = [r for r in results if not r.success]
    if failed:
        _print_failures(scene, failed, len(results))
    if not kept:
        top = ", ".join(f"{k} ×{v}" for k, v in Counter(r.status for r in results).most_common(3))
        raise CollectionError(
            f"collect {scene.name}: none of the {len(results)} starts was solved and verified "
            f"(statuses: {top})"
        )
    backend = "dask" if scheduler is not None else ("process" if n_workers > 1 else "serial")
    metadata = _metadata(scene, s, results, planner.N, duration, backend, n_workers)
    metadata["timing"] = {"wall_time": wall, **_timing(results)}
    return Demonstrations(
        np.vstack([r.positions for r in kept]),
        np.vstack([r.velocities for r in kept]),
        np.array([len(r.positions) for r in kept], dtype=np.int64),
        scene.goal,
        dt,
        scene.source,
        metadata,
        goal_tolerance=1e-6,
    )


def _worker_count(workers: int | None, scheduler: Any, n_starts: int) -> int:
    """Processes to use (default: the CPUs available, at most one per start without Dask)."""
    n_workers = available_cpus() if workers is None else int(workers)
    if n_workers < 1:
        raise TrajOptError(f"workers must be >= 1, got {workers}")
    return min(n_workers, n_starts) if scheduler is None else n_workers


# --------------------------------------------------------------------------------------------
# Reporting
# --------------------------------------------------------------------------------------------


def _metadata(
    scene: Scene,
    s: TrajOptSettings,
    results: Sequence[TrajOptResult],
    via_points: int,
    duration: float,
    backend: str,
    workers: int,
) -> dict[str, Any]:
    """The dataset's metadata (without ``timing``): settings, counts, statuses, failures."""
    kept = [r for r in results if r.success]
    failed = [r for r in results if not r.success]
    return {
        "generator": "lyapunov_policy.demos.collect",
        "library_version": __version__,
        "scene_name": scene.name,
        "scene_path": scene.path,
        "formulation": s.formulation,
        "objective": "sum of squared steps (same path as the path length, evenly spaced)",
        "solver": "ipopt (casadi), mumps",
        "settings": settings_dict(s),
        "via_points": via_points,
        "duration": duration,
        "dt": duration / via_points,  # as collect computes it
        "backend": backend,
        "workers": workers,
        "n_starts": len(results),
        "n_solved": len(kept),
        "n_failed": len(failed),
        "n_solver_failed": sum(not r.solver_success for r in results),
        "n_unverified": sum(r.solver_success and not r.verification.ok for r in results),
        "statuses": dict(Counter(r.status for r in results)),
        "failures": [
            {"start": r.start.tolist(), "status": r.status, "reason": r.reason} for r in failed
        ],
        "min_clearance": float(min(r.verification.min_distance for r in kept)) if kept else None,
    }


def _timing(results: Sequence[TrajOptResult]) -> dict[str, float]:
    """Solve and plan times (s) and iteration counts over the solved starts (medians, p90)."""
    solved = [r for r in results if r.solver_success]
    solve_times = np.array([r.solve_time for r in solved]) if solved else np.zeros(1)
    total_times = np.array([r.total_time for r in solved]) if solved else np.zeros(1)
    iters = np.array([r.iterations for r in solved]) if solved else np.zeros(1)
    return {
        "solve_time_median": float(np.median(solve_times)),
        "solve_time_p90": float(np.percentile(solve_times, 90)),
        "solve_time_total": float(solve_times.sum()),
        "plan_time_median": float(np.median(total_times)),
        "plan_time_p90": float(np.percentile(total_times, 90)),
        # s, summed over the workers' plans (load-independent)
        "cpu_time_total": float(sum(r.cpu_time for r in results)),
        "iterations_median": float(np.median(iters)),
        "iterations_p90": float(np.percentile(iters, 90)),
        "iterations_max": int(iters.max()),
    }


def _print_failures(scene: Scene, failed: Sequence[TrajOptResult], total: int) -> None:
    logger.warning(
        "collect %s: %d of %d starts failed (all listed in the dataset's metadata['failures']):",
        scene.name,
        len(failed),
        total,
    )
    for r in failed[:MAX_PRINTED_FAILURES]:
        logger.warning("  start %s: %s", np.round(r.start, 6).tolist(), r.reason)
    if len(failed) > MAX_PRINTED_FAILURES:
        logger.warning("  ... and %d more", len(failed) - MAX_PRINTED_FAILURES)


__all__ = [
    "CollectionError",
    "collect",
    "select_starts",
    "solve_starts",
]
