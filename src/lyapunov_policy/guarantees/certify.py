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

import itertools
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.errors import CertificateError
from lyapunov_policy.guarantees.bounds import (
    BOUNDS,
    BoundKind,
    IntervalLyapunov,
    SecondOrderBounds,
    ValueBounds,
    _cell_bounds,
    _point_check,
    _taylor_value,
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
from lyapunov_policy.guarantees.region import region_levels
from lyapunov_policy.learning.lyapunov import LyapunovPolicy
from lyapunov_policy.numerics import FloatArray
from lyapunov_policy.policy import Policy
from lyapunov_policy.scene.scene import Scene
from lyapunov_policy.settings import Settings, build_settings, settings_dict

#: Most cells of the region-of-attraction mask (the level used drops below ``depth`` above it).
MASK_CELLS = 2**24
#: (V_lo, V_hi) of a cell without a certified parent: no information.
_NO_V = np.array([-np.inf, np.inf])


@dataclass(frozen=True)
class CertifySettings(Settings):
    """Settings of :func:`certify` (keyword overrides, unknown keys raise)."""

    cell_size: float | None = None  # m, side of the base grid cells; None: scene.scale / 16
    depth: int = 6  # maximum number of 2^d splits of a base cell
    boundary_depth: int = 2  # further splits of cells that meet an obstacle's boundary
    reach_depth: int | None = None  # certified cells that may step out of F: split to it
    max_cells: int = 2_000_000  # budget of cells evaluated in all (the refinement stops there)
    cell_batch: int = 4096  # cells whose bounds are computed at once (bounds the memory)
    time_budget: float | None = None  # s; no further split once spent (checked per level)
    dt: float | None = None  # s, the Euler step of the decrease; None: scene.evaluation.dt
    epsilon: float | None = None  # required relative decrease per step; None: the model's ε
    goal_radius: float | None = None  # m, excluded ball around the goal; None: the tolerance
    bound: BoundKind = "taylor"  # "taylor": second-order forms; "interval": first-order IBP
    pieces: int = 4  # "interval" only: pieces of the Euler segment, each with a gradient box
    chunk: int = 512  # cells per batched interval pass (small: the arrays stay in cache)

    def validate(self) -> None:
        self.positive("cell_size", "time_budget", "dt", allow_none=True)
        self.require(0 <= self.depth <= 16, f"depth must be in [0, 16], got {self.depth}")
        self.require(
            0 <= self.boundary_depth <= 8,
            f"boundary_depth must be in [0, 8], got {self.boundary_depth}",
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
    **overrides: Any,
) -> Certificate:
    """Prove (P) V > 0 and (D) V(x + dt π(x)) ≤ (1 − ε)V(x) on cells of ``scene``'s free space.

    ``policy`` is a :class:`LyapunovPolicy` (a :class:`ModulatedPolicy` is certified through
    its nominal policy). ``settings``/``overrides``: :class:`CertifySettings`; ``progress``
    shows a bar per level. Raises :class:`CertificateError` for a policy without a network, a
    dimension mismatch or a base grid too fine for the region-of-attraction mask, and
    :class:`~lyapunov_policy.errors.SettingsError` for a bad setting.
    """
    from tqdm import tqdm

    run = _Run.start(policy, scene, settings, overrides)
    cells: _Cells | None = run.base_cells()
    leaves = _Leaves()
    bar = tqdm(
        total=run.levels + 1, desc="certify", unit="level", disable=None if progress else True
    )
    for level in range(run.levels + 1):
        if cells is None:  # nothing was split at the previous level
            break
        cells = _certify_level(run, cells, level, leaves)
        bar.update(1)
    bar.close()
    return _certificate(run, leaves)


@dataclass
class _Run:
    """One certification: its resolved constants, grid and bookkeeping."""

    scene: Scene
    nominal: LyapunovPolicy
    s: CertifySettings
    t0: float  # perf_counter at the start (s)
    dt: float  # s
    eps: float
    goal_radius: float  # m
    n_base: NDArray[np.int64]  # (d,) base grid cells per axis
    levels: int  # splits of the finest (boundary) cells
    unit: FloatArray  # (d,) m, the side of a finest cell
    mask_level: int
    mask_shape: NDArray[np.int64]  # (d,) cells of the region-of-attraction mask
    reach_depth: int
    ivl: IntervalLyapunov
    sd_pad: float  # m, margin on every signed distance
    evaluated: int = 0  # cells evaluated so far
    stopped_early: bool = False  # the max_cells budget stopped the splitting
    out_of_time: bool = False  # the time budget stopped the splitting

    @classmethod
    def start(
        cls, policy: Policy, scene: Scene, settings: CertifySettings | None, overrides: Any
    ) -> _Run:
        """Check the input and resolve the settings and the grids."""
        t0 = time.perf_counter()
        nominal = _nominal(policy)
        if nominal.dimension != scene.dimension:
            raise CertificateError(
                f"the policy is {nominal.dimension}D but scene {scene.name!r} is {scene.dimension}D"
            )
        s = certify_settings(settings, **overrides)
        extent = scene.upper - scene.lower
        base_size = scene.scale / 16.0 if s.cell_size is None else float(s.cell_size)
        n_base = np.maximum(1, np.ceil(extent / base_size - 1e-9)).astype(np.int64)  # (d,)
        levels = s.depth + s.boundary_depth  # boundary cells split further than the others
        mask_level = _mask_level(n_base, s.depth)
        return cls(
            scene=scene,
            nominal=nominal,
            s=s,
            t0=t0,
            dt=float(scene.evaluation.dt if s.dt is None else s.dt),
            eps=float(nominal.settings.epsilon if s.epsilon is None else s.epsilon),
            goal_radius=float(
                scene.evaluation.tolerance if s.goal_radius is None else s.goal_radius
            ),
            n_base=n_base,
            levels=levels,
            unit=extent / (n_base * 2**levels),
            mask_level=mask_level,
            mask_shape=n_base * 2**mask_level,
            reach_depth=s.depth if s.reach_depth is None else min(s.reach_depth, s.depth),
            ivl=IntervalLyapunov(nominal, s.chunk),
            sd_pad=1e-9 * scene.scale,
        )

    def base_cells(self) -> _Cells:
        """The base grid as integer corners on the finest grid, without inherited proofs."""
        d = self.scene.dimension
        axes = [np.arange(n) for n in self.n_base]
        idx = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, d) * 2**self.levels
        return _Cells(idx, np.zeros(len(idx), dtype=bool), np.tile(_NO_V, (len(idx), 1)))

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0


