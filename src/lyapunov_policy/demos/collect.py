"""Collecting demonstrations: one trajectory optimization per start, in parallel.

:func:`collect` solves :func:`~lyapunov_policy.demos.trajopt.plan_demonstration` from every valid
start
of a scene's grid (or the given starts) and stacks the verified solutions into a
:class:`~lyapunov_policy.demos.dataset.Demonstrations` dataset. Three back ends:

* ``workers=1``: in this process;
* ``workers=N`` (default: the CPUs available): a process pool; each worker rebuilds the scene
  from its TOML text and builds the IPOPT solver once (pool initializer). Workers start with
  ``spawn``, so a script calling :func:`collect` needs the ``if __name__ == "__main__":`` guard;
* ``scheduler="tcp://host:port"`` (or a ``distributed.Client``): a Dask distributed cluster;
  each worker process builds the solver once (module-level cache) and reuses it across tasks.

Every start that is not solved *and* verified is reported: on the terminal and in the dataset's
metadata (``failures``: start, status, reason), never silently dropped. One time step ``dt``
serves the whole dataset (the dataset format has one), chosen before any solve.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy._version import __version__
from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.demos.trajopt import (
    Planner,
    StartError,
    TrajOptError,
    TrajOptResult,
    TrajOptSettings,
    Verification,
    check_start,
    get_planner,
    trajopt_settings,
)
from lyapunov_policy.errors import CollectionError, SceneError
from lyapunov_policy.scene.scene import Scene, parse_scene
from lyapunov_policy.settings import settings_dict

FloatArray = NDArray[np.float64]

#: Failures printed on the terminal (all of them are in the metadata).
MAX_PRINTED_FAILURES = 20


# --------------------------------------------------------------------------------------------
# Worker side: one planner per process, rebuilt from the scene TOML
# --------------------------------------------------------------------------------------------

_WORKER_PLANNERS: dict[tuple[str, str, TrajOptSettings], Planner] = {}


def _worker_planner(source: str, where: str, settings: TrajOptSettings) -> Planner:
    key = (source, where, settings)
    planner = _WORKER_PLANNERS.get(key)
    if planner is None:
        planner = Planner(parse_scene(source, where), settings)
        planner.solver  # noqa: B018 - build IPOPT now, not inside the first task
        _WORKER_PLANNERS[key] = planner
    return planner


def _init_worker(source: str, where: str, settings: TrajOptSettings) -> None:
    import signal

    # Ctrl-C is the parent's to handle (it cancels the pool); workers would only print tracebacks.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _worker_planner(source, where, settings)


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


def _solve_chunk(
    source: str, where: str, settings: TrajOptSettings, dt: float, starts: FloatArray
) -> list[TrajOptResult]:
    """Task body for the process pool and Dask: starts (k, d) -> k results."""
    planner = _worker_planner(source, where, settings)
    return [_solve_one(planner, x, dt) for x in starts]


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


def _available_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        return os.cpu_count() or 1


def _chunks(x: FloatArray, workers: int) -> list[FloatArray]:
    """Small chunks (about 8 per worker, at most 16 starts) keep the pool busy to the end."""
    size = max(1, min(16, math.ceil(len(x) / (8 * max(1, workers)))))
    return [x[i : i + size] for i in range(0, len(x), size)]


def solve_starts(
    scene: Scene,
    starts: FloatArray,
    dt: float,
    settings: TrajOptSettings,
    workers: int = 1,
    scheduler: Any = None,
    on_result: Callable[[TrajOptResult], None] | None = None,
) -> list[TrajOptResult]:
    """Results for ``starts`` (K, d) in the same order, on the chosen back end."""
    results: list[TrajOptResult | None] = [None] * len(starts)

    def take(first: int, chunk_results: Iterable[TrajOptResult]) -> None:
        for k, r in enumerate(chunk_results):
            results[first + k] = r
            if on_result is not None:
                on_result(r)

    chunks = _chunks(starts, workers if scheduler is None else 2 * workers)
    firsts = np.cumsum([0] + [len(c) for c in chunks[:-1]]).tolist()
    if scheduler is None and workers <= 1:
        planner = get_planner(scene, settings)
        for i, x in enumerate(starts):
            take(i, [_solve_one(planner, x, dt)])
    else:
        if not scene.source:
            raise CollectionError(
                f"scene {scene.name!r} has no TOML source text: parallel workers rebuild the "
                "scene from it (load the scene from a file, or use workers=1)"
            )
        args = (scene.source, scene.path or scene.name, settings, dt)
        if scheduler is None:
            _run_pool(args, chunks, firsts, workers, take)
        else:
            _run_dask(args, chunks, firsts, scheduler, take)
    missing = [k for k, r in enumerate(results) if r is None]
    if missing:  # pragma: no cover - a back end lost a task
        raise CollectionError(f"{len(missing)} starts got no result (first: {starts[missing[0]]})")
    return [r for r in results if r is not None]


def _run_pool(
    args: tuple[str, str, TrajOptSettings, float],
    chunks: Sequence[FloatArray],
    firsts: Sequence[int],
    workers: int,
    take: Callable[[int, Iterable[TrajOptResult]], None],
) -> None:
    import multiprocessing

    # "spawn": workers start clean (no inherited threads or locks from the parent).
    ctx = multiprocessing.get_context("spawn")
    source, where, settings, dt = args
    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=ctx,
        initializer=_init_worker,
        initargs=(source, where, settings),
    )
    try:
        pending: dict[Future[list[TrajOptResult]], int] = {
            pool.submit(_solve_chunk, source, where, settings, dt, c): f
            for c, f in zip(chunks, firsts, strict=True)
        }
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                take(pending.pop(fut), fut.result())
    except BaseException:
        # Ctrl-C or a broken worker: drop queued work and do not wait for running chunks.
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _run_dask(
    args: tuple[str, str, TrajOptSettings, float],
    chunks: Sequence[FloatArray],
    firsts: Sequence[int],
    scheduler: Any,
    take: Callable[[int, Iterable[TrajOptResult]], None],
) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:  # pragma: no cover - dask is a dependency
        raise CollectionError(
            "scheduler=... needs Dask distributed: pip install 'dask[distributed]'"
        ) from None
    own = not isinstance(scheduler, Client)
    try:
        client = Client(scheduler) if own else scheduler
    except (OSError, TimeoutError, ValueError) as exc:
        raise CollectionError(
            f"cannot connect to the Dask scheduler {scheduler!r}: {exc}"
        ) from None
    futures: dict[Any, int] = {}
    try:
        for c, f in zip(chunks, firsts, strict=True):
            futures[client.submit(_solve_chunk, *args, c, pure=False)] = f
        for fut in as_completed(list(futures)):
            take(futures[fut], fut.result())
    except BaseException:
        client.cancel(list(futures))  # Ctrl-C: do not leave our tasks running on the cluster
        raise
    finally:
        if own:
            client.close()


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
    no start is solved and verified.
    """
    t0 = time.perf_counter()
    s = trajopt_settings(settings, **overrides)
    x = select_starts(scene, starts, limit)
    n_workers = _available_cpus() if workers is None else int(workers)
    if n_workers < 1:
        raise TrajOptError(f"workers must be >= 1, got {workers}")
    n_workers = min(n_workers, len(x)) if scheduler is None else n_workers
    planner = get_planner(scene, s)  # the grid graph only; IPOPT is built where it is used
    duration = planner.duration_for(x)
    dt = duration / planner.N
    backend = "dask" if scheduler is not None else ("process" if n_workers > 1 else "serial")

    from tqdm.auto import tqdm

    bar = tqdm(
        total=len(x), desc=f"collect {scene.name}", unit="start",
        disable=None if progress else True,
        file=sys.stderr, dynamic_ncols=True,
    )  # fmt: skip
    counts = {"solved": 0, "failed": 0}

    def on_result(r: TrajOptResult) -> None:
        counts["solved" if r.success else "failed"] += 1
        bar.update(1)
        bar.set_postfix(counts, refresh=False)

    try:
        results = solve_starts(scene, x, dt, s, n_workers, scheduler, on_result)
    finally:
        bar.close()
    wall = time.perf_counter() - t0

    kept = [r for r in results if r.success]
    failed = [r for r in results if not r.success]
    failures = [{"start": r.start.tolist(), "status": r.status, "reason": r.reason} for r in failed]
    if failed:
        _print_failures(scene, failed, len(results))
    solved = [r for r in results if r.solver_success]
    solve_times = np.array([r.solve_time for r in solved]) if solved else np.zeros(1)
    total_times = np.array([r.total_time for r in solved]) if solved else np.zeros(1)
    cpu_total = float(sum(r.cpu_time for r in results))
    iters = np.array([r.iterations for r in solved]) if solved else np.zeros(1)
    metadata: dict[str, Any] = {
        "generator": "lyapunov_policy.demos.collect",
        "library_version": __version__,
        "scene_name": scene.name,
        "scene_path": scene.path,
        "formulation": s.formulation,
        "objective": "sum of squared steps (same path as the path length, evenly spaced)",
        "solver": "ipopt (casadi), mumps",
        "settings": settings_dict(s),
        "via_points": planner.N,
        "duration": duration,
        "dt": dt,
        "backend": backend,
        "workers": n_workers,
        "n_starts": len(results),
        "n_solved": len(kept),
        "n_failed": len(failed),
        "n_solver_failed": sum(not r.solver_success for r in results),
        "n_unverified": sum(r.solver_success and not r.verification.ok for r in results),
        "statuses": dict(Counter(r.status for r in results)),
        "failures": failures,
        "min_clearance": float(min(r.verification.min_distance for r in kept)) if kept else None,
        "timing": {
            "wall_time": wall,
            "solve_time_median": float(np.median(solve_times)),
            "solve_time_p90": float(np.percentile(solve_times, 90)),
            "solve_time_total": float(solve_times.sum()),
            "plan_time_median": float(np.median(total_times)),
            "plan_time_p90": float(np.percentile(total_times, 90)),
            "cpu_time_total": cpu_total,  # s, summed over the workers' plans (load-independent)
            "iterations_median": float(np.median(iters)),
            "iterations_p90": float(np.percentile(iters, 90)),
            "iterations_max": int(iters.max()),
        },
    }
    if not kept:
        top = ", ".join(f"{k} ×{v}" for k, v in Counter(r.status for r in results).most_common(3))
        raise CollectionError(
            f"collect {scene.name}: none of the {len(results)} starts was solved and verified "
            f"(statuses: {top})"
        )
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


def _print_failures(scene: Scene, failed: Sequence[TrajOptResult], total: int) -> None:
    print(
        f"collect {scene.name}: {len(failed)} of {total} starts failed "
        "(all listed in the dataset's metadata['failures']):",
        file=sys.stderr,
    )
    for r in failed[:MAX_PRINTED_FAILURES]:
        print(f"  start {np.round(r.start, 6).tolist()}: {r.reason}", file=sys.stderr)
    if len(failed) > MAX_PRINTED_FAILURES:
        print(f"  ... and {len(failed) - MAX_PRINTED_FAILURES} more", file=sys.stderr)


__all__ = [
    "CollectionError",
    "collect",
    "select_starts",
    "solve_starts",
]
