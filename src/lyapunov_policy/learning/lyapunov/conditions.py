"""The optional workspace conditions of training, off the demonstrations.

Eq. 13 says nothing away from the data, and V can have local minima there (spurious
attractors of the policy). Two optional conditions rule them out: the guide condition
(``guide_points`` > 0: on fresh random points of the workspace, V must decrease along a field
that leads onto the nearest demonstration and along it to the goal, :class:`Guide`) and the
older radial condition (``workspace_points`` > 0, fixed points of :func:`workspace_points`, V
increasing along rays from the goal). How training uses them: :func:`~.fit.fit_lyapunov`.
"""

from __future__ import annotations

import warnings

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.errors import TrainingError
from lyapunov_policy.learning.lyapunov.pairs import (
    GOAL_RADIUS,
    TINY,
    PairData,
    extent_box,
    prepare_pairs,
)
from lyapunov_policy.learning.lyapunov.settings import Box, LyapunovSettings
from lyapunov_policy.learning.lyapunov.weights import FloatArray


def _padded_box(
    demos: Demonstrations, box: Box | None, pad: float, name: str
) -> tuple[FloatArray, FloatArray]:
    """``box`` as corners (d,) m, or (None) the data ∪ goal box grown by ``pad`` × its largest
    extent on every side; a box of another dimension raises :class:`TrainingError`."""
    d = demos.dimension
    if box is not None:
        lo = np.asarray(box[0], dtype=np.float64)
        hi = np.asarray(box[1], dtype=np.float64)
        if lo.shape != (d,) or hi.shape != (d,):
            raise TrainingError(f"{name} has {lo.size}-D corners but the demonstrations are {d}D")
        return lo, hi
    lo = np.minimum(demos.positions.min(axis=0), demos.goal)
    hi = np.maximum(demos.positions.max(axis=0), demos.goal)
    grow = pad * max(float(np.max(hi - lo)), TINY)
    return lo - grow, hi + grow


def workspace_points(demos: Demonstrations, settings: LyapunovSettings) -> FloatArray:
    """The fixed points (N, d) in m where training enforces the workspace condition.

    N = ``settings.workspace_points`` points of a scrambled Sobol sequence (seed 0, so the same
    settings and data always give the same points) over ``settings.workspace_box`` or, when
    that is None, the box of the demonstrations and the goal grown by ``workspace_pad`` × its
    largest extent on every side; points within 1e-9 × s of the goal are dropped (the
    condition is void there). N = 0 gives a (0, d) array.
    """
    from scipy.stats import qmc

    ws = settings.workspace
    d = demos.dimension
    n = int(ws.points)
    if n == 0:
        return np.zeros((0, d))
    lo, hi = _padded_box(demos, ws.box, ws.pad, "workspace_box")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Sobol balance warning for N not a power of 2
        unit = qmc.Sobol(d, scramble=True, seed=0).random(n)  # (N, d) in [0, 1)
    x = lo + unit * (hi - lo)
    scale = max(float(np.max(hi - lo)), TINY)
    return x[np.linalg.norm(x - demos.goal, axis=1) > GOAL_RADIUS * scale]


def guide_box(demos: Demonstrations, settings: LyapunovSettings) -> tuple[FloatArray, FloatArray]:
    """Lower and upper corners (d,) m of the box the guide points are drawn from:
    ``settings.guide_box``, or the box of the demonstrations and the goal grown by
    ``guide_pad`` × its largest extent on every side."""
    return _padded_box(demos, settings.guide.box, settings.guide.pad, "guide_box")


class Guide:
    """The guide field of the workspace condition, in normalised coordinates.

    For a point u, the guide is the unit vector from u to the point ``lookahead`` (normalised
    arc length) further along the demonstration point nearest to u (capped at the
    demonstration's end, the goal). Following it from anywhere leads onto a demonstration and
    along it to the goal, so a V that decreases along it has no local minimum but the goal.
    """

    def __init__(
        self, data: PairData, lower: FloatArray, upper: FloatArray, lookahead: float
    ) -> None:
        self.points = data.u  # (M, d)
        ahead = np.empty(len(data.u), dtype=np.int64)
        for off, n in zip(data.offsets, data.lengths, strict=True):
            seg = np.linalg.norm(np.diff(data.u[off : off + n], axis=0), axis=1)
            arc = np.concatenate([[0.0], np.cumsum(seg)])  # (n,)
            j = np.searchsorted(arc, arc + lookahead, side="left")
            ahead[off : off + n] = off + np.minimum(j, n - 1)
        self.targets = data.u[ahead]  # (M, d) the lookahead point of every demonstration point
        self.lower, self.upper = lower, upper  # (d,) normalised box

    def directions(self, u: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
        """Unit guide directions (n, d) at normalised points u (n, d) and a mask (n,) of the
        points where it is defined (not at their target: there the direction is 0)."""
        d2 = (
            np.einsum("ij,ij->i", u, u)[:, None]
            - 2.0 * u @ self.points.T
            + np.einsum("ij,ij->i", self.points, self.points)[None, :]
        )  # (n, M) squared distances
        target = self.targets[np.argmin(d2, axis=1)] - u  # (n, d)
        norm = np.linalg.norm(target, axis=1)
        ok = norm > GOAL_RADIUS
        return np.divide(target, norm[:, None], out=np.zeros_like(target), where=ok[:, None]), ok

    def sample(self, rng: np.random.Generator, n: int) -> tuple[FloatArray, FloatArray]:
        """n uniform points u (n', d) of the box (n' <= n: points at their target dropped) and
        their unit guide directions (n', d)."""
        d = self.points.shape[1]
        u = self.lower + rng.random((n, d)) * (self.upper - self.lower)  # (n, d)
        g, ok = self.directions(u)
        return u[ok], g[ok]


def guide_field(
    demos: Demonstrations, x: ArrayLike, settings: LyapunovSettings | None = None
) -> FloatArray:
    """The guide directions g(x) (B, d) of the guide condition at positions x (B, d) m.

    g(x) is the unit vector from x to the point ``settings.guide_lookahead`` × s further along
    the demonstration that holds the demonstration point nearest to x (its end at most; s the
    normalisation length of :func:`~.fit.fit_lyapunov`); 0 where x is that point.
    """
    s = settings if settings is not None else LyapunovSettings()
    xx = np.asarray(x, dtype=np.float64)
    if xx.ndim != 2 or xx.shape[1] != demos.dimension:
        raise ValueError(f"expected positions (B, {demos.dimension}), got {xx.shape}")
    lo, hi, _ = extent_box(demos)
    scale = float(np.max(hi - lo)) or 1.0
    data = prepare_pairs(demos, demos.goal, scale)
    zero = np.zeros(demos.dimension)
    guide = Guide(data, zero, zero, s.guide.lookahead)
    g, _ = guide.directions((xx - demos.goal) / scale)
    return g
