"""One batch of cells of the certificate's adaptive grid: decided, split, made leaves.

:func:`decide_batch` is the unit of work of :func:`~lyapunov_policy.guarantees.certify.certify`
(in this process, in a process pool or on a Dask worker): it decides a batch of cells of one
level (free/blocked/boundary/goal by the signed distance, then the cell bounds, inherited proofs
and the point checks that refute a cell), marks the cells to split and turns the others into
leaves. Its rows are what :class:`~lyapunov_policy.guarantees.store.RunStore` writes. The
budget (``max_cells``, ``time_budget``) is the driver's: it is decided between levels.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.errors import CertificateError
from lyapunov_policy.guarantees.bounds import (
    IntervalLyapunov,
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
    UNDECIDED,
)
from lyapunov_policy.guarantees.intervals import _norm_bounds
from lyapunov_policy.learning.lyapunov import LyapunovPolicy
from lyapunov_policy.numerics import FloatArray
from lyapunov_policy.policy import Policy
from lyapunov_policy.scene.scene import Scene

#: Most cells of the region-of-attraction mask (the level used drops below ``depth`` above it).
MASK_CELLS = 2**24
#: (V_lo, V_hi) of a cell without a certified parent: no information.
_NO_V = np.array([-np.inf, np.inf])
#: Counterexample kinds of refuted leaves, by the code stored in a batch's ``kind`` column.
CEX_KINDS = ("nonpositive", "no_decrease")


@dataclass
class _Run:
    """One certification: its resolved constants and grid (``s``: the CertifySettings)."""

    scene: Scene
    nominal: LyapunovPolicy
    s: Any
    t0: float  # perf_counter at the start (s)
    dt: float  # s
    eps: float
    goal_radius: float  # m
    goal_zone: float  # m, undecided cells nearer the goal split goal_depth further
    n_base: NDArray[np.int64]  # (d,) base grid cells per axis
    levels: int  # splits of the finest (boundary) cells
    unit: FloatArray  # (d,) m, the side of a finest cell
    mask_level: int
    mask_shape: NDArray[np.int64]  # (d,) cells of the region-of-attraction mask
    reach_depth: int
    ivl: IntervalLyapunov
    sd_pad: float  # m, margin on every signed distance
    ivl_fallback: IntervalLyapunov | None = None  # linear "fallback": the second try
    evaluated: int = 0  # cells evaluated so far
    stopped_early: bool = False  # the max_cells budget stopped the splitting
    out_of_time: bool = False  # the time budget stopped the splitting

    @classmethod
    def start(cls, policy: Policy, scene: Scene, s: Any) -> _Run:
        """Check the input and resolve the settings ``s`` and the grids."""
        t0 = time.perf_counter()
        nominal = _nominal(policy)
        if nominal.dimension != scene.dimension:
            raise CertificateError(
                f"the policy is {nominal.dimension}D but scene {scene.name!r} is {scene.dimension}D"
            )
        extent = scene.upper - scene.lower
        base_size = scene.scale / 16.0 if s.cell_size is None else float(s.cell_size)
        n_base = np.maximum(1, np.ceil(extent / base_size - 1e-9)).astype(np.int64)  # (d,)
        # boundary cells (and undecided ones near the goal) split further than the others
        levels = s.depth + max(s.boundary_depth, s.goal_depth)
        mask_level = _mask_level(n_base, s.depth)
        linear = linear_mode(s.linear, scene.dimension)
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
            goal_zone=float(
                (scene.evaluation.tolerance if s.goal_radius is None else s.goal_radius)
                + nominal.speed.taper_radius
            ),
            n_base=n_base,
            levels=levels,
            unit=extent / (n_base * 2**levels),
            mask_level=mask_level,
            mask_shape=n_base * 2**mask_level,
            reach_depth=s.depth if s.reach_depth is None else min(s.reach_depth, s.depth),
            ivl=IntervalLyapunov(nominal, s.chunk, linear=linear == "always"),
            sd_pad=1e-9 * scene.scale,
            ivl_fallback=(
                IntervalLyapunov(nominal, s.chunk, linear=True) if linear == "fallback" else None
            ),
        )

    def base_cells(self) -> _Cells:
        """The base grid as integer corners on the finest grid, without inherited proofs."""
        d = self.scene.dimension
        axes = [np.arange(n) for n in self.n_base]
        idx = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, d) * 2**self.levels
        return _Cells(idx, np.zeros(len(idx), dtype=bool), np.tile(_NO_V, (len(idx), 1)))

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0


def linear_mode(linear: str | None, dimension: int) -> str:
    """The linear relaxations' mode of a run: ``linear``, or by default "always" in 3D and
    "off" in 2D."""
    return linear or ("always" if dimension >= 3 else "off")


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
    """Cells of one level: integer corners (N, d) on the finest grid, whether the parent was
    certified (N,) and the parent's V bounds (N, 2) (:data:`_NO_V` without one)."""

    idx: NDArray[np.int64]
    inherit: NDArray[np.bool_]
    inherit_v: FloatArray

    def __len__(self) -> int:
        return len(self.idx)

    def part(self, a: int, b: int) -> _Cells:
        return _Cells(self.idx[a:b], self.inherit[a:b], self.inherit_v[a:b])