def _nominal(policy: Policy) -> LyapunovPolicy:
    inner = policy.nominal
    if not isinstance(inner, LyapunovPolicy):
        raise CertificateError(
            f"certify needs a Lyapunov network policy (kind 'lyapunov'), got {policy.kind!r}"
        )
    return inner


def _mask_level(n_base: NDArray[np.int64], depth: int) -> int:
    """The level of the region-of-attraction mask: ``depth``, or the deepest level that keeps
    the mask within :data:`MASK_CELLS` (3D); a coarser mask can only lower ρ."""
    level = depth
    while level > 0 and int(np.prod(n_base * 2**level)) > MASK_CELLS:
        level -= 1
    if int(np.prod(n_base * 2**level)) > MASK_CELLS:
        raise CertificateError(
            f"the base grid {n_base.tolist()} is too fine for the region-of-attraction mask "
            f"({MASK_CELLS} cells); raise cell_size"
        )
    return level


@dataclass
class _Cells:
    """The cells of one level: integer corners (N, d) on the finest grid, whether the parent
    was certified (N,) and the parent's V bounds (N, 2) (:data:`_NO_V` without one)."""

    idx: NDArray[np.int64]
    inherit: NDArray[np.bool_]
    inherit_v: FloatArray


@dataclass
class _Decided:
    """What one level decided about its cells (every array has one row per cell)."""

    cells: _Cells
    size: int  # side in finest units
    x_lo: FloatArray  # (N, d) m
    x_hi: FloatArray  # (N, d) m
    centre: FloatArray  # (N, d) m
    near: FloatArray  # (N,) m, least distance of a point of the cell from the goal
    status: NDArray[np.int64]  # (N,) codes of STATUSES
    v_lo: FloatArray  # (N,) bounds of V (NaN: not computed yet)
    v_hi: FloatArray
    reach_lo: FloatArray  # (N, d) m, a box that holds every successor x + dt·π(x)
    reach_hi: FloatArray
    check: NDArray[np.intp]  # the cells whose centre was evaluated
    nonpos: NDArray[np.bool_]  # (len(check),) the centre has V ≤ 0


def _certify_level(run: _Run, cells: _Cells, level: int, leaves: _Leaves) -> _Cells | None:
    """Decide one level's cells, keep its leaves; the children to decide next (None: done)."""
    dec = _decide(run, cells, level)
    split = _splits(run, dec, level)
    _keep_leaves(run, dec, ~split, leaves)
    if not split.any():
        return None
    return _children(dec, split, run.scene.dimension)


