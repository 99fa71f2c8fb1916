"""Control-loop timing: achieved rate, jitter and missed deadlines at 500 Hz and 1 kHz.

The full control law runs every cycle (FK, the modulated shelf policy, IK, the link guard, the
supervisor's one-step-ahead clearance) against the dry-run robot, for ``--seconds`` s per rate,
held at the goal once there (``stop_at_goal=False``) and with an unlimited missed-deadline
budget, so that every deadline is counted. A second pass per rate times the loop's own
machinery alone (a no-op control law), the baseline the full loop is compared with.

    python benchmarks/bench_loop.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from lyapunov_policy.arm.ik import IKSettings, solve_ik
from lyapunov_policy.arm.meca500 import meca500
from lyapunov_policy.avoidance.modulation import avoid
from lyapunov_policy.control import loop as loop_module
from lyapunov_policy.control.loop import run_policy
from lyapunov_policy.control.supervisor import SupervisorSettings
from lyapunov_policy.policy import AttractorPolicy, SpeedProfile
from lyapunov_policy.scene.scene import load_scene


class _NoOp:
    """A control law that does nothing: the loop's own timing machinery only."""

    def __init__(self, policy, scene, model, dt, settings):
        self.model = model

    def __call__(self, q):
        return self.model.payload_position(q), np.zeros_like(q), 0.0


def _nominal(scene, args):
    """The policy the loop drives: a saved model, a random-weight 3D Lyapunov network (the
    shelf's widths: the same cost per cycle as a trained one), or the straight-line attractor."""
    if args.model:
        from lyapunov_policy import load_policy

        return load_policy(args.model)
    speed = SpeedProfile.for_scene(scene.velocity_limit, scene.scale)
    if args.attractor:
        return AttractorPolicy(scene.goal, speed)
    import torch

    from lyapunov_policy.learning.lyapunov import LyapunovNet, LyapunovPolicy, default_hidden

    torch.manual_seed(0)
    net = LyapunovNet(scene.goal, scene.scale, hidden=default_hidden(3))
    return LyapunovPolicy(net, speed)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument(
        "--model", default=None, help="task-space shelf policy (.lp); default: a random 3D network"
    )
    ap.add_argument("--attractor", action="store_true", help="the straight-line policy instead")
    ap.add_argument("--plain", action="store_true", help="the plain (uncompiled) control law")
    args = ap.parse_args()
    scene = load_scene("shelf")
    arm = meca500()
    policy = avoid(_nominal(scene, args), scene)
    q0 = solve_ik(arm, np.array([[0.2, 0.05, 0.25]]), settings=IKSettings(free_yaw=False)).q[0]
    sup = SupervisorSettings(missed_deadline_budget=10**9)
    print(f"{platform.processor() or platform.machine()}, {time.strftime('%Y-%m-%d')}, "
          f"{'plain' if args.plain else 'compiled'} law")  # fmt: skip
    print(f"{'law':>5} {'rate Hz':>8} {'achieved':>9} {'cycles':>7} {'missed':>7} "
          f"{'p50 µs':>8} {'p99 µs':>8} {'max µs':>8}")  # fmt: skip
    real = loop_module.Controller
    for law in ("full", "no-op"):
        loop_module.Controller = real if law == "full" else _NoOp  # type: ignore[misc]
        for rate in (500.0, 1000.0):
            res = run_policy(
                policy, scene, arm, rate_hz=rate, duration_s=args.seconds, dry_run=True,
                start=q0, supervisor=sup, stop_at_goal=False, realtime=True,
                compiled=not args.plain,
            )  # fmt: skip
            j = res.jitter()
            print(
                f"{law:>5} {rate:8.0f} {res.achieved_rate():9.1f} {res.cycles:7d} "
                f"{res.missed_deadlines:7d} {j['p50'] * 1e6:8.0f} {j['p99'] * 1e6:8.0f} "
                f"{j['max'] * 1e6:8.0f}"
            )
    loop_module.Controller = real


if __name__ == "__main__":
    main()