def decide_batch(run: _Run, level: int, cells: _Cells) -> dict[str, Any]:
    """Decide a batch of cells of ``level``: the rows of a batch file
    (:data:`~lyapunov_policy.guarantees.store.BATCH_KEYS`). The cells not split are leaves
    (:func:`leaf_rows` applied); the split ones keep their status and bounds for their children
    (or for :func:`leaf_rows`, where the budget stops the splitting)."""
    size = 2 ** (run.levels - level)
    rows, near, check, nonpos = _decide(run, cells, size)
    split = _splits(run, rows, level)
    rows["split"] = split
    rows["kind"] = np.full(len(split), -1, dtype=np.int8)
    refuted = np.flatnonzero(rows["status"] == REFUTED)
    rows["kind"][refuted] = np.where(nonpos[np.searchsorted(check, refuted)], 0, 1)
    leaf_rows(run, rows, ~split, near)
    return rows


def _decide(
    run: _Run, cells: _Cells, size: int
) -> tuple[dict[str, Any], FloatArray, NDArray[np.intp], NDArray[np.bool_]]:
    """Free/blocked/boundary/goal by the signed distance, then the cell bounds on the free
    cells, inherited proofs, and the point checks that refute a cell. Returns (the rows without
    ``split``/``kind``, the least distance of each cell from the goal, the cells whose centre
    was evaluated, whether that centre has V ≤ 0)."""
    scene, s = run.scene, run.s
    x_lo = scene.lower + cells.idx * run.unit
    x_hi = x_lo + size * run.unit
    n = len(cells.idx)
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
    if len(ev):
        cb = _cell_bounds(
            s.bound, run.ivl, run.nominal, x_lo[ev], x_hi[ev], run.dt, run.eps, s.pieces
        )
        v_lo[ev] = np.maximum(cb.v_lo, cells.inherit_v[ev, 0])
        v_hi[ev] = np.minimum(cb.v_hi, cells.inherit_v[ev, 1])
        reach_lo[ev] += cb.step_lo
        reach_hi[ev] += cb.step_hi
        status[ev[(cb.v_lo > 0) & (cb.decrease < 0)]] = CERTIFIED
    status[cells.inherit] = CERTIFIED
    open_ = np.flatnonzero(status == UNDECIDED)
    check = open_[np.linalg.norm(centre[open_] - scene.goal, axis=1) > run.goal_radius]
    nonpos, nodec = _point_check(run.nominal, centre[check], run.dt, run.eps)
    status[check[nonpos | nodec]] = REFUTED
    if run.ivl_fallback is not None:
        # The linear relaxations, on the cells the Taylor forms left open and no point refutes.
        e = np.flatnonzero(status == UNDECIDED)
        if len(e):
            cb = _cell_bounds(
                s.bound, run.ivl_fallback, run.nominal, x_lo[e], x_hi[e], run.dt, run.eps,
                s.pieces,
            )  # fmt: skip
            v_lo[e] = np.maximum(v_lo[e], cb.v_lo)
            v_hi[e] = np.minimum(v_hi[e], cb.v_hi)
            reach_lo[e] = np.maximum(reach_lo[e], x_lo[e] + cb.step_lo)
            reach_hi[e] = np.minimum(reach_hi[e], x_hi[e] + cb.step_hi)
            status[e[(v_lo[e] > 0) & (cb.decrease < 0)]] = CERTIFIED
    rows = {"idx": cells.idx, "size": np.int64(size), "status": status, "vlo": v_lo}
    rows |= {"vhi": v_hi, "rlo": reach_lo, "rhi": reach_hi}
    return rows, near, check, nonpos


