"""One control cycle of the arm on a task-space policy, with the compiled policy step.

:class:`ArmControlCycle` is one step of :func:`~lyapunov_policy.arm.tracker.track` for one
run without the simulator: the payload velocity from a
:class:`~lyapunov_policy.deploy.fast.ControlStep` (policy and payload modulation, compiled),
the via point p + v·dt through the tracking IK iterations
(:func:`~lyapunov_policy.arm.ik.solve_ik`), the joint-speed limit and the
:class:`~lyapunov_policy.arm.guard.LinkGuard`, in the tracker's order and with its settings.
Compiled, the IK runs as :class:`~lyapunov_policy.deploy.fast_ik.FastIK` and the guard as
:class:`~lyapunov_policy.deploy.fast_guard.FastGuard` (their twins, pinned in
``tests/deploy/test_fast_arm.py``); ``compiled=False`` runs the library's path.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.arm.guard import LinkGuard
from lyapunov_policy.arm.ik import IKSettings, solve_ik
from lyapunov_policy.arm.robot import FloatArray, RobotModel
from lyapunov_policy.arm.tracker import TrackSettings
from lyapunov_policy.deploy.fast import ControlStep, Precision
from lyapunov_policy.deploy.fast_guard import FastGuard
from lyapunov_policy.deploy.fast_ik import FastIK
from lyapunov_policy.deploy.fast_jit import jit
from lyapunov_policy.errors import ExportError
from lyapunov_policy.policy import Policy
from lyapunov_policy.scene.scene import Scene


@jit()
def limit_joint_step(
    q: FloatArray,
    q_new: FloatArray,
    top: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    out: FloatArray,
) -> None:
    """q_new (n,) moved back toward q (n,) to the joint steps ``top`` (n,) rad and clipped to
    [lower, upper], into ``out`` (the tracker's ``_limit_joint_step`` for one row)."""
    n = q.shape[0]
    ratio = -np.inf
    for i in range(n):
        ratio = max(ratio, abs(q_new[i] - q[i]) / top[i])
    ratio = max(ratio, 1.0)
    for i in range(n):
        out[i] = min(max(q[i] + (q_new[i] - q[i]) / ratio, lower[i]), upper[i])


class ArmControlCycle:
    """``cycle(p (3,) m, q (n,) rad) -> q_new (n,) rad``: one tracking step of ``policy``.

    ``settings`` as for :func:`~lyapunov_policy.arm.tracker.track` (dt, IK iterations and
    damping, link guard); ``dtype`` and ``compiled`` as for :class:`ControlStep` (compiled,
    the IK and the link guard run compiled too; the IK falls back to ``solve_ik`` for a robot
    without a free yaw, see :meth:`FastIK.supports`). :attr:`last_velocity` holds the payload
    velocity (m/s) of the last call, :attr:`guarded` whether the guard changed its step.
    Construction compiles (or loads from numba's cache) every kernel. Not thread-safe."""

    def __init__(
        self,
        robot: RobotModel,
        scene: Scene,
        policy: Policy,
        settings: TrackSettings | None = None,
        dtype: Precision = "float64",
        compiled: bool | None = None,
    ) -> None:
        s = settings if settings is not None else TrackSettings()
        if s.ik != "builtin":
            raise ExportError(
                f"ArmControlCycle: TrackSettings.ik = {s.ik!r}; the compiled cycle runs the "
                "builtin IK law only. Use ik='builtin' here, or run the tracker "
                "(arm.tracker.track) for the mink/pink back ends"
            )
        self.robot, self.settings = robot, s
        self.dt = float(scene.evaluation.dt if s.dt is None else s.dt)
        self.step = ControlStep(policy, dtype, compiled)
        self.ik = IKSettings(damping=s.ik_damping, iterations=s.ik_iterations, tolerance=1e-9)
        self.guard = (
            LinkGuard(robot, scene, s.guard_distance, s.guard_activation, s.guard_gain)
            if s.link_guard
            else None
        )
        self._top = robot.max_speed * self.dt  # (n,) rad per step
        self.last_velocity = np.zeros(3)
        self.guarded = False
        self.compiled = self.step.compiled
        self.fast_ik = (
            FastIK(robot, self.ik) if self.compiled and FastIK.supports(robot, self.ik) else None
        )
        self.fast_guard = (
            FastGuard(self.guard) if self.compiled and self.guard is not None else None
        )
        n = robot.n_joints
        self._q = np.zeros(n)  # (n,) rad, the joints of the call
        self._target = np.zeros(3)  # (3,) m, the via point
        self._limited = np.zeros(n)  # (n,) rad, after the IK and the joint speeds
        self._out = np.zeros(n)  # (n,) rad, after the guard

    def payload_position(self, q: FloatArray) -> FloatArray:
        """The payload centre (3,) m at joints q (n,) rad: the p a loop that measures only the
        joints passes to the cycle (compiled FK, equal to the robot's to rounding)."""
        if self.fast_ik is not None and np.shape(q) == self._q.shape and np.isfinite(q).all():
            return self.fast_ik.payload_position(np.asarray(q, dtype=np.float64))
        return self.robot.payload_position(q)

    def _limit(self, q: FloatArray, q_new: FloatArray) -> FloatArray:
        """q_new (1, n) moved back toward q (1, n) to the joint speeds (the tracker's rule)."""
        dq = q_new - q
        ratio = np.max(np.abs(dq) / self._top, axis=1, keepdims=True)
        return self.robot.clip(q + dq / np.maximum(ratio, 1.0))

    def __call__(self, p: FloatArray, q: FloatArray) -> NDArray[np.float64]:
        """The joints (n,) after one cycle from payload position p (3,) and joints q (n,)."""
        v = self.step(p)
        self.last_velocity[:] = v
        if self.compiled and np.shape(q) == self._q.shape and np.shape(p) == (3,):
            qc, target = self._q, self._target
            qc[:] = q
            np.add(p, v * self.dt, out=target)
            if np.isfinite(qc).all() and np.isfinite(target).all():
                return self._compiled(qc, target)
        qa = np.asarray(q, dtype=np.float64).reshape(1, -1)
        target = (np.asarray(p, dtype=np.float64) + v * self.dt)[None]
        q_new = self._limit(qa, solve_ik(self.robot, target, q0=qa, settings=self.ik).q)
        if self.guard is not None:
            dq, changed = self.guard(qa, q_new - qa)
            q_new = self._limit(qa, qa + dq)
            self.guarded = bool(changed[0])
        return q_new[0]

    def _compiled(self, q: FloatArray, target: FloatArray) -> NDArray[np.float64]:
        """The cycle from joints q (n,) to the via point ``target`` (3,), compiled."""
        r = self.robot
        if self.fast_ik is not None:
            q_ik = self.fast_ik(target, q)
        else:
            q_ik = solve_ik(r, target[None], q0=q[None], settings=self.ik).q[0]
        limited, out = self._limited, self._out
        limit_joint_step(q, q_ik, self._top, r.lower, r.upper, limited)
        if self.fast_guard is None:
            return limited.copy()
        dq, self.guarded = self.fast_guard(q, limited - q)
        limit_joint_step(q, q + dq, self._top, r.lower, r.upper, out)
        return out.copy()


__all__ = ["ArmControlCycle"]
