"""One parallel runner for any planner: per-worker state, chunks, a process pool or Dask.

:func:`run_parallel` maps ``solve(state, item)`` over ``items`` and returns the results in input
order. ``state`` is what ``init(*init_args)`` builds (a planner rebuilt from a scene's TOML,
say): once per worker process, not once per item. Three back ends:

* ``workers <= 1`` (and no scheduler): in this process, on the given ``state`` (default
  ``init(*init_args)``);
* ``workers = N``: a ``spawn`` process pool (workers start clean: no inherited threads or locks),
  ``init`` as its initializer; a script using it needs the ``if __name__ == "__main__":`` guard;
* ``scheduler="tcp://host:port"`` or a ``distributed.Client``: a Dask cluster; each worker
  process builds the state on its first task and keeps it (a module-level cache).

``init``, ``solve``, ``init_args`` and the items must be picklable for the parallel back ends
(module-level functions, or :func:`functools.partial` of them). Workers ignore SIGINT: Ctrl-C is
the parent's, which cancels the queued work, does not wait for running chunks and re-raises;
an exception raised by ``solve`` does the same. Pool workers die with their parent: a watchdog
thread in each exits the worker within :data:`WATCHDOG_PERIOD` s of the parent's death (a
``kill -9`` of the parent would otherwise orphan them, each holding its planner, for good).
"""

from __future__ import annotations

import math
import os
import pickle
import sys
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, TypeVar

from lyapunov_policy.errors import CollectionError

S = TypeVar("S")  # per-worker state (a planner)
T = TypeVar("T")  # an item (a start)
R = TypeVar("R")  # a result

#: Most items per chunk by default: small chunks keep every worker busy to the end.
MAX_CHUNK = 16
#: s between a pool worker's checks that its parent still runs.
WATCHDOG_PERIOD = 0.5