def _splits(run: _Run, rows: dict[str, Any], level: int) -> NDArray[np.bool_]:
    """(N,) the cells to split: undecided and refuted ones above ``depth``, boundary ones above
    ``depth + boundary_depth``, undecided ones that come within the goal radius plus the speed
    profile's taper radius of the goal above ``depth + goal_depth``, certified ones whose
    reach box may leave F above ``reach_depth`` (the budget is the driver's)."""
    scene, s, status = run.scene, run.s, rows["status"]
    decided = (status == UNDECIDED) | (status == REFUTED)
    split = (decided & (level < s.depth)) | (
        (status == BOUNDARY) & (level < s.depth + s.boundary_depth)
    )
    if level < s.depth + s.goal_depth:
        # Where the speed tapers to 0 the decrease is a small difference: finer cells there.
        x_lo = scene.lower + rows["idx"] * run.unit
        near = _norm_bounds(x_lo - scene.goal, x_lo + int(rows["size"]) * run.unit - scene.goal)
        split |= (status == UNDECIDED) & (near[0] <= run.goal_zone)
    if level < run.reach_depth:
        # Certified cells whose reach box leaves the limits or is not proven free are split
        # too: smaller cells have tighter reach boxes, and ρ depends on what they meet.
        cert = np.flatnonzero(status == CERTIFIED)
        r_lo, r_hi = rows["rlo"][cert], rows["rhi"][cert]
        exits = np.any(r_lo < scene.lower, axis=1) | np.any(r_hi > scene.upper, axis=1)
        if scene.obstacles and len(cert):
            r_hd = 0.5 * np.linalg.norm(r_hi - r_lo, axis=1)
            clearance = scene.min_distance(0.5 * (r_lo + r_hi)) - r_hd - run.sd_pad
            exits |= clearance < scene.safety_distance
        split[cert[exits]] = True
    return np.asarray(split)


def leaf_rows(
    run: _Run, rows: dict[str, Any], keep: NDArray[np.bool_], near: FloatArray | None = None
) -> None:
    """Make the rows of ``keep`` leaves, in place: undecided leaves meeting the goal ball become
    goal cells, leaves without V bounds get them. ``near``: each cell's least distance from the
    goal (computed from the corners when None)."""
    status, v_lo, v_hi = rows["status"], rows["vlo"], rows["vhi"]
    x_lo = run.scene.lower + rows["idx"] * run.unit
    x_hi = x_lo + int(rows["size"]) * run.unit
    if near is None:
        near = _norm_bounds(x_lo - run.scene.goal, x_hi - run.scene.goal)[0]
    status[keep & (status == UNDECIDED) & (near <= run.goal_radius)] = GOAL
    bare = np.flatnonzero(keep & np.isnan(v_lo))  # leaves without V bounds yet
    if len(bare):
        _, v_lo[bare], v_hi[bare], _, _ = _taylor_value(run.ivl, x_lo[bare], x_hi[bare])


def children(rows: dict[str, Any], d: int) -> _Cells:
    """The 2^d children of each split row of a batch; those of a certified cell inherit its V
    bounds."""
    split = rows["split"]
    half = int(rows["size"]) // 2
    offsets = np.array(list(itertools.product((0, half), repeat=d)))  # (2^d, d)
    idx = (rows["idx"][split][:, None, :] + offsets[None]).reshape(-1, d)
    inherit = np.repeat(rows["status"][split] == CERTIFIED, 2**d)
    parent_v = np.stack([rows["vlo"][split], rows["vhi"][split]], 1)
    inherit_v = np.repeat(np.where(inherit[:: 2**d, None], parent_v, _NO_V), 2**d, axis=0)
    return _Cells(idx, inherit, inherit_v)


__all__ = ["CEX_KINDS", "MASK_CELLS", "children", "decide_batch", "leaf_rows", "linear_mode"]
