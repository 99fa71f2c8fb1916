"""A real Mecademic Meca500 behind the :class:`~lyapunov_policy.control.robot.Robot` interface.

Through mecademicpy (the ``robot`` extra: ``pip install 'lyapunov-policy[robot]'``), over the
robot's TCP text protocol (control port 10000; firmware >= 9 streams the real-time joint
positions on the same port). On connect: refuse a robot in error (unless ``reset_error``),
activate, home (or refuse an unhomed robot when ``home=False``), cap the joint speeds
(``SetJointVelLimit``, % of the top speeds) and set the velocity timeout (``SetVelTimeout``:
the robot stops by itself when no MoveJointsVel arrives for that long). Each command is one
``MoveJointsVel`` (deg/s); the state is the latest real-time joint position (deg, with the
robot's µs timestamp). :meth:`Meca500Robot.stop` sends zero velocity and pauses motion;
:meth:`Meca500Robot.close` deactivates and disconnects. See docs/robot.md before running it
on hardware.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.arm.robot import RobotModel
from lyapunov_policy.control.robot import JointState, Robot, RobotBackendError


def _import_mecademicpy() -> Any:
    try:
        import mecademicpy.robot as mdr
    except ImportError as exc:
        raise RobotBackendError(
            "the Meca500 back end needs the 'mecademicpy' package: "
            "pip install 'lyapunov-policy[robot]'"
        ) from exc
    return mdr


class Meca500Robot(Robot):
    """A Meca500 at ``address`` ("192.168.0.100", or "host:port") driven by ``model``'s joints.

    ``connect_timeout`` (s) bounds the connection, ``timeout`` (s) activation and homing;
    ``joint_vel_limit`` is the robot's own joint speed cap (% of its top speeds, 0.001-100) and
    ``vel_timeout`` (s) its velocity watchdog. Raises :class:`RobotBackendError` for no robot at
    the address, a robot in error, an unhomed robot with ``home=False``, or a missing
    mecademicpy.
    """

    def __init__(
        self,
        model: RobotModel,
        address: str = "192.168.0.100",
        home: bool = True,
        reset_error: bool = False,
        joint_vel_limit: float = 25.0,
        vel_timeout: float = 0.05,
        connect_timeout: float = 2.0,
        timeout: float = 30.0,
    ) -> None:
        mdr = _import_mecademicpy()
        if model.n_joints != 6:
            raise RobotBackendError(f"a Meca500 has 6 joints; the model {model.name!r} has other")
        self.model, self.address = model, address
        self._r = mdr.Robot()
        self._prev: tuple[float, np.ndarray] | None = None
        self._dq = np.zeros(6)
        try:
            self._r.Connect(address=address, timeout=connect_timeout, disconnect_on_exception=False)
        except Exception as exc:
            raise RobotBackendError(f"no Meca500 at {address}: {exc}") from None
        try:
            self._prepare(home, reset_error, joint_vel_limit, vel_timeout, timeout)
        except BaseException:
            self._r.Disconnect()
            raise

    def _prepare(
        self, home: bool, reset: bool, vel_limit: float, vel_timeout: float, timeout: float
    ) -> None:
        r = self._r
        status = r.GetStatusRobot()  # the status the robot sent on connecting
        if status.error_status:
            if not reset:
                raise RobotBackendError(
                    f"the Meca500 at {self.address} is in error ({status.error_code}); clear "
                    "the cause, then reset it (ResetError, or run with --reset-error)"
                )
            r.ResetError()
            r.WaitErrorReset(timeout=timeout)
        r.ActivateRobot()
        r.WaitActivated(timeout=timeout)
        if not r.GetStatusRobot().homing_state:
            if not home:
                raise RobotBackendError(f"the Meca500 at {self.address} is not homed")
            r.Home()
            r.WaitHomed(timeout=timeout)
        r.ResumeMotion()
        r.SetJointVelLimit(vel_limit)
        r.SetVelTimeout(vel_timeout)

    def read_state(self) -> JointState:
        try:
            rt = self._r.GetRtJointPos(include_timestamp=True, synchronous_update=False)
        except Exception as exc:
            raise RobotBackendError(f"reading the Meca500's joints: {exc}") from None
        q = np.radians(np.asarray(rt.data[:6], dtype=np.float64))  # (6,) rad
        stamp = float(rt.timestamp) * 1e-6  # the robot's clock, s
        if self._prev is not None and stamp > self._prev[0]:
            self._dq = (q - self._prev[1]) / (stamp - self._prev[0])
        self._prev = (stamp, q)
        return JointState(q, self._dq.copy(), stamp)

    def command_velocity(self, dq: ArrayLike) -> None:
        v = np.asarray(dq, dtype=np.float64).reshape(6)
        if not np.all(np.isfinite(v)):
            raise RobotBackendError(f"joint velocity command is not finite: {v.tolist()}")
        v = np.clip(v, -self.model.max_speed, self.model.max_speed)
        try:
            self._r.MoveJointsVel(*np.degrees(v).tolist())
        except Exception as exc:
            raise RobotBackendError(f"MoveJointsVel to the Meca500: {exc}") from None

    def error(self) -> str | None:
        status = self._r.GetStatusRobot()
        if not status.error_status:
            return None
        return f"error {status.error_code}" if status.error_code else "error"

    def reset_error(self) -> None:
        """Reset the robot's error and resume motion (after its cause is cleared)."""
        self._r.ResetError()
        self._r.ResumeMotion()

    def stop(self) -> None:
        """Zero velocity, then PauseMotion; raises RobotBackendError if neither got through
        (the robot's velocity timeout still stops it)."""
        failed = []
        for name, args in (("MoveJointsVel", [0.0] * 6), ("PauseMotion", [])):
            try:
                getattr(self._r, name)(*args)
            except Exception as exc:
                failed.append(f"{name}: {exc}")
        if len(failed) == 2:
            raise RobotBackendError(f"could not stop the Meca500: {'; '.join(failed)}")

    def close(self) -> None:
        try:
            if self._r.IsConnected():
                self._r.DeactivateRobot()
                self._r.WaitDeactivated(timeout=5.0)
        finally:
            self._r.Disconnect()


__all__ = ["Meca500Robot"]
