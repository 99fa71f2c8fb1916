"""A sound stability certificate over cells of the free workspace (issue 10, item 3).

:func:`certify` proves, cell by cell, the two conditions of a discrete-time Lyapunov function
for the *nominal* policy π(x) = −∇V/‖∇V‖ · speed(x) of a :class:`LyapunovPolicy`, integrated
with explicit Euler at the rollout step dt:

    (P)  V(x) > 0,                                       for every x in the cell C;
    (D)  V(x + dt·π(x)) ≤ (1 − ε) V(x),                  for every x in the cell C.

Nothing is sampled: every bound is an interval computed in float64 with outward rounding
(:mod:`~lyapunov_policy.guarantees.intervals` through the network,
:mod:`~lyapunov_policy.guarantees.bounds` over cells). This module holds the driver: the
adaptive refinement of a base grid level by level (free, blocked and boundary cells, splits
within ``max_cells`` and ``time_budget``) and the certified region of attraction ρ; the result
is a :class:`~lyapunov_policy.guarantees.certificate.Certificate`.

What is proven, the statuses, the soundness argument of every bound, the region of attraction
and the assumptions: :see docs/guarantees.md#certificate-what-is-proven.
"""

from __future__ import annotations

import contextlib
import math
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np

from lyapunov_policy.errors import CertificateError
from lyapunov_policy.guarantees.bounds import (
    BOUNDS,
    BoundKind,
    IntervalLyapunov,
    SecondOrderBounds,
    ValueBounds,
)
from lyapunov_policy.guarantees.certificate import (
    BLOCKED,
    BOUNDARY,
    CERTIFIED,
    GOAL,
    REFUTED,
    STATUSES,
    UNDECIDED,
    Certificate,
)
from lyapunov_policy.guarantees.intervals import (
    ROUNDING,
    _norm_bounds,
    interval_network,
    interval_network_hessian,
)
from lyapunov_policy.guarantees.levels import (
    CEX_KINDS,
    MASK_CELLS,  # noqa: F401 (public: the mask's cell limit)
    _Cells,
    _Run,
    children,
    decide_batch,
    leaf_rows,
    linear_mode,
)
from lyapunov_policy.guarantees.region import invariant_leaves, region_levels
from lyapunov_policy.guarantees.store import RunStore
from lyapunov_policy.learning.lyapunov import LyapunovPolicy
from lyapunov_policy.log import get_logger
from lyapunov_policy.numerics import FloatArray
from lyapunov_policy.parallel import run_parallel
from lyapunov_policy.policy import Policy
from lyapunov_policy.policy.scene_match import scene_fingerprint
from lyapunov_policy.scene.scene import Scene
from lyapunov_policy.settings import Settings, build_settings, settings_dict

_log = get_logger(__name__)


#: Where the linear relaxations of :mod:`~lyapunov_policy.guarantees.crown` are used:
#: "fallback" (on the cells the Taylor or interval forms leave open and no point refutes, then
#: the tighter of the two per cell), "always" (every box, intersected with the intervals) or
#: "off". The default (None) is "always" in 3D (most cells need them) and "off" in 2D (the
#: Taylor forms leave < 0.3% undecided there; "fallback" certifies 0.01% more of hallway at 4%
#: more time and coarser cells).
LinearMode = Literal["fallback", "always", "off"]
LINEAR_MODES: tuple[LinearMode, ...] = get_args(LinearMode)