def _decide(run: _Run, cells: _Cells, level: int) -> _Decided:
    """Free/blocked/boundary/goal by the signed distance, then the cell bounds on the free
    cells, inherited proofs, and the point checks that refute a cell."""
    scene, s = run.scene, run.s
    size = 2 ** (run.levels - level)
    x_lo = scene.lower + cells.idx * run.unit
    x_hi = x_lo + size * run.unit
    n = len(cells.idx)
    run.evaluated += n
    centre = 0.5 * (x_lo + x_hi)
    half_diag = 0.5 * float(np.linalg.norm(size * run.unit))
    sd = scene.min_distance(centre) if scene.obstacles else np.full(n, np.inf)
    free = sd - half_diag - run.sd_pad >= scene.safety_distance
    blocked = sd + half_diag + run.sd_pad < scene.safety_distance
    near, far = _norm_bounds(x_lo - scene.goal, x_hi - scene.goal)
    in_goal = free & (far <= run.goal_radius)
    # A child of a certified cell is certified (the proof covered it) and free.
    free |= cells.inherit
    in_goal &= ~cells.inherit
    status = np.full(n, UNDECIDED)
    status[blocked] = BLOCKED
    status[~free & ~blocked] = BOUNDARY
    status[in_goal] = GOAL
    v_lo, v_hi = np.full(n, np.nan), np.full(n, np.nan)
    reach_lo, reach_hi = x_lo.copy(), x_hi.copy()
    ev = np.flatnonzero(free & ~in_goal)  # the cells whose conditions are decided here
    # The bounds work in batches of cell_batch cells: memory stays bounded at any depth.
    for i in range(0, len(ev), s.cell_batch):
        e = ev[i : i + s.cell_batch]
        cb = _cell_bounds(
            s.bound, run.ivl, run.nominal, x_lo[e], x_hi[e], run.dt, run.eps, s.pieces
        )
        v_lo[e] = np.maximum(cb.v_lo, cells.inherit_v[e, 0])
        v_hi[e] = np.minimum(cb.v_hi, cells.inherit_v[e, 1])
        reach_lo[e] += cb.step_lo
        reach_hi[e] += cb.step_hi
        status[e[(cb.v_lo > 0) & (cb.decrease < 0)]] = CERTIFIED
    status[cells.inherit] = CERTIFIED
    open_ = np.flatnonzero(status == UNDECIDED)
    check = open_[np.linalg.norm(centre[open_] - scene.goal, axis=1) > run.goal_radius]
    nonpos, nodec = _point_check(run.nominal, centre[check], run.dt, run.eps)
    status[check[nonpos | nodec]] = REFUTED
    return _Decided(
        cells, size, x_lo, x_hi, centre, near, status, v_lo, v_hi, reach_lo, reach_hi, check, nonpos
    )


def _splits(run: _Run, dec: _Decided, level: int) -> NDArray[np.bool_]:
    """(N,) the cells to split: undecided and refuted ones above ``depth``, boundary ones above
    ``depth + boundary_depth``, certified ones whose reach box may leave F above
    ``reach_depth``; none once ``max_cells`` or ``time_budget`` is spent."""
    scene, s, status = run.scene, run.s, dec.status
    decided = (status == UNDECIDED) | (status == REFUTED)
    split = (decided & (level < s.depth)) | ((status == BOUNDARY) & (level < run.levels))
    if level < run.reach_depth:
        # Certified cells whose reach box leaves the limits or is not proven free are split
        # too: smaller cells have tighter reach boxes, and ρ depends on what they meet.
        cert = np.flatnonzero(status == CERTIFIED)
        r_lo, r_hi = dec.reach_lo[cert], dec.reach_hi[cert]
        exits = np.any(r_lo < scene.lower, axis=1) | np.any(r_hi > scene.upper, axis=1)
        if scene.obstacles:
            r_hd = 0.5 * np.linalg.norm(r_hi - r_lo, axis=1)
            clearance = scene.min_distance(0.5 * (r_lo + r_hi)) - r_hd - run.sd_pad
            exits |= clearance < scene.safety_distance
        split[cert[exits]] = True
    d = scene.dimension
    if split.any() and run.evaluated + int(split.sum()) * 2**d > s.max_cells:
        split[:] = False
        run.stopped_early = True
    if split.any() and s.time_budget is not None and run.elapsed() > s.time_budget:
        split[:] = False
        run.out_of_time = True
    return split


#: The per-leaf columns of :class:`_Leaves`: corners, sizes, statuses, V bounds, reach boxes.
_LEAF_KEYS = ("idx", "size", "status", "vlo", "vhi", "rlo", "rhi")


@dataclass
class _Leaves:
    """The leaves kept so far, one array per level, and the refuted leaves' centres."""

    parts: dict[str, list[Any]] = field(default_factory=lambda: {k: [] for k in _LEAF_KEYS})
    cex_points: list[FloatArray] = field(default_factory=list)
    cex_kinds: list[NDArray[np.str_]] = field(default_factory=list)

    def column(self, key: str) -> Any:
        return np.concatenate(self.parts[key])


