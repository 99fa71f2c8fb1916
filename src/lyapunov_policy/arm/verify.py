"""Verification of a joint trajectory of the arm: coal clearance at sub-samples of every
segment (screened by cheap lower bounds), joint limits and speeds, the goal, the orientation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.arm.clearance import RobotClearance
from lyapunov_policy.arm.nlp import Pair
from lyapunov_policy.arm.robot import FloatArray, RobotModel
from lyapunov_policy.demos.trajopt import VERIFY_TOL
from lyapunov_policy.scene.scene import Scene


@dataclass(frozen=True)
class ArmVerification:
    """Coal check of a joint trajectory (clearance at sub-samples, limits, speeds, goal)."""

    ok: bool
    min_distance: float  # m, smallest signed distance of any moving hull to any obstacle
    message: str = ""  # what failed ("" when ok)
    close_pairs: tuple[Pair, ...] = ()  # (segment, hull, obstacle) closer than d_safe


def verify_joints(
    clearance: RobotClearance, joints: ArrayLike, dt: float, samples: int
) -> ArmVerification:
    """Check a joint trajectory (N+1, n) of ``clearance``'s robot, dt in s: clearance
    ≥ d_safe − 1e-6 at every via point and at ``samples`` linear sub-samples of every segment,
    joint limits and speeds, the payload at the goal and at its held orientation.

    A (sample, hull, obstacle) pair whose cheap lower bound
    (:meth:`~lyapunov_policy.arm.clearance.RobotClearance.lower_bounds`) already clears
    d_safe needs no coal query; every other one gets coal's exact distance, and the
    smallest distance is found by querying in increasing order of the bounds until the next
    bound exceeds the smallest distance found (so ``min_distance`` is coal's).
    """
    q = np.asarray(joints, dtype=np.float64)
    msgs = _limit_failures(clearance.robot, clearance.scene, q, dt)
    m = samples + 1
    t = np.arange(m) / m
    steps = np.diff(q, axis=0)
    dense = (q[:-1, None, :] + t[None, :, None] * steps[:, None, :]).reshape(
        -1, clearance.robot.n_joints
    )
    dense = np.vstack([dense, q[-1]])
    limit = clearance.scene.safety_distance - VERIFY_TOL
    d, best = _screened_distances(clearance, dense, limit)
    seg = np.minimum(np.arange(len(dense)) // m, len(q) - 2)
    bad = np.nonzero(d < limit)
    close = sorted({(int(seg[i]), int(k), int(j)) for i, k, j in zip(*bad, strict=True)})
    if close:
        n, k, j = close[0]
        msgs.append(
            f"{len(close)} (segment, hull, obstacle) pairs closer than d_safe, first "
            f"{clearance.names[k]} / {clearance.scene.obstacles[j].name} on segment {n}"
        )
    return ArmVerification(not msgs, best, "; ".join(msgs), tuple(close))


def _limit_failures(robot: RobotModel, scene: Scene, q: FloatArray, dt: float) -> list[str]:
    """What a joint trajectory q (N+1, n) breaks besides clearance: joint limits and
    speeds, the goal, the held orientation (one message each)."""
    r = robot
    msgs = []
    if np.any(q < r.lower - 1e-7) or np.any(q > r.upper + 1e-7):
        msgs.append("joint limits exceeded")
    speed = np.abs(np.diff(q, axis=0)) / dt
    if np.any(speed > r.max_speed * (1 + 1e-6) + 1e-9):
        msgs.append(f"joint speed {float((speed / r.max_speed).max()):.3g}x the limit")
    miss = float(np.linalg.norm(r.payload_position(q[-1]) - scene.goal))
    if miss > 1e-5:
        msgs.append(f"payload ends {miss:.3g} m from the goal")
    held = r.hold_orientation
    if held and np.abs(r.flange(q)[:, :3, :3] - r.payload_rotation).max() > 1e-4:
        msgs.append("payload orientation not held")
    return msgs


def _screened_distances(
    hc: RobotClearance, dense: FloatArray, limit: float
) -> tuple[FloatArray, float]:
    """(distances (S, hulls, obstacles), their minimum) at the samples ``dense`` (S, n):
    coal wherever the lower bound is below ``limit`` or below the smallest distance found
    (+inf elsewhere), so the verdict and the minimum are coal's."""
    tf, verts, rot = hc.placements(dense)
    lb = hc.lower_bounds(verts, rot)  # (S, hulls, obstacles)
    d = np.full(lb.shape, np.inf)
    need = np.nonzero(lb < limit)
    d[need] = [c.distance for c in hc.contacts(tf, need)]
    best = float(d.min())
    # The smallest distance: a pair whose bound is below the best found so far may hold it.
    bound = np.where(np.isfinite(d), np.inf, lb).ravel()
    for i in np.argsort(bound, kind="stable"):
        if not bound[i] < best:
            break
        b, k, j = np.unravel_index(i, lb.shape)
        d[b, k, j] = hc.contacts(tf, ([b], [k], [j]))[0].distance
        best = min(best, float(d[b, k, j]))
    return d, best


__all__ = ["ArmVerification", "verify_joints"]