@dataclass(frozen=True)
class CertifySettings(Settings):
    """Settings of :func:`certify` (keyword overrides, unknown keys raise)."""

    cell_size: float | None = None  # m, side of the base grid cells; None: scene.scale / 16
    depth: int = 6  # maximum number of 2^d splits of a base cell
    boundary_depth: int = 2  # further splits of cells that meet an obstacle's boundary
    goal_depth: int = 2  # further splits of undecided cells where the speed tapers to the goal
    reach_depth: int | None = None  # certified cells that may step out of F: split to it
    max_cells: int = 2_000_000  # budget of cells evaluated in all (the refinement stops there)
    cell_batch: int = 4096  # cells whose bounds are computed at once (bounds the memory)
    time_budget: float | None = None  # s; no further split once spent (checked per level)
    dt: float | None = None  # s, the Euler step of the decrease; None: scene.evaluation.dt
    epsilon: float | None = None  # required relative decrease per step; None: the model's ε
    goal_radius: float | None = None  # m, excluded ball around the goal; None: the tolerance
    bound: BoundKind = "taylor"  # "taylor": second-order forms; "interval": first-order IBP
    linear: LinearMode | None = None  # relaxations through tanh (LINEAR_MODES); None: by d
    pieces: int = 4  # "interval" only: pieces of the Euler segment, each with a gradient box
    chunk: int = 512  # cells per batched interval pass (small: the arrays stay in cache)
    max_memory_gb: float = 4.0  # GB; a run whose estimated peak is larger is refused up front

    def validate(self) -> None:
        self.positive("cell_size", "time_budget", "dt", allow_none=True)
        self.require(0 <= self.depth <= 16, f"depth must be in [0, 16], got {self.depth}")
        self.require(
            0 <= self.boundary_depth <= 8,
            f"boundary_depth must be in [0, 8], got {self.boundary_depth}",
        )
        self.require(
            0 <= self.goal_depth <= 8, f"goal_depth must be in [0, 8], got {self.goal_depth}"
        )
        self.require(
            self.reach_depth is None or self.reach_depth >= 0,
            f"reach_depth must be >= 0 or None, got {self.reach_depth}",
        )
        self.require(self.max_cells >= 1, f"max_cells must be >= 1, got {self.max_cells}")
        self.require(self.cell_batch >= 1, f"cell_batch must be >= 1, got {self.cell_batch}")
        self.require(
            self.epsilon is None or 0 <= self.epsilon < 1,
            f"epsilon must be in [0, 1) or None, got {self.epsilon}",
        )
        self.positive("goal_radius", allow_none=True, allow_zero=True)
        self.require(self.chunk >= 1, f"chunk must be >= 1, got {self.chunk}")
        self.require(self.pieces >= 1, f"pieces must be >= 1, got {self.pieces}")
        self.positive("max_memory_gb")


def certify_settings(base: CertifySettings | None = None, **overrides: Any) -> CertifySettings:
    """Build and check :class:`CertifySettings` (a bad value raises ``SettingsError``)."""
    return build_settings(CertifySettings, base, **overrides)


# ---------------------------------------------------------------------------------------------
# The driver
# ---------------------------------------------------------------------------------------------


def certify(
    policy: Policy,
    scene: Scene,
    settings: CertifySettings | None = None,
    progress: bool = False,
    *,
    run_dir: str | Path | None = None,
    workers: int = 1,
    scheduler: Any = None,
    **overrides: Any,
) -> Certificate:
    """Prove (P) V > 0 and (D) V(x + dt π(x)) ≤ (1 − ε)V(x) on cells of ``scene``'s free space.

    ``policy`` is a :class:`LyapunovPolicy` (a :class:`ModulatedPolicy` is certified through
    its nominal policy). ``settings``/``overrides``: :class:`CertifySettings`; ``progress``
    shows a bar per level. The decided cells go to ``run_dir`` batch by batch (a temporary
    directory, removed at the end, when None): a run interrupted there resumes where it
    stopped when called again with the same ``run_dir`` (the directory is kept; remove it once
    the certificate is saved). The batches of a level run on the Dask ``scheduler`` (an
    address or a ``distributed.Client``), or with ``workers`` > 1 on a local Dask cluster of
    that many processes started for the run, with the same result as in this process.

    Raises :class:`CertificateError` for a policy without a network, a dimension mismatch, a
    base grid too fine for the region-of-attraction mask, a run that would need more than
    ``max_memory_gb`` or a ``run_dir`` of another run, and
    :class:`~lyapunov_policy.errors.SettingsError` for a bad setting.
    """
    s = certify_settings(settings, **overrides)
    run = _Run.start(policy, scene, s)
    need = memory_estimate(run)
    if need > s.max_memory_gb * 1e9:
        raise CertificateError(
            f"certify on scene {scene.name!r} at depth {s.depth} + boundary_depth "
            f"{s.boundary_depth} may evaluate {_cell_bound(run):,} cells (max_cells "
            f"{s.max_cells:,}): about {need / 1e9:.2f} GB, over max_memory_gb "
            f"{s.max_memory_gb:g}; lower the depth or max_cells, or raise max_memory_gb"
        )
    with _store(run, run_dir) as store, _cluster(workers, scheduler) as cluster:
        try:
            last = _run_levels(run, store, progress, cluster)
        except KeyboardInterrupt:
            if run_dir is not None:
                _log.warning(
                    "certify interrupted: the decided batches are kept in %s; certify again "
                    "with the same run directory to resume",
                    run_dir,
                )
            raise
        return _certificate(run, store, last)


