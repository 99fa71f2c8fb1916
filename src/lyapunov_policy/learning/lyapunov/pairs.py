"""The training pairs of eq. 13: consecutive points of every demonstration, normalised.

Also the checks on the demonstrations, the box they (and their scene) span, which sets the
normalisation length s, and the mini-batches of whole demonstrations that training draws.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.errors import DatasetError
from lyapunov_policy.learning.lyapunov.weights import FloatArray

#: A pair whose start lies within this normalised distance of the goal takes no constraint.
GOAL_RADIUS = 1e-9
TINY = 1e-30


@dataclass
class PairData:
    """The training pairs of a dataset, normalised (see :func:`prepare_pairs`)."""

    u: FloatArray  # (M, d) normalised positions
    pair_row: NDArray[np.int64]  # (P,) row of x_n (x_{n+1} is the next row)
    direction: FloatArray  # (P, d) unit demonstrated velocity (0 where dropped)
    direction_mask: NDArray[np.bool_]  # (P,) pairs in the direction term
    positivity_mask: NDArray[np.bool_]  # (P,) pairs with V(x_n) > 0
    decrease_mask: NDArray[np.bool_]  # (P,) pairs with the decrease constraint
    radius: FloatArray  # (P,) ‖u_n‖
    offsets: NDArray[np.int64]  # (K,) first row of each demonstration
    lengths: NDArray[np.int64]  # (K,)
    counts: dict[str, int] = field(default_factory=dict)


def extent_box(demos: Demonstrations) -> tuple[FloatArray, FloatArray, Any]:
    """Lower and upper corners (d,) m of the data ∪ goal (∪ scene limits) box, and the parsed
    scene of the demonstrations (None without one)."""
    lo = np.minimum(demos.positions.min(axis=0), demos.goal)
    hi = np.maximum(demos.positions.max(axis=0), demos.goal)
    scene = None
    if demos.scene.strip():
        from lyapunov_policy.scene.scene import parse_scene

        scene = parse_scene(demos.scene, where="<demonstrations scene>")
        if scene.dimension == demos.dimension:
            lo = np.minimum(lo, scene.lower)
            hi = np.maximum(hi, scene.upper)
    return lo, hi, scene


def check_demos(demos: Demonstrations, end_tolerance: float, scale: float) -> None:
    """Raise :class:`DatasetError` for non-finite data, fewer than two points, or
    demonstrations that end farther than ``end_tolerance`` × ``scale`` (m) from the goal
    (no end check when ``end_tolerance`` is inf)."""
    for name, arr in (("positions", demos.positions), ("velocities", demos.velocities)):
        if not np.all(np.isfinite(arr)):
            row = int(np.argwhere(~np.isfinite(arr))[0][0])
            raise DatasetError(f"{name} contain NaN or infinite values (first at row {row})")
    if demos.positions.shape[0] < 2:
        raise DatasetError("need at least one demonstration with two points")
    if math.isfinite(end_tolerance):
        demos.check_ends_at_goal(
            end_tolerance * scale,
            allowed=f"end_tolerance {end_tolerance} × scale {scale:.4g}; fix the data or pass "
            "end_tolerance=math.inf to train anyway",
        )


def prepare_pairs(
    demos: Demonstrations, goal: FloatArray, scale: float, goal_radius: float = 0.0
) -> PairData:
    """Normalise positions and classify the consecutive pairs of every demonstration.

    Dropped (and counted): zero-length velocities from the direction term; pairs that start at
    the goal (within 1e-9 × s, or within ``goal_radius``, in the units of the data) from both
    constraints (V = 0 there; inside a small ball demonstrations may overshoot and come back,
    which no V with its minimum at the goal allows); pairs with zero displacement from the
    decrease constraint (V(x) ≤ (1 − ε) V(x) is impossible). No usable pair raises
    :class:`DatasetError`.
    """
    u = (demos.positions - goal) / scale  # (M, d)
    offsets, lengths = demos.offsets, demos.lengths
    last = offsets + lengths - 1
    mask = np.ones(len(u), dtype=bool)
    mask[last] = False
    pair_row = np.flatnonzero(mask).astype(np.int64)
    vel = demos.velocities[pair_row]
    speed = np.linalg.norm(vel, axis=1)
    top = float(speed.max()) if speed.size else 0.0
    direction_mask = speed > 1e-12 * max(top, TINY)
    direction = np.zeros_like(vel)
    direction[direction_mask] = vel[direction_mask] / speed[direction_mask, None]
    radius = np.linalg.norm(u[pair_row], axis=1)
    step = np.linalg.norm(u[pair_row + 1] - u[pair_row], axis=1)
    positivity_mask = (radius > GOAL_RADIUS) & (radius * scale > goal_radius)
    decrease_mask = positivity_mask & (step > GOAL_RADIUS)
    counts = {
        "pairs": int(pair_row.size),
        "dropped_zero_velocity": int((~direction_mask).sum()),
        "dropped_at_goal": int((~positivity_mask).sum()),
        "dropped_zero_displacement": int((positivity_mask & ~decrease_mask).sum()),
    }
    if not direction_mask.any():
        raise DatasetError(
            "no usable training pairs: every demonstrated velocity has zero length "
            f"({counts['pairs']} pairs)"
        )
    return PairData(
        u,
        pair_row,
        direction,
        direction_mask,
        positivity_mask,
        decrease_mask,
        radius,
        offsets,
        lengths,
        counts,
    )


def density_weights(data: PairData, radius: float, power: float) -> FloatArray:
    """Weights (P,) of the pairs' direction terms: (n̄ / n_p)^power, n_p the number of
    normalised training points u within ``radius`` of the pair's start (itself included),
    n̄ the mean of n over the pairs in the direction term; rescaled to mean 1 over those."""
    from scipy.spatial import cKDTree

    tree = cKDTree(data.u)
    n = tree.query_ball_point(data.u[data.pair_row], r=radius, return_length=True)
    w = (float(np.mean(n[data.direction_mask])) / np.maximum(n, 1).astype(np.float64)) ** power
    return w / float(np.mean(w[data.direction_mask]))


def batches(
    data: PairData, batch_size: int, rng: np.random.Generator
) -> Iterator[tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]]:
    """Mini-batches of whole demonstrations in a random order.

    Yields (rows (n_b,) into u, local index of x_n (p_b,) within rows, global pair ids (p_b,)).
    """
    order = rng.permutation(data.lengths.size)
    lengths = data.lengths[order]
    offsets = data.offsets[order]
    pair_offsets = data.offsets[order] - order  # demonstration k's pairs start at offset_k − k
    ends = np.cumsum(lengths)
    start = 0
    while start < order.size:
        base = ends[start - 1] if start > 0 else 0
        stop = int(np.searchsorted(ends, base + batch_size, side="left")) + 1
        stop = min(max(stop, start + 1), order.size)
        sel = slice(start, stop)
        ln, of, po = lengths[sel], offsets[sel], pair_offsets[sel]
        local_start = np.concatenate([[0], np.cumsum(ln)[:-1]])
        rows = np.concatenate([np.arange(o, o + n) for o, n in zip(of, ln, strict=True)])
        local = np.concatenate(
            [np.arange(s, s + n - 1) for s, n in zip(local_start, ln, strict=True)]
        )
        pairs = np.concatenate([np.arange(p, p + n - 1) for p, n in zip(po, ln, strict=True)])
        yield rows, local, pairs
        start = stop