def available_cpus() -> int:
    """CPUs this process may run on (its affinity mask on Linux)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        return os.cpu_count() or 1


def default_chunk_size(n_items: int, workers: int, max_size: int = MAX_CHUNK) -> int:
    """Items per chunk: about 8 chunks per worker, at most ``max_size`` items, at least 1."""
    return max(1, min(max_size, math.ceil(n_items / (8 * max(1, workers)))))


def run_parallel(
    init: Callable[..., S],
    init_args: tuple[Any, ...],
    solve: Callable[[S, T], R],
    items: Sequence[T],
    *,
    workers: int = 1,
    chunk_size: int | None = None,
    scheduler: Any = None,
    state: S | None = None,
    on_result: Callable[[R], None] | None = None,
    progress: bool = False,
    desc: str = "",
    unit: str = "item",
    tally: Callable[[R], str] | None = None,
) -> list[R]:
    """``[solve(state, x) for x in items]`` on the chosen back end (see the module docstring).

    ``chunk_size``: items per task (default :func:`default_chunk_size` for ``workers``, or
    ``2 * workers`` with a scheduler, where ``workers`` only sets the chunking). ``state``: the
    in-process state for ``workers <= 1`` (default ``init(*init_args)``). ``on_result`` is called
    in this process for each result as it arrives (completion order). ``progress``: a tqdm bar on
    stderr titled ``desc``; ``tally(result)`` names the counter a result adds to (shown on the
    bar). Raises :class:`CollectionError` when Dask is missing or the scheduler unreachable;
    re-raises whatever ``solve`` raises.
    """
    n = len(items)
    results: list[Any] = [None] * n
    done = [False] * n
    bar = _progress_bar(n, progress, desc, unit)
    counts: dict[str, int] = {}

    def take(first: int, chunk_results: Sequence[R]) -> None:
        for k, r in enumerate(chunk_results):
            results[first + k] = r
            done[first + k] = True
            if tally is not None:
                name = tally(r)
                counts[name] = counts.get(name, 0) + 1
                bar.set_postfix(counts, refresh=False)
            bar.update(1)
            if on_result is not None:
                on_result(r)

    try:
        if scheduler is None and workers <= 1:
            local = state if state is not None else init(*init_args)
            for i, x in enumerate(items):
                take(i, [solve(local, x)])
        else:
            size = chunk_size or default_chunk_size(
                n, workers if scheduler is None else 2 * workers
            )
            firsts = list(range(0, n, size))
            chunks = [items[f : f + size] for f in firsts]
            if scheduler is None:
                _run_pool(init, init_args, solve, chunks, firsts, workers, take)
            else:
                _run_dask(init, init_args, solve, chunks, firsts, scheduler, take)
    finally:
        bar.close()
    if not all(done):  # pragma: no cover - a back end lost a task
        raise CollectionError(f"{done.count(False)} of {n} items got no result")
    return results


def _progress_bar(total: int, progress: bool, desc: str, unit: str) -> Any:
    from tqdm.auto import tqdm

    return tqdm(
        total=total, desc=desc, unit=unit, disable=None if progress else True,
        file=sys.stderr, dynamic_ncols=True,
    )  # fmt: skip


# --------------------------------------------------------------------------------------------
# Worker side
# --------------------------------------------------------------------------------------------

_POOL_STATE: list[Any] = []  # the state of this pool worker (set by its initializer)
_DASK_STATES: dict[bytes, Any] = {}  # Dask worker: state per pickled (init, init_args)
_DASK_LOCK = threading.Lock()  # Dask runs tasks in threads: build each state once


def _pool_init(init: Callable[..., Any], init_args: tuple[Any, ...]) -> None:
    import signal

    # Ctrl-C is the parent's to handle (it cancels the pool); workers would only print tracebacks.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _start_watchdog(os.getppid())
    _POOL_STATE[:] = [init(*init_args)]


def _start_watchdog(parent: int) -> None:
    """Exit this worker as soon as ``parent`` is gone (it is then re-parented: getppid changes)."""
    import time

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(WATCHDOG_PERIOD)
        os._exit(1)  # no cleanup to do: the state is this worker's alone

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def _pool_chunk(solve: Callable[[Any, Any], Any], chunk: Sequence[Any]) -> list[Any]:
    state = _POOL_STATE[0]
    return [solve(state, x) for x in chunk]


def _dask_chunk(
    init: Callable[..., Any],
    init_args: tuple[Any, ...],
    solve: Callable[[Any, Any], Any],
    chunk: Sequence[Any],
) -> list[Any]:
    # Keyed by the pickled arguments: they need not be hashable (and an unpickled copy of an
    # object hashed by identity would never hit).
    key = pickle.dumps((init, init_args))
    with _DASK_LOCK:
        if key not in _DASK_STATES:
            _DASK_STATES[key] = init(*init_args)
        state = _DASK_STATES[key]
    return [solve(state, x) for x in chunk]


# --------------------------------------------------------------------------------------------
# Back ends
# --------------------------------------------------------------------------------------------

Take = Callable[[int, Sequence[Any]], None]


def _run_pool(
    init: Callable[..., Any],
    init_args: tuple[Any, ...],
    solve: Callable[[Any, Any], Any],
    chunks: Sequence[Sequence[Any]],
    firsts: Sequence[int],
    workers: int,
    take: Take,
) -> None:
    import multiprocessing

    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_pool_init,
        initargs=(init, init_args),
    )
    pending: dict[Future[list[Any]], int] = {}
    try:
        for c, f in zip(chunks, firsts, strict=True):
            pending[pool.submit(_pool_chunk, solve, c)] = f
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                take(pending.pop(fut), fut.result())
    except BaseException:
        # Ctrl-C or a broken worker: drop queued work and do not wait for running chunks. The
        # futures are cancelled here too: ``cancel_futures`` alone is lost when the pool is
        # collected before its manager thread wakes up, and then every queued chunk still runs.
        for fut in pending:
            fut.cancel()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _run_dask(
    init: Callable[..., Any],
    init_args: tuple[Any, ...],
    solve: Callable[[Any, Any], Any],
    chunks: Sequence[Sequence[Any]],
    firsts: Sequence[int],
    scheduler: Any,
    take: Take,
) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:  # pragma: no cover - exercised where the extra is absent
        raise CollectionError(
            "scheduler=... needs Dask distributed: pip install 'lyapunov-policy[distributed]'"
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
            futures[client.submit(_dask_chunk, init, init_args, solve, c, pure=False)] = f
        for fut in as_completed(list(futures)):
            take(futures[fut], fut.result())
    except BaseException:
        client.cancel(list(futures))  # Ctrl-C: do not leave our tasks running on the cluster
        raise
    finally:
        if own:
            client.close()


__all__ = ["MAX_CHUNK", "WATCHDOG_PERIOD", "available_cpus", "default_chunk_size", "run_parallel"]