@contextlib.contextmanager
def _cluster(workers: int, scheduler: Any) -> Iterator[Any]:
    """The Dask scheduler of the run: ``scheduler``, a local cluster of ``workers`` processes
    (one thread each) for the run's duration, or None (this process)."""
    if scheduler is not None or workers <= 1:
        yield scheduler
        return
    try:
        from distributed import Client, LocalCluster
    except ImportError:  # pragma: no cover - exercised where the extra is absent
        raise CertificateError(
            "workers > 1 needs Dask distributed: pip install 'lyapunov-policy[distributed]'"
        ) from None
    with (
        LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
        ) as local,
        Client(local) as client,
    ):
        yield client


@contextlib.contextmanager
def _store(run: _Run, run_dir: str | Path | None) -> Iterator[RunStore]:
    """The run's :class:`RunStore` in ``run_dir`` (kept), or in a temporary directory."""
    if run_dir is not None:
        yield RunStore(run_dir, run_key(run))
        return
    with tempfile.TemporaryDirectory(prefix="certify-") as tmp:
        yield RunStore(tmp, run_key(run))


#: Settings a run may be resumed with other values of: the levels on disk do not depend on
#: them (the budgets only decide whether a further level is started).
_BUDGETS = ("max_memory_gb", "time_budget", "max_cells")


def run_key(run: _Run) -> dict[str, Any]:
    """What identifies a run in its directory: the network, the scene, the settings that
    change the decided cells (not the budgets: a run stopped by one resumes with a larger
    one and goes on)."""
    from lyapunov_policy.files import fingerprint

    net = run.nominal
    parts = [a for w, b in net.net.layers() for a in (w, b)]
    sp = net.speed
    speed = [sp.max_speed, sp.taper_radius, *(sp.velocity_limit or ())]
    if sp.learned is not None:  # σ's floor enters the bounds (bounds._speed_bounds)
        speed.append(sp.learned.floor)
        parts += [a for w, b in sp.learned.layers for a in (w, b)]
    return {
        "policy": fingerprint(*parts, net.goal, np.float64(net.scale), np.array(speed), digits=16),
        "scene": scene_fingerprint(run.scene),
        "scene_limits": [run.scene.lower.tolist(), run.scene.upper.tolist()],
        "safety_distance": run.scene.safety_distance,
        "dt": run.dt,
        "epsilon": run.eps,
        "goal_radius": run.goal_radius,
        **{k: v for k, v in settings_dict(run.s).items() if k not in _BUDGETS},
    }


def _run_levels(run: _Run, store: RunStore, progress: bool, scheduler: Any) -> int:
    """Decide the levels one after the other (skipping those on disk); the last level decided.

    Between levels the budget is checked: no further level when its cells would pass
    ``max_cells`` or ``time_budget`` is spent (the split cells of the last level are then
    leaves)."""
    from tqdm import tqdm

    s, d = run.s, run.scene.dimension
    bar = tqdm(
        total=run.levels + 1, desc="certify", unit="level", disable=None if progress else True
    )
    # The run's clock counts the earlier sessions of a resumed run (the levels on disk).
    run.t0 -= max((float(v["elapsed"]) for v in store.levels.values()), default=0.0)
    last = 0
    try:
        for level in range(run.levels + 1):
            last = level
            if not store.complete(level):
                info = _decide_level(run, store, level, scheduler, progress)
                info["elapsed"] = run.elapsed()
                store.finish_level(level, info)
            info = store.levels[str(level)]
            run.evaluated = int(info["evaluated"])
            bar.update(1)
            n_split = int(info["split"])
            if n_split == 0:
                break
            if run.evaluated + n_split * 2**d > s.max_cells:
                run.stopped_early = True
                break
            if s.time_budget is not None and run.elapsed() > s.time_budget:
                run.out_of_time = True
                break
    finally:
        bar.close()
    return last


