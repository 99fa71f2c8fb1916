"""The link guard: keeps an arm's links off the obstacles while it tracks a task-space policy.

The obstacle module modulates the payload's velocity only (as in the paper); the links are the
tracker's job (docs/shelf.md#how-the-tracker-gets-through-a-free-yaw-joint-clamping-the-link-guard).
With moving obstacles (:meth:`LinkGuard.set_states`) the guard works relative to each
obstacle's motion, as the payload's modulation does (docs/modulation.md#moving-obstacles).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.arm.clearance import RobotClearance
from lyapunov_policy.arm.robot import FloatArray, RobotModel
from lyapunov_policy.errors import SimulationError
from lyapunov_policy.scene.geometry import Contact, ConvexHull, signed_distance
from lyapunov_policy.scene.motion import ObstacleStates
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

    Moving obstacles (:meth:`set_states`: their poses and velocities at the start of the step,
    and the step's duration dt): the damper holds relative to the obstacle's motion,
    nᵀ J_p(q) Δq ≥ −ξ (d − d_s) + dt · nᵀ v_o, with v_o the velocity of the obstacle's
    witness point (rotation included): the gap closes by at most the share ξ of what is left,
    whoever moves; an obstacle coming at a link makes it give way. Each moving obstacle's
    activation grows by the distance it travels in 1/ξ steps (its fastest point), so a link
    sees it coming before the damper binds. Among moving obstacles the payload is guarded too,
    against every guarded obstacle: its via point comes from the modulation, but the links
    giving way and the IK's tracking error move it off that point, and a box that the
    modulation lets come to within a fraction of a millimetre (docs/modulation.md) would touch
    it. Without :meth:`set_states` (or with every obstacle at home and at rest) the guard is
    the static one, bit for bit.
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
        self.lo = np.array([v.min(axis=0) for v in w]).reshape(-1, 3)  # (J, 3) at home
        self.hi = np.array([v.max(axis=0) for v in w]).reshape(-1, 3)
        self.scene = scene
        self._home = [scene.obstacles[j].hull for j in self.keep]
        self._radius = np.array(  # (J,) each guarded obstacle's extent about its pivot, m
            [
                np.linalg.norm(v - scene.obstacles[j].pivot, axis=1).max()
                for v, j in zip(w, self.keep, strict=True)
            ]
        )
        self._moved: _Moved | None = None  # None: every obstacle at home, at rest

    def set_states(self, states: ObstacleStates | None, dt: float = 0.0) -> None:
        """Guard the next steps, each ``dt`` (s) long, against the obstacles at ``states``
        (every obstacle of the scene, in scene order: poses and velocities at the step's
        start, :meth:`~lyapunov_policy.scene.scene.Scene.obstacle_states`); None puts them
        back home, at rest. Raises :class:`SimulationError` for states of another number of
        obstacles or dimension, a negative or non-finite dt, or non-finite states."""
        if states is None:
            self._moved = None
            return
        j_all = len(self.scene.obstacles)
        if states.rotations.shape != (j_all, 3, 3) or states.linear.shape != (j_all, 3):
            raise SimulationError(
                f"link guard: states for {j_all} obstacles in 3D expected (scene "
                f"{self.scene.name!r}), got rotations {states.rotations.shape}"
            )
        if not (np.isfinite(dt) and dt >= 0.0):
            raise SimulationError(f"link guard: dt must be finite and >= 0, got {dt}")
        arrays = (states.rotations, states.translations, states.linear, states.angular)
        if not all(np.isfinite(a).all() for a in arrays):
            bad = next(
                self.scene.obstacles[j].name
                for j in range(j_all)
                if not all(np.isfinite(a[j]).all() for a in arrays)
            )
            raise SimulationError(f"link guard: obstacle {bad!r}: its state is not finite")
        k = self.keep
        rot, trans = states.rotations[k], states.translations[k]
        home = np.all(rot == np.eye(3), axis=(1, 2)) & np.all(trans == 0.0, axis=1)
        if home.all() and states.still:
            self._moved = None  # the static guard, bit for bit
            return
        hulls = [
            h if at_home else h.at(trans[i], rot[i])
            for i, (h, at_home) in enumerate(zip(self._home, home, strict=True))
        ]
        w = [h.world_vertices for h in hulls]
        speed = (
            np.linalg.norm(states.linear[k], axis=1)
            + np.linalg.norm(states.angular[k], axis=1) * self._radius
        )  # (J,) fastest material point, m/s
        self._moved = _Moved(
            hulls,
            np.array([v.min(axis=0) for v in w]).reshape(-1, 3),
            np.array([v.max(axis=0) for v in w]).reshape(-1, 3),
            self.activation + speed * dt / self.gain,
            states.pivots[k],
            states.linear[k] * dt,
            states.angular[k] * dt,
        )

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
        ``activation`` (a lower bound on their distance); (B, n + 1, J) with the payload last
        among moving obstacles."""
        n = self.robot.n_joints
        mv = self._moved
        hulls = n if mv is None else n + 1  # among moving obstacles the payload too
        verts = self.robot.link_vertices(q, tf)[1 : hulls + 1]  # links 1..n, each (B, v, 3)
        lo = np.stack([v.min(axis=1) for v in verts], 1)  # (B, n, 3)
        hi = np.stack([v.max(axis=1) for v in verts], 1)
        o_lo, o_hi = (self.lo, self.hi) if mv is None else (mv.lo, mv.hi)
        gap = np.maximum(
            np.maximum(o_lo[None, None] - hi[:, :, None], lo[:, :, None] - o_hi[None, None]),
            0.0,
        )  # (B, n, J, 3)
        if mv is None:
            return np.linalg.norm(gap, axis=3) < self.activation
        return np.linalg.norm(gap, axis=3) < mv.activation[None, None]

    def _dampers(
        self, tf: FloatArray, axes: FloatArray, b: int, near: NDArray[np.bool_]
    ) -> tuple[list[FloatArray], list[float]]:
        """The damper rows a (n,) and bounds β of run b (a·Δq ≥ β), one per (link, obstacle)
        pair of ``near`` (n, J) closer than ``activation``; transforms ``tf`` (B, n+1, 4, 4),
        joint axes ``axes`` (B, n, 3) in the world."""
        n = self.robot.n_joints
        ks, js = np.nonzero(near)
        mv = self._moved
        if mv is None:
            found = self.clearance.contacts(tf, (np.full(len(ks), b), ks, self.keep[js]))
        else:
            found = self._moved_contacts(tf[b], ks, js, mv)
        rows, bounds = [], []
        for k, j, c in zip(ks, js, found, strict=True):
            if c.distance >= (self.activation if mv is None else mv.activation[j]):
                continue
            # n · (velocity of the witness point): joint m moves it by z_m × (p − o_m).
            lever = c.point_a - tf[b, 1 : k + 2, :3, 3]  # (k+1, 3)
            row = np.zeros(n)
            row[: k + 1] = np.einsum("mi,mi->m", axes[b, : k + 1], np.cross(lever, c.normal))
            rows.append(row)
            bound = -self.gain * (c.distance - self.distance)
            if mv is not None:  # the obstacle's own step at its witness point, along n
                step = mv.travel[j] + np.cross(mv.turn[j], c.point_b - mv.pivots[j])
                bound += float(c.normal @ step)
            bounds.append(bound)
        return rows, bounds

    def _moved_contacts(
        self, tf: FloatArray, ks: NDArray[np.intp], js: NDArray[np.intp], mv: _Moved
    ) -> list[Contact]:
        """coal contacts of links ``ks`` (at transforms ``tf`` (n+1, 4, 4) of one run) with the
        guarded obstacles ``js`` at their current poses."""
        cl = self.clearance
        out = []
        for k, j in zip(ks, js, strict=True):
            t = tf[cl.frames[k]]
            out.append(signed_distance(cl.hulls[k].at(t[:3, 3], t[:3, :3]), mv.hulls[j]))
        return out


class _Moved(NamedTuple):
    """The guarded obstacles (J of them) away from home or moving (:meth:`LinkGuard.set_states`)."""

    hulls: list[ConvexHull]  # placed at their current poses
    lo: FloatArray  # (J, 3) their bounding boxes, m
    hi: FloatArray  # (J, 3)
    activation: FloatArray  # (J,) m, grown by each obstacle's travel in 1/gain steps
    pivots: FloatArray  # (J, 3) current pivots, m
    travel: FloatArray  # (J, 3) the pivots' displacement over one step, m
    turn: FloatArray  # (J, 3) rotation vector over one step (world axes), rad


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
