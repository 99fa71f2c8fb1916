"""The LASA metrics as the learned-dynamical-system literature prints them.

:mod:`~lyapunov_policy.evaluation.metrics` is the library's own set (DTW normalised by the
alignment path's length, a swept area that adds both lobes of a self-crossing quadrilateral);
this module holds the definitions that other papers report, so that a table can sit beside
theirs (``docs/metrics.md#standard-lasa-definitions``):

* :func:`dtw_per_sample`: the sum of the Euclidean costs along the optimal DTW alignment
  divided by N, the demonstration's number of samples (the ``similaritymeasures.dtw`` sum of
  the Euclideanizing-Flows and CONDOR evaluations, divided by N);
* :func:`clfdm_swept_area`: the swept error area of CLF-DM (Khansari-Zadeh & Billard 2014,
  eq. 36): the sum over time steps of the shoelace area of the tetragon
  r_n → r_{n+1} → d_{n+1} → d_n, a crossing between two samples giving the *difference* of
  its lobes, as a plain polygon-area routine returns it;
* :func:`euler_rollouts`: the reproduction protocol: one explicit-Euler rollout per
  demonstration from its first point, at its own time step, for exactly its N samples.

Fréchet distance, velocity RMSE and unit-vector MSE are the same as in ``metrics``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.errors import MetricsError
from lyapunov_policy.evaluation.metrics import _curve, _pad_to, dtw_distance, frechet_distance
from lyapunov_policy.policy.checks import FloatArray


def dtw_per_sample(rollout: ArrayLike, demo: ArrayLike) -> float:
    """Σ_{(i,j)∈P*} ‖r_i − d_j‖ / N: the optimal DTW alignment cost (Euclidean point costs)
    between ``rollout`` (T, d) and ``demo`` (N, d), divided by N = len(demo). Length units."""
    d = _curve("demo", demo)
    return dtw_distance(rollout, d, normalize="none") / len(d)


def clfdm_swept_area(rollout: ArrayLike, demo: ArrayLike) -> float:
    """CLF-DM's swept error area between time-aligned 2D curves ``rollout`` (T, 2) and
    ``demo`` (N, 2): Σ_{n=0}^{L−2} |shoelace(r_n, r_{n+1}, d_{n+1}, d_n)| / 2.

    The shorter curve is padded with its last point to L = max(T, N) (the standard protocol
    rolls out exactly N points, so nothing is padded there). A tetragon whose sides cross
    (the curves cross between two samples) gets the absolute *signed* area, i.e. the
    difference of its two lobes, as a polygon-area routine returns it (the library's
    :func:`~lyapunov_policy.evaluation.metrics.swept_error_area` adds them). Units length².
    """
    r = _curve("rollout", rollout)
    d = _curve("demo", demo)
    if r.shape[1] != 2 or d.shape[1] != 2:
        raise MetricsError(
            f"clfdm_swept_area is 2D only, got rollout (.., {r.shape[1]}) and demo "
            f"(.., {d.shape[1]})"
        )
    n = max(len(r), len(d))
    r, d = _pad_to(r, n), _pad_to(d, n)
    quad = np.stack([r[:-1], r[1:], d[1:], d[:-1]], axis=1)  # (L−1, 4, 2)
    nxt = np.roll(quad, -1, axis=1)
    twice = np.sum(quad[..., 0] * nxt[..., 1] - quad[..., 1] * nxt[..., 0], axis=1)  # (L−1,)
    return float(0.5 * np.sum(np.abs(twice)))


def standard_errors(rollout: ArrayLike, demo: ArrayLike) -> dict[str, float]:
    """The three curve metrics of the standard table for one rollout/demonstration pair:
    ``dtw_n`` (:func:`dtw_per_sample`), ``swept_area`` (:func:`clfdm_swept_area`, NaN unless
    2D) and ``frechet`` (discrete Fréchet)."""
    r, d = _curve("rollout", rollout), _curve("demo", demo)
    return {
        "dtw_n": dtw_per_sample(r, d),
        "swept_area": clfdm_swept_area(r, d) if d.shape[1] == 2 == r.shape[1] else float("nan"),
        "frechet": frechet_distance(r, d),
    }


def euler_rollouts(
    velocity: Callable[[FloatArray], FloatArray],
    starts: ArrayLike,
    dts: Sequence[float],
    lengths: Sequence[int],
) -> list[FloatArray]:
    """Explicit-Euler rollouts x_{n+1} = x_n + dt_k · velocity(x_n), one per start (K, d),
    start k at its own step ``dts[k]`` (s) for exactly ``lengths[k]`` points (the start
    included), all integrated as one batch. ``velocity`` maps (B, d) to (B, d). Returns the
    (lengths[k], d) curves; a non-finite velocity raises :class:`MetricsError`."""
    x = _curve("starts", starts).copy()
    k = len(x)
    dt = np.asarray(dts, dtype=np.float64).reshape(-1)
    n = np.asarray(lengths, dtype=np.int64).reshape(-1)
    if dt.shape != (k,) or n.shape != (k,):
        raise MetricsError(f"euler_rollouts: need one dt and one length per start ({k})")
    if not (np.all(np.isfinite(dt)) and np.all(dt > 0) and np.all(n >= 1)):
        raise MetricsError("euler_rollouts: every dt must be > 0 and every length >= 1")
    out = np.empty((k, int(n.max()), x.shape[1]))
    out[:, 0] = x
    for t in range(1, int(n.max())):
        v = np.asarray(velocity(x), dtype=np.float64)
        if not np.all(np.isfinite(v)):
            raise MetricsError(f"euler_rollouts: the velocity is not finite at step {t}")
        x = x + dt[:, None] * v
        out[:, t] = x
    return [out[i, : int(n[i])] for i in range(k)]


__all__ = [
    "clfdm_swept_area",
    "dtw_per_sample",
    "euler_rollouts",
    "standard_errors",
]