def _keep_leaves(run: _Run, dec: _Decided, keep: NDArray[np.bool_], leaves: _Leaves) -> None:
    """Record the cells of ``keep`` as leaves: undecided leaves meeting the goal ball become
    goal cells, leaves without V bounds get them, refuted leaves give counterexamples."""
    status, v_lo, v_hi = dec.status, dec.v_lo, dec.v_hi
    status[keep & (status == UNDECIDED) & (dec.near <= run.goal_radius)] = GOAL
    bare = np.flatnonzero(keep & np.isnan(v_lo))  # leaves without V bounds yet
    if len(bare):
        _, v_lo[bare], v_hi[bare], _, _ = _taylor_value(run.ivl, dec.x_lo[bare], dec.x_hi[bare])
    ref_leaf = keep & (status == REFUTED)
    if ref_leaf.any():
        pos = np.flatnonzero(ref_leaf)
        nonpos = dec.nonpos[np.searchsorted(dec.check, pos)]
        kinds = np.where(nonpos, "nonpositive", "no_decrease")
        leaves.cex_points.append(dec.centre[pos])
        leaves.cex_kinds.append(np.asarray(kinds, dtype=np.str_))
    parts = leaves.parts
    parts["idx"].append(dec.cells.idx[keep])
    parts["size"].append(np.full(int(keep.sum()), dec.size))
    parts["status"].append(status[keep])
    parts["vlo"].append(v_lo[keep])
    parts["vhi"].append(v_hi[keep])
    parts["rlo"].append(dec.reach_lo[keep])
    parts["rhi"].append(dec.reach_hi[keep])


def _children(dec: _Decided, split: NDArray[np.bool_], d: int) -> _Cells:
    """The 2^d children of each split cell; those of a certified cell inherit its V bounds."""
    half = dec.size // 2
    offsets = np.array(list(itertools.product((0, half), repeat=d)))  # (2^d, d)
    idx = (dec.cells.idx[split][:, None, :] + offsets[None]).reshape(-1, d)
    inherit = np.repeat(dec.status[split] == CERTIFIED, 2**d)
    parent_v = np.stack([dec.v_lo[split], dec.v_hi[split]], 1)
    inherit_v = np.repeat(np.where(inherit[:: 2**d, None], parent_v, _NO_V), 2**d, axis=0)
    return _Cells(idx, inherit, inherit_v)


def _certificate(run: _Run, leaves: _Leaves) -> Certificate:
    """The :class:`Certificate` of the leaves, with ρ and the run's bookkeeping."""
    scene, s, d = run.scene, run.s, run.scene.dimension
    l_idx = leaves.column("idx")
    l_size = leaves.column("size")
    status = leaves.column("status").astype(np.int64)
    v_lo = leaves.column("vlo")
    reach = (leaves.column("rlo"), leaves.column("rhi"))
    lower = scene.lower + l_idx * run.unit
    upper = lower + l_size[:, None] * run.unit
    factor = 2 ** (run.levels - run.mask_level)  # finest units per mask cell
    m_lo = l_idx // factor
    m_hi = -(-(l_idx + l_size[:, None]) // factor)  # rounded outwards
    rho, rho_sub = region_levels(run.ivl, scene, m_lo, m_hi, status, v_lo, reach, run.mask_shape)
    cex = leaves.cex_points
    return Certificate(
        lower=lower,
        upper=upper,
        status=status,
        value_lower=v_lo,
        value_upper=leaves.column("vhi"),
        counterexamples=np.concatenate(cex) if cex else np.zeros((0, d)),
        counterexample_kinds=(
            np.concatenate(leaves.cex_kinds) if cex else np.zeros(0, dtype=np.str_)
        ),
        rho=rho,
        rho_sublevel=rho_sub,
        goal=np.asarray(scene.goal, dtype=np.float64).copy(),
        scene_name=scene.name,
        settings=settings_dict(s)
        | {"dt": run.dt, "epsilon": run.eps, "goal_radius": run.goal_radius},
        elapsed=run.elapsed(),
        info={
            "condition": "discrete decrease V(x + dt·π(x)) <= (1 − ε)V(x) of the nominal policy",
            "bound": s.bound,
            "cells_evaluated": run.evaluated,
            "stopped_at_max_cells": run.stopped_early,
            "stopped_at_time_budget": run.out_of_time,
            "finest_cell": (run.unit * 2**s.boundary_depth).tolist(),
            "finest_boundary_cell": run.unit.tolist(),
            "base_grid": run.n_base.tolist(),
            "mask_grid": run.mask_shape.tolist(),
            "goal_reach_radius": _goal_reach(lower, upper, status, scene.goal),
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
