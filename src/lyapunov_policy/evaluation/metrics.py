"""Trajectory and velocity-field metrics, implemented once and used by every evaluation.

The exact definitions (normalisations, padding, the treatment of zero vectors and of crossing
segments) are in ``docs/metrics.md``; each docstring here repeats the contract and the shapes.
Units are those of the inputs (m and m/s for the scenes, mm and mm/s for LASA).

* Trajectory against trajectory: :func:`dtw_distance`, :func:`frechet_distance`,
  :func:`swept_error_area` (or all three at once with :func:`compare_trajectories`).
* Velocity field against data: :func:`velocity_rmse`, :func:`unit_vector_mse`.
* Rollouts from many starts: :func:`padded_box`, :func:`padded_grid`,
  :func:`spurious_attractors`, :func:`convergence_fraction`, :func:`arrival_index`,
  :func:`path_length`.

The dynamic programmes (DTW, Fréchet) sweep the cost matrix by anti-diagonals: every cell of an
anti-diagonal depends only on the two previous ones, so each sweep step is one vectorised NumPy
operation and a 1000 × 1000 problem takes 2000 steps instead of 10⁶ Python iterations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.errors import MetricsError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

MAX_DP_CELLS = 50_000_000  # n·m above which DTW/Fréchet refuse (memory: ~16 bytes per cell)


# --------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------


def _curve(name: str, x: ArrayLike, dimension: int | None = None) -> FloatArray:
    """``x`` as a finite (n, d) float64 array with n >= 1, or a MetricsError naming it."""
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise MetricsError(f"{name} must have shape (n, d) with n >= 1, got {arr.shape}")
    if dimension is not None and arr.shape[1] != dimension:
        raise MetricsError(f"{name} has dimension {arr.shape[1]}, expected {dimension}")
    if not np.all(np.isfinite(arr)):
        row = int(np.argwhere(~np.isfinite(arr))[0][0])
        raise MetricsError(f"{name} contains NaN or infinite values (first at row {row})")
    return arr


def _pair(a: ArrayLike, b: ArrayLike, names: tuple[str, str]) -> tuple[FloatArray, FloatArray]:
    x = _curve(names[0], a)
    y = _curve(names[1], b, x.shape[1])
    return x, y


def _same_shape(
    pred: ArrayLike, true: ArrayLike, names: tuple[str, str]
) -> tuple[FloatArray, FloatArray]:
    p, t = _pair(pred, true, names)
    if p.shape != t.shape:
        raise MetricsError(f"{names[0]} has shape {p.shape} but {names[1]} has shape {t.shape}")
    return p, t


def _cost_matrix(a: FloatArray, b: FloatArray) -> FloatArray:
    """(n, m) Euclidean distances ‖a_i − b_j‖ (computed from differences: exact 0 for equal)."""
    n, m = len(a), len(b)
    if n * m > MAX_DP_CELLS:
        raise MetricsError(
            f"curves of {n} and {m} points need {n * m} cells (limit {MAX_DP_CELLS}); "
            "subsample them first"
        )
    from scipy.spatial.distance import cdist

    return cdist(a, b)


def _antidiagonals(n: int, m: int) -> list[tuple[IntArray, IntArray]]:
    """For each anti-diagonal s = i + j of an (n, m) matrix: the (i, j) indices of its cells."""
    out = []
    for s in range(n + m - 1):
        i = np.arange(max(0, s - m + 1), min(n - 1, s) + 1, dtype=np.int64)
        out.append((i, s - i))
    return out


# --------------------------------------------------------------------------------------------
# Trajectory against trajectory
# --------------------------------------------------------------------------------------------


def dtw_distance(a: ArrayLike, b: ArrayLike, normalize: str = "path") -> float:
    """Dynamic-time-warping distance between curves a (n, d) and b (m, d).

    The optimal monotone, continuous alignment path from (0, 0) to (n−1, m−1) (steps
    (1, 1), (1, 0), (0, 1)) minimises the sum of the Euclidean distances ‖a_i − b_j‖ of its
    cells. ``normalize="path"`` (default) divides that sum by the number of cells on the path
    (max(n, m) <= L <= n + m − 1), i.e. returns the mean point-to-point distance along the
    alignment, in the units of the inputs; ``"none"`` returns the sum. Ties between equally
    cheap predecessors prefer the diagonal step, then (1, 0), then (0, 1). Symmetric in a, b.
    Time O(nm) in n + m − 1 vectorised steps, memory O(nm).
    """
    if normalize not in ("path", "none"):
        raise MetricsError(f"dtw_distance: normalize must be 'path' or 'none', got {normalize!r}")
    x, y = _pair(a, b, ("a", "b"))
    n, m = len(x), len(y)
    cost = _cost_matrix(x, y).ravel()  # (n·m,)
    w = m + 1  # row stride of the padded tables: cell (i, j) lives at (i + 1, j + 1)
    acc = np.full((n + 1) * w, np.inf)  # accumulated cost
    length = np.zeros((n + 1) * w, dtype=np.int64)  # cells on the best path so far
    acc[0] = 0.0
    offsets = np.array([w + 1, w, 1])  # diagonal, (1, 0) step, (0, 1) step
    for i, j in _antidiagonals(n, m):
        cell = (i + 1) * w + (j + 1)  # (k,)
        pred = cell[None, :] - offsets[:, None]  # (3, k)
        k = np.argmin(acc[pred], axis=0)  # (k,) first minimum: diagonal preferred on ties
        best = pred[k, np.arange(len(cell))]
        acc[cell] = cost[i * m + j] + acc[best]
        length[cell] = length[best] + 1
    total = float(acc[-1])
    return total / int(length[-1]) if normalize == "path" else total


def frechet_distance(a: ArrayLike, b: ArrayLike) -> float:
    """Discrete Fréchet distance between curves a (n, d) and b (m, d) (Eiter & Mannila, 1994).

    The smallest, over monotone continuous couplings (the same paths as DTW), of the largest
    ‖a_i − b_j‖ on the coupling. Symmetric; equal to 0 only for curves with the same points in
    the same order up to repeats. Time O(nm) in n + m − 1 vectorised steps, memory O(nm).
    """
    x, y = _pair(a, b, ("a", "b"))
    n, m = len(x), len(y)
    cost = _cost_matrix(x, y).ravel()
    w = m + 1
    table = np.full((n + 1) * w, np.inf)
    table[0] = 0.0  # distances are >= 0, so max(c_00, 0) = c_00 starts the recursion
    for i, j in _antidiagonals(n, m):
        cell = (i + 1) * w + (j + 1)
        reach = np.minimum(np.minimum(table[cell - w - 1], table[cell - w]), table[cell - 1])
        table[cell] = np.maximum(cost[i * m + j], reach)
    return float(table[-1])


def _pad_to(x: FloatArray, n: int) -> FloatArray:
    """``x`` (L, d) extended to n rows by repeating its last row."""
    if len(x) >= n:
        return x
    return np.vstack([x, np.repeat(x[-1:], n - len(x), axis=0)])


def _cross(u: FloatArray, v: FloatArray) -> FloatArray:
    """z-component of the 2D cross product, row-wise: (k, 2), (k, 2) -> (k,)."""
    return u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]


def _triangle_area(p: FloatArray, q: FloatArray, r: FloatArray) -> FloatArray:
    return 0.5 * np.abs(_cross(q - p, r - p))


def _crossing(
    p: FloatArray, q: FloatArray, r: FloatArray, s: FloatArray
) -> tuple[NDArray[np.bool_], FloatArray]:
    """Where segments pq and rs cross at a point interior to both: mask (k,), point (k, 2)."""
    d1, d2 = q - p, s - r
    o1 = _cross(d1, r - p)  # sides of r and s relative to pq
    o2 = _cross(d1, s - p)
    o3 = _cross(d2, p - r)  # sides of p and q relative to rs
    o4 = _cross(d2, q - r)
    hit = (o1 * o2 < 0) & (o3 * o4 < 0)
    denom = _cross(d1, d2)
    t = np.divide(_cross(r - p, d2), denom, out=np.zeros_like(denom), where=hit)
    return hit, p + t[:, None] * d1


def quadrilateral_areas(p0: ArrayLike, p1: ArrayLike, p2: ArrayLike, p3: ArrayLike) -> FloatArray:
    """Areas (k,) of the quadrilaterals p0 → p1 → p2 → p3 → p0, each pᵢ (k, 2).

    A simple quadrilateral (convex or not) gets its area (shoelace formula). A self-intersecting
    one (a "bow tie": sides p0p1 and p2p3, or p1p2 and p3p0, cross) gets the sum of the areas
    of its two lobes, the triangles on either side of the crossing point, where the shoelace
    formula would return their difference. Equivalently: the integral of |winding number|.
    """
    q0, q1, q2, q3 = (np.atleast_2d(np.asarray(v, dtype=np.float64)) for v in (p0, p1, p2, p3))
    shoelace = 0.5 * np.abs(_cross(q0, q1) + _cross(q1, q2) + _cross(q2, q3) + _cross(q3, q0))
    area = shoelace.copy()
    # Sides p0p1 and p2p3 cross at x: lobes (p0, x, p3) and (x, p1, p2).
    hit, x = _crossing(q0, q1, q2, q3)
    area[hit] = _triangle_area(q0[hit], x[hit], q3[hit]) + _triangle_area(x[hit], q1[hit], q2[hit])
    # Sides p1p2 and p3p0 cross at x: lobes (p0, p1, x) and (x, p2, p3).
    hit, x = _crossing(q1, q2, q3, q0)
    area[hit] = _triangle_area(q0[hit], q1[hit], x[hit]) + _triangle_area(x[hit], q2[hit], q3[hit])
    return area


def swept_error_area(rollout: ArrayLike, demo: ArrayLike) -> float:
    """Swept error area (SEA) of CLF-DM (Khansari-Zadeh & Billard, 2014) between 2D curves.

    rollout (T, 2) and demo (N, 2) are sampled at the same times t_0, t_1, ...; the shorter is
    padded with its last point to L = max(T, N) points. Then
    SEA = Σ_{t=0}^{L−2} A(r_t, r_{t+1}, d_{t+1}, d_t), with A the area of that quadrilateral
    from :func:`quadrilateral_areas` (lobes of a crossing counted positively). Units: length².
    A single point each (L = 1) gives 0.
    """
    r = _curve("rollout", rollout)
    d = _curve("demo", demo, r.shape[1])
    if r.shape[1] != 2:
        raise MetricsError(f"swept_error_area is defined for 2D curves, got dimension {r.shape[1]}")
    n = max(len(r), len(d))
    r, d = _pad_to(r, n), _pad_to(d, n)
    if n < 2:
        return 0.0
    return float(np.sum(quadrilateral_areas(r[:-1], r[1:], d[1:], d[:-1])))


@dataclass(frozen=True)
class TrajectoryErrors:
    """How far one rollout is from its demonstration (units of the inputs)."""

    dtw: float  # dtw_distance(rollout, demo), mean per aligned pair
    swept_area: float  # swept_error_area(rollout, demo), length² (NaN for d != 2)
    frechet: float  # frechet_distance(rollout, demo)

    def as_dict(self) -> dict[str, float]:
        return {"dtw": self.dtw, "swept_area": self.swept_area, "frechet": self.frechet}


def compare_trajectories(rollout: ArrayLike, demo: ArrayLike) -> TrajectoryErrors:
    """DTW, swept error area (2D only, NaN otherwise) and Fréchet of rollout (T, d) vs demo."""
    r, d = _pair(rollout, demo, ("rollout", "demo"))
    sea = swept_error_area(r, d) if r.shape[1] == 2 else float("nan")
    return TrajectoryErrors(dtw_distance(r, d), sea, frechet_distance(r, d))


# --------------------------------------------------------------------------------------------
# Velocity field against data
# --------------------------------------------------------------------------------------------


def velocity_rmse(pred_vel: ArrayLike, true_vel: ArrayLike) -> float:
    """sqrt(mean_i ‖v̂_i − v_i‖²) over samples i of pred_vel, true_vel (N, d) (velocity units).

    The squared error of a sample is its full Euclidean norm (summed over the d components),
    so this is sqrt(d) times the per-component RMSE when the error is isotropic.
    """
    p, t = _same_shape(pred_vel, true_vel, ("pred_vel", "true_vel"))
    return float(np.sqrt(np.mean(np.sum((p - t) ** 2, axis=1))))


def unit_vector_mse(
    pred_vel: ArrayLike, true_vel: ArrayLike, per_sample: bool = False, eps: float = 1e-12
) -> float | FloatArray:
    """Mean of ‖u(v̂_i) − u(v_i)‖², u(v) = v / ‖v‖, over samples of pred_vel, true_vel (N, d).

    Each term is 2 − 2 cos θ_i ∈ [0, 4] (θ_i the angle between the two vectors): 0 for the same
    direction, 2 for perpendicular, 4 for opposite. A sample where either vector has norm
    <= ``eps`` has no direction: its term is NaN and the mean skips it (the mean is NaN when no
    sample is left). ``per_sample=True`` returns the (N,) terms instead of the mean.
    """
    p, t = _same_shape(pred_vel, true_vel, ("pred_vel", "true_vel"))
    np_, nt = np.linalg.norm(p, axis=1), np.linalg.norm(t, axis=1)  # (N,)
    ok = (np_ > eps) & (nt > eps)
    terms = np.full(len(p), np.nan)
    up = p[ok] / np_[ok, None]
    ut = t[ok] / nt[ok, None]
    terms[ok] = np.sum((up - ut) ** 2, axis=1)
    if per_sample:
        return terms
    return float(np.mean(terms[ok])) if ok.any() else float("nan")


# --------------------------------------------------------------------------------------------
# Rollouts from many starts
# --------------------------------------------------------------------------------------------


def padded_box(positions: ArrayLike, pad: float = 0.1) -> tuple[FloatArray, FloatArray]:
    """Bounding box of positions (M, d), grown by ``pad`` × its extent on every side.

    An axis of zero extent is grown by ``pad`` × the largest extent instead (by 1 if every
    extent is zero). Returns (lower (d,), upper (d,)).
    """
    x = _curve("positions", positions)
    if not (np.isfinite(pad) and pad >= 0):
        raise MetricsError(f"pad must be a finite number >= 0, got {pad!r}")
    lo, hi = x.min(axis=0), x.max(axis=0)
    ext = hi - lo
    fallback = float(ext.max()) if ext.max() > 0 else 1.0
    ext = np.where(ext > 0, ext, fallback)
    return lo - pad * ext, hi + pad * ext


def padded_grid(positions: ArrayLike, n: int = 16, pad: float = 0.1) -> FloatArray:
    """(n^d, d) start grid: n evenly spaced values per axis over :func:`padded_box`, corners
    included, in ``meshgrid(..., indexing="ij")`` order (the last axis varies fastest)."""
    if not isinstance(n, int | np.integer) or isinstance(n, bool) or n < 2:
        raise MetricsError(f"padded_grid: n must be an integer >= 2, got {n!r}")
    lo, hi = padded_box(positions, pad)
    axes = [np.linspace(a, b, int(n)) for a, b in zip(lo, hi, strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(lo))


@dataclass(frozen=True)
class SpuriousAttractors:
    """Rollouts that end farther than ``tolerance`` from the target."""

    count: int  # how many rollouts end outside the tolerance ball
    fraction: float  # count / number of rollouts
    indices: IntArray  # (count,) which rollouts
    distances: FloatArray  # (B,) distance of every final position to the target
    tolerance: float  # the radius used
    stalled: int | None = None  # of those, how many have final speed <= speed_tolerance

    def as_dict(self) -> dict[str, object]:
        return {
            "count": self.count,
            "fraction": self.fraction,
            "indices": self.indices.tolist(),
            "max_distance": float(self.distances.max()),
            "tolerance": self.tolerance,
            "stalled": self.stalled,
        }


def _final_distances(final_positions: ArrayLike, target: ArrayLike, tolerance: float) -> FloatArray:
    x = _curve("final_positions", final_positions)
    g = np.asarray(target, dtype=np.float64).ravel()
    if g.shape != (x.shape[1],) or not np.all(np.isfinite(g)):
        raise MetricsError(f"target must be {x.shape[1]} finite numbers, got {g.tolist()}")
    if not (np.isfinite(tolerance) and tolerance > 0):
        raise MetricsError(f"tolerance must be a finite number > 0, got {tolerance!r}")
    return np.linalg.norm(x - g, axis=1)


def spurious_attractors(
    final_positions: ArrayLike,
    target: ArrayLike,
    tolerance: float,
    final_velocities: ArrayLike | None = None,
    speed_tolerance: float | None = None,
) -> SpuriousAttractors:
    """Count the rollouts whose final position (B, d) is farther than ``tolerance`` from target.

    A rollout still on its way when its step budget ran out counts too (the metric only sees
    where it ended): give the rollouts enough steps. With ``final_velocities`` (B, d) and
    ``speed_tolerance``, ``stalled`` says how many of the counted rollouts have also stopped
    (‖v‖ <= speed_tolerance): those sit at a spurious equilibrium rather than being slow.
    """
    dist = _final_distances(final_positions, target, tolerance)
    far = dist > tolerance
    stalled = None
    if final_velocities is not None:
        v = _curve("final_velocities", final_velocities, None)
        if v.shape != (len(dist), np.shape(final_positions)[1]):
            raise MetricsError(
                f"final_velocities has shape {v.shape}, expected {np.shape(final_positions)}"
            )
        if speed_tolerance is None or not (np.isfinite(speed_tolerance) and speed_tolerance > 0):
            raise MetricsError("speed_tolerance (> 0) is required with final_velocities")
        stalled = int(np.sum(far & (np.linalg.norm(v, axis=1) <= speed_tolerance)))
    idx = np.flatnonzero(far).astype(np.int64)
    return SpuriousAttractors(
        int(idx.size), float(idx.size / len(dist)), idx, dist, float(tolerance), stalled
    )


def convergence_fraction(final_positions: ArrayLike, target: ArrayLike, tolerance: float) -> float:
    """Fraction of final positions (B, d) within ``tolerance`` (<=) of the target."""
    dist = _final_distances(final_positions, target, tolerance)
    return float(np.mean(dist <= tolerance))


def arrival_index(trajectories: ArrayLike, target: ArrayLike, tolerance: float) -> IntArray | int:
    """First index t with ‖x_t − target‖ <= tolerance, −1 if never.

    trajectories: (T, d) → int, or (B, T, d) → (B,) ints. Multiply by dt for a time.
    """
    x = np.asarray(trajectories, dtype=np.float64)
    single = x.ndim == 2
    if single:
        x = x[None]
    if x.ndim != 3 or x.shape[1] < 1:
        raise MetricsError(f"trajectories must have shape (T, d) or (B, T, d), got {x.shape}")
    g = np.asarray(target, dtype=np.float64).ravel()
    if g.shape != (x.shape[2],):
        raise MetricsError(f"target must have {x.shape[2]} entries, got {g.shape}")
    if not (np.isfinite(tolerance) and tolerance > 0):
        raise MetricsError(f"tolerance must be a finite number > 0, got {tolerance!r}")
    inside = np.linalg.norm(x - g, axis=2) <= tolerance  # (B, T); NaN rows count as outside
    first = np.where(inside.any(axis=1), np.argmax(inside, axis=1), -1).astype(np.int64)
    return int(first[0]) if single else first


def path_length(trajectory: ArrayLike) -> float:
    """Σ_t ‖x_{t+1} − x_t‖ of a trajectory (T, d) (length units)."""
    x = _curve("trajectory", trajectory)
    return float(np.sum(np.linalg.norm(np.diff(x, axis=0), axis=1)))


__all__ = [
    "MAX_DP_CELLS",
    "SpuriousAttractors",
    "TrajectoryErrors",
    "arrival_index",
    "compare_trajectories",
    "convergence_fraction",
    "dtw_distance",
    "frechet_distance",
    "padded_box",
    "padded_grid",
    "path_length",
    "quadrilateral_areas",
    "spurious_attractors",
    "swept_error_area",
    "unit_vector_mse",
    "velocity_rmse",
]
