"""The shelf policy on the Meca500 in MuJoCo *with dynamics*, through the control loop.

What ``lyapunov-policy run MODEL --scene shelf --robot mujoco --avoid`` does, from many random
reachable starts (``random_shelf_starts``: above the shelf, free, reachable by IK with every link
clear): the fixed-rate loop (simulated time) reads the joints of a velocity-servoed arm, computes
the modulated task-space velocity, IK + link guard, and commands joint velocities; the
supervisor stops on any violation. A share of the runs is pushed mid-motion by an external force
on the payload (``xfrc_applied``, not an IK jump). Prints one table: reached, contacts (MuJoCo's
own contacts of every link and the payload), supervised stops, minimum clearance, time to goal,
and the cycle cost.

    python benchmarks/bench_shelf_dynamics.py results/shelf/lyapunov.lp [--starts 100]
        [--push-every 4] [--force 15] [--rate 100] [--seed 7]
"""

from __future__ import annotations

import argparse
import datetime
import platform
import time

import numpy as np

from lyapunov_policy import avoid, load_policy, load_scene
from lyapunov_policy.arm.ik import IKSettings, solve_ik
from lyapunov_policy.arm.meca500 import meca500
from lyapunov_policy.control.loop import run_policy
from lyapunov_policy.control.mujoco_robot import MujocoRobot
from lyapunov_policy.experiments.reproduce_arm import random_shelf_starts


def _pusher(robot: MujocoRobot, force: np.ndarray | None):
    """``on_cycle`` that pushes the payload with ``force`` (N) for 0.1 s at cycle 40."""

    def on_cycle(k: int, t: float) -> None:
        if force is not None and k == 40:
            robot.push(force, 0.1)

    return on_cycle


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("model", help="the shelf policy (.lp, task space)")
    ap.add_argument("--starts", type=int, default=100)
    ap.add_argument("--push-every", type=int, default=4, help="push every k-th run (0: none)")
    ap.add_argument("--force", type=float, default=15.0, help="push force, N (0.1 s)")
    ap.add_argument("--rate", type=float, default=100.0, help="control rate, Hz")
    ap.add_argument("--duration", type=float, default=10.0, help="s of simulated time per run")
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()

    scene = load_scene("shelf")
    arm = meca500()
    policy = avoid(load_policy(args.model), scene)
    starts = random_shelf_starts(scene, arm, args.starts, seed=args.seed)
    rng = np.random.default_rng(args.seed)
    rows = []
    t_all = time.perf_counter()
    for i, x0 in enumerate(starts):
        ik = solve_ik(arm, x0[None], settings=IKSettings(free_yaw=False))
        pushed = args.push_every > 0 and i % args.push_every == 0
        direction = rng.normal(size=3)
        force = args.force * direction / np.linalg.norm(direction)
        with MujocoRobot(arm, scene, start=ik.q[0]) as robot:
            on_cycle = _pusher(robot, force if pushed else None)

            t0 = time.perf_counter()
            res = run_policy(
                policy, scene, robot, rate_hz=args.rate, duration_s=args.duration,
                on_cycle=on_cycle,
            )  # fmt: skip
            wall = time.perf_counter() - t0
        s = res.summary()
        rows.append(
            {
                "reached": res.status == "reached",
                "status": res.status,
                "stop": s.get("stop_reason"),
                "contacts": int(s["contacts"]),
                "clearance": float(res.min_clearance),
                "time": float(s.get("duration_s", np.nan)),
                "cycles": int(s.get("cycles", 0)),
                "wall": wall,
                "pushed": pushed,
            }
        )
        print(
            f"run {i:3d} {'push' if pushed else '    '} {res.status:9s} contacts "
            f"{rows[-1]['contacts']} clearance {1e3 * rows[-1]['clearance']:.1f} mm "
            f"stop {rows[-1]['stop']}",
            flush=True,
        )
    n = len(rows)
    reached = sum(r["reached"] for r in rows)
    contacts = sum(r["contacts"] > 0 for r in rows)
    pushed = [r for r in rows if r["pushed"]]
    cycles = sum(r["cycles"] for r in rows)
    print()
    print(f"# {datetime.date.today()}, {platform.machine()}, {platform.processor() or '?'}")
    print(f"# model {args.model}, rate {args.rate:g} Hz, push {args.force:g} N")
    print("| runs | reached | runs with contacts | pushed: reached / runs | min clearance mm |"
          " time to goal s (median) | ms per cycle (wall) |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    times = [r["time"] for r in rows if r["reached"]]
    print(
        f"| {n} | {reached} | {contacts} | {sum(r['reached'] for r in pushed)} / {len(pushed)} "
        f"| {1e3 * min(r['clearance'] for r in rows):.1f} | "
        f"{np.median(times) if times else float('nan'):.2f} | "
        f"{1e3 * (time.perf_counter() - t_all) / max(cycles, 1):.2f} |"
    )
    stops = sorted({str(r["stop"]) for r in rows if not r["reached"]})
    if stops:
        print(f"# stops of the runs that did not reach: {', '.join(stops)}")


if __name__ == "__main__":
    main()
