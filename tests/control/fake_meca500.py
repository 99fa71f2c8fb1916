"""A loopback protocol peer of a Meca500 for tests: not a robot, not hardware.

A small threaded TCP server on 127.0.0.1 (an ephemeral port) that speaks the subset of the
Mecademic text protocol (``Command(args)\\0`` in, ``[code][text]\\0`` out) that mecademicpy 3.0
sends to a firmware 10.0 robot: the welcome message, the queries made while connecting, then
ActivateRobot, Home, SetJointVelLimit, SetVelTimeout, MoveJointsVel (integrated into the joint
positions), PauseMotion/ResumeMotion/ClearMotion, ResetError, DeactivateRobot. It streams
real-time joint positions and cycle ends on the control port (firmware >= 9 does, so no
monitoring port is needed) every ``period`` s, stops motion when no velocity command came for
the velocity timeout (the robot's own watchdog), and can be put in error (:meth:`inject_error`)
or made silent (:meth:`freeze`).
"""

from __future__ import annotations

import contextlib
import re
import socket
import threading
import time

import numpy as np

WELCOME = "Connected to Meca500 R3 v10.0.0"
FIRMWARE = "10.0.0.4321"
SPEED_DEG = np.array([150.0, 150.0, 180.0, 300.0, 300.0, 500.0])  # deg/s, the top speeds
LIMITS_DEG = np.array([175.0, 90.0, 70.0, 170.0, 115.0, 180.0])  # |q| limits, deg (J2, J3 lower)
_COMMAND = re.compile(r"^-?(\w+)(?:\((.*)\))?$", re.S)


