"""What a run of the control loop did: :class:`RunResult`, its summary and its log files."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from lyapunov_policy.arm.robot import FloatArray
from lyapunov_policy.control.robot import RobotContact
from lyapunov_policy.control.supervisor import Stop
from lyapunov_policy.files import atomic_path, write_text

#: How a run ended: at the goal, stopped by the supervisor, or at the end of its duration.
RunStatus = Literal["reached", "stopped", "duration"]

#: The per-cycle arrays of a run, in the order of the CSV columns.
LOG_FIELDS = ("t", "lateness", "q", "dq", "q_cmd", "dq_cmd", "payload", "value", "clearance")


@dataclass
class RunResult:
    """One run of :func:`~lyapunov_policy.control.loop.run_policy` (T cycles, n joints)."""

    status: RunStatus
    stop: Stop | None  # why the supervisor stopped it (None: reached or ran its duration)
    rate_hz: float  # the requested control rate, Hz
    t: FloatArray  # (T,) s since the start, on the loop's clock
    lateness: FloatArray  # (T,) s each cycle woke after its deadline
    q: FloatArray  # (T, n) rad, measured
    dq: FloatArray  # (T, n) rad/s, measured
    q_cmd: FloatArray  # (T, n) rad, the joints the command aims at one period ahead
    dq_cmd: FloatArray  # (T, n) rad/s, commanded (zero on the stopping cycle)
    payload: FloatArray  # (T, 3) m, payload centre by FK of the measured joints
    value: FloatArray  # (T,) V at the payload
    clearance: FloatArray  # (T,) m, smallest link/payload clearance (inf: not checked)
    missed_deadlines: int = 0  # cycles whose work ended after the next deadline
    dry_run: bool = False  # nothing was connected: the commands were integrated
    realtime: bool = True  # slept to absolute deadlines (False: simulated time)
    wall_time: float = 0.0  # s
    contacts: list[RobotContact] = field(default_factory=list)  # from a simulator
    goal: FloatArray = field(default_factory=lambda: np.zeros(3))  # (3,) m, the policy's goal

    @property
    def cycles(self) -> int:
        return len(self.t)

    @property
    def reached(self) -> bool:
        return self.status == "reached"

    @property
    def min_clearance(self) -> float:
        """Smallest clearance of any link or the payload over the run, m."""
        return float(self.clearance.min()) if self.cycles else float("inf")

    def jitter(self) -> dict[str, float]:
        """p50, p99 and max of |cycle period − 1/rate| (s), from consecutive wake-ups."""
        if self.cycles < 2 or not self.realtime:
            return {"p50": 0.0, "p99": 0.0, "max": 0.0}
        err = np.abs(np.diff(self.t) - 1.0 / self.rate_hz)
        return {
            "p50": float(np.percentile(err, 50)),
            "p99": float(np.percentile(err, 99)),
            "max": float(err.max()),
        }

    def achieved_rate(self) -> float:
        """Cycles per second of loop time, Hz."""
        return float((self.cycles - 1) / (self.t[-1] - self.t[0])) if self.cycles > 1 else 0.0

    def summary(self) -> dict[str, Any]:
        """Counts for reports (JSON-friendly)."""
        touching = [c for c in self.contacts if c.distance <= 0.0]
        return {
            "status": self.status,
            "stop_reason": None if self.stop is None else self.stop.reason.value,
            "stop_message": None if self.stop is None else self.stop.message,
            "cycles": self.cycles,
            "rate_hz": self.rate_hz,
            "achieved_rate_hz": self.achieved_rate(),
            "duration_s": float(self.t[-1]) if self.cycles else 0.0,
            "final_distance_m": float(self.distance_to(self.payload[-1])) if self.cycles else None,
            "min_clearance_m": self.min_clearance,
            "missed_deadlines": self.missed_deadlines,
            "jitter_s": self.jitter(),
            "contacts": len(touching),
            "contact_parts": sorted({f"{c.robot_part}-{c.obstacle}" for c in touching}),
            "dry_run": self.dry_run,
            "wall_time_s": self.wall_time,
        }

    def distance_to(self, p: FloatArray) -> float:
        """‖p − goal‖ of a payload position p (3,), m."""
        return float(np.linalg.norm(p - self.goal))

    def save(self, path: str | Path) -> list[Path]:
        """Write the per-cycle log: ``.npz`` (every array), and a CSV too when ``path`` ends
        in ``.csv`` (then the ``.npz`` goes beside it). Atomic; returns the files written."""
        target = Path(path)
        npz = target.with_suffix(".npz")
        arrays = {name: getattr(self, name) for name in LOG_FIELDS}
        with atomic_path(npz) as tmp, open(tmp, "wb") as f:
            np.savez(
                f,
                **arrays,
                rate_hz=self.rate_hz,
                goal=self.goal,
                status=self.status,
                stop_reason="" if self.stop is None else self.stop.reason.value,
                stop_message="" if self.stop is None else self.stop.message,
                missed_deadlines=self.missed_deadlines,
            )
        written = [npz]
        if target.suffix == ".csv":
            write_text(target, self._csv())
            written.append(target)
        return written

    def _csv(self) -> str:
        n = self.q.shape[1]
        header = ["t", "lateness"]
        for name in ("q", "dq", "q_cmd", "dq_cmd"):
            header += [f"{name}{i + 1}" for i in range(n)]
        header += ["x", "y", "z", "value", "clearance"]
        columns = (self.t, self.lateness, self.q, self.dq, self.q_cmd, self.dq_cmd, self.payload)
        table = np.column_stack([*columns, self.value, self.clearance])
        rows = [",".join(header)] + [",".join(f"{v:.9g}" for v in row) for row in table]
        return "\n".join(rows) + "\n"


__all__ = ["LOG_FIELDS", "RunResult", "RunStatus"]
