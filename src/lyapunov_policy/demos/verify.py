"""Verification of a planned trajectory, independent of the optimizer's hyperplanes.

:func:`verify_trajectory` uses a different code path than the optimizer's constraints: coal's
GJK/EPA signed distance between the placed robot hull and every obstacle at every via point and
at sub-samples of every segment (≥ d_safe − :data:`VERIFY_TOL`), plus the limits, the velocities
and the end point. A solve that IPOPT reports as successful but that fails verification is a
failure (:see docs/trajopt.md#verification).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.scene.geometry import signed_distance
from lyapunov_policy.scene.scene import Scene

FloatArray = NDArray[np.float64]

#: Verification tolerance on the signed distance, m.
VERIFY_TOL = 1e-6


@dataclass(frozen=True)
class Verification:
    """Outcome of :func:`verify_trajectory` (coal signed distances, limits, end points)."""

    ok: bool
    min_distance: float  # m, smallest coal signed distance found (inf: no obstacles)
    queries: int  # coal distance queries made
    message: str = ""  # what failed ("" when ok)


def verify_trajectory(
    scene: Scene,
    positions: ArrayLike,
    velocities: ArrayLike | None = None,
    dt: float | None = None,
    samples_per_segment: int = 8,
    tol: float = VERIFY_TOL,
) -> Verification:
    """Check a trajectory ``positions`` (N+1, d) against ``scene`` with coal.

    * clearance: the coal signed distance between the robot hull placed at every via point and
      every obstacle hull, and at ``samples_per_segment`` evenly spaced interior points of every
      segment, is ≥ d_safe − ``tol``. A segment whose end-point distances to an obstacle are both
      ≥ d_safe + half its length is certified without sub-samples: sd is 1-Lipschitz in the
      translation, so sd ≥ (sd(x[n]) + sd(x[n+1]) − length)/2 ≥ d_safe all along it;
    * the positions lie in [lower, upper] (± ``tol``), the velocities (N+1, d) respect the
      per-axis limit (relative ``tol``) and equal (x[n+1] − x[n])/dt, the last row is 0;
    * the last position is the goal (within ``tol``).
    """
    x = np.asarray(positions, dtype=np.float64)
    d = scene.dimension
    if x.ndim != 2 or x.shape[1] != d or len(x) < 2:
        return Verification(False, -np.inf, 0, f"positions have shape {x.shape}, need (N+1, {d})")
    if not np.all(np.isfinite(x)):
        return Verification(False, -np.inf, 0, "positions contain NaN or infinite values")
    problems = _path_problems(scene, x, tol)
    if velocities is not None:
        problems += _velocity_problems(scene, x, np.asarray(velocities, dtype=np.float64), dt, tol)
    min_d, queries = np.inf, 0
    if scene.obstacles:
        min_d, queries = _min_clearance(scene, x, samples_per_segment)
        if min_d < scene.safety_distance - tol:
            problems.append(
                f"clearance {min_d:.4g} m < d_safe = {scene.safety_distance} m (coal, via points "
                "and segment sub-samples)"
            )
    return Verification(not problems, min_d, queries, "; ".join(problems))


def _path_problems(scene: Scene, x: FloatArray, tol: float) -> list[str]:
    """End point off the goal, via points outside the limits."""
    problems: list[str] = []
    err = float(np.linalg.norm(x[-1] - scene.goal))
    if err > tol:
        problems.append(f"ends {err:.3g} m from the goal")
    out = ~scene.within_limits(x, tol=tol)
    if out.any():
        problems.append(
            f"via point {int(np.argmax(out))} {x[out][0].tolist()} is outside the limits"
        )
    return problems


def _velocity_problems(
    scene: Scene, x: FloatArray, v: FloatArray, dt: float | None, tol: float
) -> list[str]:
    """Velocities (N+1, d) of the wrong shape, over the limit, not 0 at the goal, or not the
    finite differences of the positions (when ``dt`` is given)."""
    if v.shape != x.shape:
        return [f"velocities have shape {v.shape}, positions {x.shape}"]
    problems: list[str] = []
    fast = np.abs(v) > scene.velocity_limit * (1 + tol) + tol
    if fast.any():
        n = int(np.argwhere(fast)[0][0])
        problems.append(f"velocity {v[n].tolist()} at step {n} exceeds the limit")
    if np.any(v[-1] != 0):
        problems.append("the last velocity (at the goal) is not 0")
    if dt is not None:
        fd = np.diff(x, axis=0) / dt
        gap = float(np.max(np.abs(fd - v[:-1]))) if len(fd) else 0.0
        if gap > tol * max(1.0, float(np.max(np.abs(v)))):
            problems.append(f"velocities differ from (x[n+1] − x[n])/dt by {gap:.3g}")
    return problems


def _min_clearance(scene: Scene, x: FloatArray, samples_per_segment: int) -> tuple[float, int]:
    """Smallest coal signed distance (m) over the via points and the needed segment
    sub-samples, and the number of coal queries made."""
    robot = scene.robot
    hulls = scene.obstacle_hulls
    ends = np.empty((len(x), len(hulls)))  # (N+1, J) m
    for n, xn in enumerate(x):
        placed = robot.at(xn)
        for j, obs in enumerate(hulls):
            ends[n, j] = signed_distance(placed, obs).distance
    queries = ends.size
    min_d = float(ends.min())
    seg_len = np.linalg.norm(np.diff(x, axis=0), axis=1)  # (N,)
    need = np.minimum(ends[:-1], ends[1:]) < scene.safety_distance + 0.5 * seg_len[:, None]
    t = np.arange(1, samples_per_segment + 1) / (samples_per_segment + 1)
    for n, j in np.argwhere(need):
        obs = hulls[j]
        for tk in t:
            dist = signed_distance(robot.at(x[n] + tk * (x[n + 1] - x[n])), obs).distance
            queries += 1
            min_d = min(min_d, dist)
    return min_d, queries


__all__ = ["VERIFY_TOL", "Verification", "verify_trajectory"]