def _level_inputs(run: _Run, store: RunStore, level: int) -> Iterator[_Cells]:
    """The cells of ``level`` in batches of at most ``cell_batch``: the base grid, or the
    children of the split cells of the level before (read batch by batch from the store)."""
    b = run.s.cell_batch
    if level == 0:
        base = run.base_cells()
        for i in range(0, len(base), b):
            yield base.part(i, i + b)
        return
    for rows in store.batches(level - 1):
        kids = children(rows, run.scene.dimension)
        for i in range(0, len(kids), b):
            yield kids.part(i, i + b)


def _decide_level(
    run: _Run, store: RunStore, level: int, scheduler: Any, progress: bool
) -> dict[str, Any]:
    """Decide the batches of ``level`` not on disk yet, writing each as it arrives; returns the
    level's record (batches, cells, splits, cells evaluated so far)."""
    todo: list[tuple[int, int, _Cells]] = []
    n_batches = n_cells = 0
    for k, cells in enumerate(_level_inputs(run, store, level)):
        n_batches, n_cells = k + 1, n_cells + len(cells)
        if not store.has(level, k):
            todo.append((level, k, cells))

    def write(result: dict[str, Any]) -> None:
        store.write(int(result["level"]), int(result["k"]), result)
        result.clear()  # the rows are on disk: do not keep them in the results list

    if todo:
        init_args = (_lean(run.nominal), run.scene, run.s)
        run_parallel(
            _worker_run, init_args, _decide_item, todo, scheduler=scheduler, state=run,
            on_result=write, progress=progress, desc=f"level {level}", unit="batch",
        )  # fmt: skip
    n_split = 0
    for rows in store.batches(level, n_batches):
        n_split += int(rows["split"].sum())
    return {
        "batches": n_batches,
        "cells": n_cells,
        "split": n_split,
        "evaluated": run.evaluated + n_cells,
    }


def _lean(policy: LyapunovPolicy) -> LyapunovPolicy:
    """A copy of ``policy`` without its training state (what a worker needs is the network)."""
    import copy

    lean = copy.copy(policy)
    lean.training_state = None
    lean.info = {}
    return lean


def _worker_run(policy: LyapunovPolicy, scene: Scene, s: CertifySettings) -> _Run:
    """A worker's state: the run's constants rebuilt from its inputs."""
    return _Run.start(policy, scene, s)


def _decide_item(run: _Run, item: tuple[int, int, _Cells]) -> dict[str, Any]:
    level, k, cells = item
    rows = decide_batch(run, level, cells)
    return rows | {"level": level, "k": k}


def _cell_bound(run: _Run) -> int:
    """The most cells a run can evaluate: every cell of every level, or ``max_cells``."""
    base = int(np.prod(run.n_base))
    per = 2**run.scene.dimension
    full = base * sum(per**lv for lv in range(run.levels + 1))
    return max(base, min(full, run.s.max_cells))


#: Bytes per leaf of the final assembly (corners, boxes, bounds, reach boxes and their copies).
LEAF_BYTES = 480
#: Bytes per cell of the region-of-attraction mask (difference array, cumulative sums, image).
MASK_BYTES = 40
#: Bytes of the interpreter, NumPy and the network's import (measured: about 300 MB).
BASE_BYTES = 350e6


