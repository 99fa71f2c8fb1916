"""The link guard: keeps an arm's links off the obstacles while it tracks a task-space policy.

The obstacle module modulates the payload's velocity only (as in the paper); the links are the
tracker's job (docs/shelf.md#how-the-tracker-gets-through-a-free-yaw-joint-clamping-the-link-guard).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.arm.clearance import RobotClearance
from lyapunov_policy.arm.robot import FloatArray, RobotModel
from lyapunov_policy.errors import SimulationError
from lyapunov_policy.scene.scene import Scene


class LinkGuard:
    """Keeps the arm's links off the obstacles while it tracks a task-space policy.

    Each step, every (link, obstacle) pair whose axis-aligned bounds come within
    ``activation`` (m) gets its exact signed distance d, normal n and witness point p from coal
    (:meth:`~lyapunov_policy.arm.clearance.RobotClearance.contacts`), and the joint step Δq
    must satisfy the velocity damper of Faverjon & Tournassoud (1987), linearised:
    nᵀ J_p(q) Δq ≥ −ξ (d − d_s) — a link may close at most the share ξ (``gain``) of its gap
    to d_s (``distance``, m) per step, and moves away when it is closer than d_s. A step that
    breaks a constraint is corrected by the smallest joint change that meets the violated ones
    (a min-norm projection, repeated while new ones break); the payload then lags its via point
    and the policy carries on from where it is. Pairs of a link with one of ``own`` obstacles
    (the robot's own base box) are not guarded, as the simulator does not count them.
    Raises :class:`~lyapunov_policy.errors.SimulationError` unless
    0 <= distance < activation and 0 < gain <= 1.
    """

    def __init__(
        self,
        robot: RobotModel,
        scene: Scene,
        distance: float = 0.002,
        activation: float = 0.02,
        gain: float = 0.5,
        own: Sequence[str] = ("robot_base",),
    ) -> None:
        if not (0.0 <= distance < activation and 0.0 < gain <= 1.0):
            raise SimulationError(
                f"link guard needs 0 <= distance < activation and 0 < gain <= 1, got "
                f"distance={distance}, activation={activation}, gain={gain}"
            )
        self.robot, self.distance, self.activation, self.gain = robot, distance, activation, gain
        self.clearance = RobotClearance(robot, scene, own)
        self.keep = np.array(
            [j for j, o in enumerate(scene.obstacles) if o.name not in set(own)], dtype=np.intp
        )  # (J,) the guarded obstacles, indices into scene.obstacles
        w = [scene.obstacles[j].hull.world_vertices for j in self.keep]
        self.lo = np.array([v.min(axis=0) for v in w]).reshape(-1, 3)  # (J, 3)
        self.hi = np.array([v.max(axis=0) for v in w]).reshape(-1, 3)

    def __call__(self, q: FloatArray, dq: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
        """The joint steps dq (B, n) from q (B, n), corrected to meet every link's damper, and
        (B,) which of them the guard changed."""
        r, n = self.robot, self.robot.n_joints
        changed = np.zeros(len(q), dtype=bool)
        if len(self.keep) == 0 or len(q) == 0:
            return dq, changed
        tf = r.forward_kinematics(q)  # (B, n+1, 4, 4)
        near = self._near(q, tf)  # (B, n, J)
        runs = np.flatnonzero(near.any(axis=(1, 2)))
        if runs.size == 0:
            return dq, changed
        out = dq.copy()
        axes = np.zeros((len(q), n, 3))  # joint axes (world) of the runs near an obstacle
        for m in range(n):
            axes[runs, m] = tf[runs, m + 1, :3, :3] @ r.joints[m].axis
        for b in runs:
            rows, bounds = self._dampers(tf, axes, int(b), near[b])
            if rows:
                out[b], changed[b] = _project(out[b], np.array(rows), np.array(bounds))
        return out, changed

    def _near(self, q: FloatArray, tf: FloatArray) -> NDArray[np.bool_]:
        """(B, n, J) the (link, guarded obstacle) pairs whose bounding boxes come within
        ``activation`` (a lower bound on their distance)."""
        n = self.robot.n_joints
        verts = self.robot.link_vertices(q, tf)[1 : n + 1]  # links 1..n, each (B, v, 3)
        lo = np.stack([v.min(axis=1) for v in verts], 1)  # (B, n, 3)
        hi = np.stack([v.max(axis=1) for v in verts], 1)
        gap = np.maximum(
            np.maximum(self.lo[None, None] - hi[:, :, None], lo[:, :, None] - self.hi[None, None]),
            0.0,
        )  # (B, n, J, 3)
        return np.linalg.norm(gap, axis=3) < self.activation

    def _dampers(
        self, tf: FloatArray, axes: FloatArray, b: int, near: NDArray[np.bool_]
    ) -> tuple[list[FloatArray], list[float]]:
        """The damper rows a (n,) and bounds β of run b (a·Δq ≥ β), one per (link, obstacle)
        pair of ``near`` (n, J) closer than ``activation``; transforms ``tf`` (B, n+1, 4, 4),
        joint axes ``axes`` (B, n, 3) in the world."""
        n = self.robot.n_joints
        ks, js = np.nonzero(near)
        found = self.clearance.contacts(tf, (np.full(len(ks), b), ks, self.keep[js]))
        rows, bounds = [], []
        for k, c in zip(ks, found, strict=True):
            if c.distance >= self.activation:
                continue
            # n · (velocity of the witness point): joint m moves it by z_m × (p − o_m).
            lever = c.point_a - tf[b, 1 : k + 2, :3, 3]  # (k+1, 3)
            row = np.zeros(n)
            row[: k + 1] = np.einsum("mi,mi->m", axes[b, : k + 1], np.cross(lever, c.normal))
            rows.append(row)
            bounds.append(-self.gain * (c.distance - self.distance))
        return rows, bounds


def _project(step: FloatArray, a: FloatArray, beta: FloatArray) -> tuple[FloatArray, bool]:
    """The smallest change of ``step`` (n,) that meets a·step ≥ β (rows a (m, n), β (m,)) on the
    rows it breaks, repeated while newly broken rows join them; and whether it changed."""
    active = a @ step < beta - 1e-12
    changed = bool(active.any())
    for _ in range(len(a)):
        if not active.any():
            break
        av = a[active]
        step = step + av.T @ np.linalg.solve(
            av @ av.T + 1e-12 * np.eye(len(av)), beta[active] - av @ step
        )
        active |= a @ step < beta - 1e-9
    return step, changed


__all__ = ["LinkGuard"]