class FakeMeca500:
    """The peer (see the module docstring); ``with FakeMeca500() as fake:`` serves
    ``fake.address`` ("127.0.0.1:PORT") until the block ends."""

    def __init__(
        self,
        homed: bool = False,
        error: bool = False,
        period: float = 0.004,
        start_deg: np.ndarray | None = None,
    ) -> None:
        self.period = period
        self.lock = threading.Lock()
        self.activated = False
        self.homed = homed
        self.error_code = 1007 if error else 0
        self.paused = False
        self.q = np.zeros(6) if start_deg is None else np.array(start_deg, dtype=float)  # deg
        self.v = np.zeros(6)  # deg/s, the current velocity command
        self.vel_limit = 100.0  # % of the top speeds
        self.vel_timeout = 0.05  # s
        self.last_vel = 0.0  # monotonic time of the last MoveJointsVel
        self.watchdog_stops = 0
        self.frozen = False
        self.received: list[str] = []  # every command, in order (without the silent prefix)
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.address = f"127.0.0.1:{self.port}"
        self.conn: socket.socket | None = None
        self.monitoring = False
        self.running = True
        self.t0 = time.monotonic()
        self.threads = [
            threading.Thread(target=self._serve, daemon=True),
            threading.Thread(target=self._stream, daemon=True),
        ]

    def __enter__(self) -> FakeMeca500:
        for t in self.threads:
            t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.running = False
        with contextlib.suppress(OSError):
            self.server.close()
        if self.conn is not None:
            with contextlib.suppress(OSError):
                self.conn.shutdown(socket.SHUT_RDWR)
            self.conn.close()
        for t in self.threads:
            t.join(timeout=2.0)

    # -- test hooks ----------------------------------------------------------------------------
    def inject_error(self, code: int = 3041, text: str = "A collision was detected.") -> None:
        """Put the robot in error (as a collision would): motion stops, the client is told."""
        with self.lock:
            self.error_code = code
            self.v[:] = 0.0
            self._send(code, text)
            self._send_status()

    def freeze(self) -> None:
        """Keep the connection but stop the real-time stream (a stalled controller)."""
        self.frozen = True

    def joints_deg(self) -> np.ndarray:
        with self.lock:
            return self.q.copy()

    # -- protocol ------------------------------------------------------------------------------
    def _send(self, code: int, text: str) -> None:
        if self.conn is None:
            return
        with contextlib.suppress(OSError):
            self.conn.sendall(f"[{code}][{text}]\0".encode("ascii"))

    def _status(self) -> str:
        moving = bool(np.any(self.v != 0.0))
        flags = (self.activated, self.homed, 0, self.error_code != 0, self.paused, not moving, 1)
        return ",".join(str(int(f)) for f in flags)

    def _send_status(self) -> None:
        self._send(2007, self._status())

    def _serve(self) -> None:
        try:
            conn, _ = self.server.accept()
        except OSError:
            return
        self.conn = conn
        self._send(3000, WELCOME)
        buf = b""
        while self.running:
            try:
                chunk = conn.recv(4096)
            except OSError:
                return
            if not chunk:
                return
            buf += chunk
            while b"\0" in buf:
                raw, buf = buf.split(b"\0", 1)
                text = raw.decode("ascii").strip()
                if text:
                    with self.lock:
                        self._handle(text)

    def _handle(self, text: str) -> None:
        m = _COMMAND.match(text)
        if m is None:
            self._send(1000, f"Command not found: {text}")
            return
        name, args = m.group(1), m.group(2)
        self.received.append(name)
        nums = [float(a) for a in args.split(",")] if args else []
        replies = {
            "GetRobotSerial": (2083, "M500-FAKE-0001"),
            "GetFwVersionFull": (2082, FIRMWARE),
            "GetRealTimeMonitoring": (2117, ""),
            "GetMonitoringInterval": (2116, f"{self.period:.6g}"),
        }
        if name in replies:
            self._send(*replies[name])
        elif name in ("SetCtrlPortMonitoring", "GetStatusRobot"):
            self.monitoring = self.monitoring or name == "SetCtrlPortMonitoring"
            self._send_status()
        elif name == "ActivateRobot":
            if not self.activated:
                self.activated = True
                self._send(2000, "Motors activated.")
            else:
                self._send(2001, "Motors already activated.")
            self._send_status()
        elif name == "Home":
            if self.activated:
                self.homed = True
                self._send(2002, "Homing done.")
            else:
                self._send(1006, "Homing failed: the robot is not activated.")
            self._send_status()
        elif name == "SetJointVelLimit":
            self.vel_limit = nums[0]
        elif name == "SetVelTimeout":
            self.vel_timeout = nums[0]
        elif name == "MoveJointsVel":
            self._move(np.array(nums))
        elif name == "PauseMotion":
            self.paused = True
            self.v[:] = 0.0
            self._send(2042, "Motion paused.")
            self._send_status()
        elif name == "ResumeMotion":
            self.paused = False
            self._send(2043, "Motion resumed.")
            self._send_status()
        elif name == "ClearMotion":
            self.v[:] = 0.0
            self._send(2044, "The motion was cleared.")
        elif name == "ResetError":
            if self.error_code:
                self.error_code = 0
                self._send(2005, "The error was reset.")
            else:
                self._send(2006, "There was no error to reset.")
            self._send_status()
        elif name == "DeactivateRobot":
            self.activated = self.homed = False
            self.v[:] = 0.0
            self._send(2004, "Motors deactivated.")
            self._send_status()
        # anything else (SetRtc, SetMonitoringInterval, ...) needs no answer

    def _move(self, v: np.ndarray) -> None:
        if self.error_code or not (self.activated and self.homed) or self.paused:
            return  # a robot in error, inactive, unhomed or paused ignores motion
        cap = SPEED_DEG * self.vel_limit / 100.0
        self.v = np.clip(v, -cap, cap)
        self.last_vel = time.monotonic()

    def _stream(self) -> None:
        last = time.monotonic()
        while self.running:
            time.sleep(self.period)
            now = time.monotonic()
            with self.lock:
                if np.any(self.v != 0.0) and now - self.last_vel > self.vel_timeout:
                    self.v[:] = 0.0  # the velocity timeout: no fresh command, no motion
                    self.watchdog_stops += 1
                self.q = np.clip(self.q + self.v * (now - last), -LIMITS_DEG, LIMITS_DEG)
                last = now
                if self.monitoring and not self.frozen:
                    stamp = int((now - self.t0) * 1e6)  # µs
                    joints = ",".join(f"{x:.6f}" for x in self.q)
                    self._send(2210, f"{stamp},{joints}")
                    self._send(2230, f"{stamp}")