def memory_estimate(run: _Run) -> float:
    """An upper estimate (bytes) of the run's peak memory: the leaves and a level's input cells
    (at most the cells the run can evaluate), the mask, one batch's rows and children, and the
    temporaries of one pass of ``chunk`` boxes through the network's bounds."""
    d = run.scene.dimension
    width = max(w.shape[1] for w, _ in run.nominal.net.layers())
    columns = 2 * (1 + d + d * (d + 1) // 2)  # value, gradient and Hessian, centre and radius
    work = 8 * 8 * run.s.chunk * width * columns  # a layer's arrays and their temporaries
    batch = 4 * 8 * (6 * d + 12) * run.s.cell_batch * 2**d  # a batch's rows and children
    cells = (LEAF_BYTES + 8 * (d + 3)) * _cell_bound(run)
    mask = MASK_BYTES * float(np.prod(run.mask_shape))
    return float(BASE_BYTES + cells + mask + work + batch)


def _certificate(run: _Run, store: RunStore, last: int) -> Certificate:
    """The :class:`Certificate` of the leaves on disk, with ρ and the run's bookkeeping; the
    split cells of ``last`` (where the budget stopped the splitting) are leaves too."""
    scene, s = run.scene, run.s
    cols: dict[str, list[Any]] = {
        k: [] for k in ("idx", "size", "status", "vlo", "vhi", "rlo", "rhi", "kind")
    }
    for level in range(last + 1):
        for rows in store.batches(level):
            keep = ~rows["split"]
            if level == last and rows["split"].any():
                leaf_rows(run, rows, rows["split"])
                keep[:] = True
            for key in ("idx", "status", "vlo", "vhi", "rlo", "rhi", "kind"):
                cols[key].append(rows[key][keep])
            cols["size"].append(np.full(int(keep.sum()), int(rows["size"])))
    l_idx, l_size = np.concatenate(cols["idx"]), np.concatenate(cols["size"])
    status = np.concatenate(cols["status"]).astype(np.int64)
    v_lo, kind = np.concatenate(cols["vlo"]), np.concatenate(cols["kind"])
    reach = (np.concatenate(cols["rlo"]), np.concatenate(cols["rhi"]))
    lower = scene.lower + l_idx * run.unit
    upper = lower + l_size[:, None] * run.unit
    factor = 2 ** (run.levels - run.mask_level)  # finest units per mask cell
    m_lo = l_idx // factor
    m_hi = -(-(l_idx + l_size[:, None]) // factor)  # rounded outwards
    rho, rho_sub = region_levels(run.ivl, scene, m_lo, m_hi, status, v_lo, reach, run.mask_shape)
    invariant, sweeps = invariant_leaves(scene, m_lo, m_hi, status, reach, run.mask_shape)
    ref = (status == REFUTED) & (kind >= 0)
    open_ = (status == REFUTED) | (status == UNDECIDED)
    rho_free = max(float(v_lo[open_].min()), 0.0) if open_.any() else math.inf
    return Certificate(
        lower=lower,
        upper=upper,
        status=status,
        value_lower=v_lo,
        value_upper=np.concatenate(cols["vhi"]),
        counterexamples=0.5 * (lower[ref] + upper[ref]),
        counterexample_kinds=np.asarray(CEX_KINDS, dtype=np.str_)[kind[ref]],
        rho=rho,
        rho_sublevel=rho_sub,
        rho_free=rho_free,
        invariant=invariant,
        goal=np.asarray(scene.goal, dtype=np.float64).copy(),
        scene_name=scene.name,
        settings=settings_dict(s)
        | {"dt": run.dt, "epsilon": run.eps, "goal_radius": run.goal_radius},
        elapsed=run.elapsed(),
        info={
            "condition": "discrete decrease V(x + dt·π(x)) <= (1 − ε)V(x) of the nominal policy",
            "bound": s.bound,
            "linear": linear_mode(s.linear, scene.dimension),
            "cells_evaluated": run.evaluated,
            "stopped_at_max_cells": run.stopped_early,
            "stopped_at_time_budget": run.out_of_time,
            "finest_cell": (run.unit * 2**s.boundary_depth).tolist(),
            "finest_boundary_cell": run.unit.tolist(),
            "base_grid": run.n_base.tolist(),
            "mask_grid": run.mask_shape.tolist(),
            "goal_reach_radius": _goal_reach(lower, upper, status, scene.goal),
            "memory_estimate_gb": memory_estimate(run) / 1e9,
            "invariant_sweeps": sweeps,
        },
    )


def _goal_reach(lower: FloatArray, upper: FloatArray, status: Any, goal: FloatArray) -> float:
    """Largest distance from the goal of a point of a goal cell (m), 0 without goal cells."""
    g = status == GOAL
    if not g.any():
        return 0.0
    _, far = _norm_bounds(lower[g] - goal, upper[g] - goal)
    return float(far.max())


__all__ = [
    "BLOCKED",
    "BOUNDARY",
    "BOUNDS",
    "CERTIFIED",
    "GOAL",
    "REFUTED",
    "ROUNDING",
    "STATUSES",
    "UNDECIDED",
    "Certificate",
    "CertificateError",
    "CertifySettings",
    "IntervalLyapunov",
    "SecondOrderBounds",
    "ValueBounds",
    "certify",
    "certify_settings",
    "interval_network",
    "interval_network_hessian",
]
