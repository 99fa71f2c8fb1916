"""Joint-space demonstration collection on the shelf (Meca500): time per demonstration, success
rate and where the time goes, with the CasADi-differentiated NLP as the reference, measured in
the same run.

Runs :func:`lyapunov_policy.arm.trajopt.collect_arm` on ``--starts`` evenly spread reachable
starts (of ≈1284) with ``--workers`` processes and with one, then the reference formulation
(``derivatives="casadi"``: CasADi differentiates the whole NLP on every solve, as before the
assembled block derivatives) on the first ``--reference-starts`` of them with one worker. The
table: starts, successes, wall time (with the pool start-up and the planners' builds), wall per
demonstration, median/p90 plan time, CPU per plan (load independent), mean time of the phases
(initial guess = task-space trajopt + IK; solve = NLP set-up + IPOPT; verify; the rest:
activation clearances, plane guesses), median IPOPT iterations and the smallest clearance.
Then the reference / assembled ratios over the same starts, and the extrapolation to 1200
demonstrations.

Target (issue 9): 1200 demonstrations in <= 15 min wall on 2 cores (2 worker processes).

    python benchmarks/bench_arm_trajopt.py [--starts 60] [--workers 2] [--reference-starts 20]
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import time

import numpy as np

from lyapunov_policy import load_scene
from lyapunov_policy.arm.collect import collect_arm
from lyapunov_policy.arm.meca500 import meca500
from lyapunov_policy.arm.trajopt import ArmPlanner, reachable_starts
from lyapunov_policy.demos.collect import select_starts

TARGET_DEMOS, TARGET_WALL = 1200, 15 * 60.0  # demonstrations, s on 2 workers


def row(label, col, n_starts):
    res = col.results
    ok = [r for r in res if r.success]
    total = np.array([r.total_time for r in res])
    info = [r.info for r in res]
    guess = np.mean([i.get("guess_time", 0.0) for i in info])
    solve = np.mean([r.solve_time for r in res])
    verify = np.mean([i.get("verify_time", 0.0) for i in info])
    rest = total.mean() - guess - solve - verify
    cpu = np.mean([i.get("cpu_time", np.nan) for i in info])
    its = np.median([i.get("iterations", 0) for i in info])
    min_sd = min((r.verification.min_distance for r in ok), default=np.nan)
    print(
        f"{label:22s} {n_starts:6d} {len(ok):4d} {100 * len(ok) / n_starts:6.1f} "
        f"{col.wall_time:7.1f} {col.wall_time / n_starts:7.3f} "
        f"{np.median(total):6.3f}/{np.percentile(total, 90):<6.3f} {cpu:7.3f} "
        f"{1e3 * guess:6.0f} {1e3 * solve:6.0f} {1e3 * verify:6.0f} {1e3 * rest:5.0f} "
        f"{its:5.0f} {1e3 * min_sd:8.3f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=60, help="evenly spread reachable starts")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--reference-starts", type=int, default=20)
    parser.add_argument("--via-points", type=int, default=None, help="default: the scene's")
    args = parser.parse_args()

    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    print(
        f"bench_arm_trajopt  {datetime.date.today()}  "
        f"{platform.processor() or platform.machine()}  {os.cpu_count()} CPUs (load {load}), "
        f"Python {platform.python_version()}"
    )
    scene, robot = load_scene("shelf"), meca500()
    grid = reachable_starts(scene, robot)[0]
    starts = select_starts(scene, grid, args.starts)
    n = len(starts)
    opts = {} if args.via_points is None else {"via_points": args.via_points}
    t0 = time.perf_counter()
    ArmPlanner(scene, robot).task_planner.default_dt()
    build = time.perf_counter() - t0
    print(f"{len(grid)} reachable starts, {n} used; one planner's build {build:.1f} s")
    header = (
        f"{'run':22s} {'starts':>6s} {'ok':>4s} {'ok %':>6s} {'wall s':>7s} {'s/demo':>7s} "
        f"{'plan s med/p90':>13s} {'CPU s':>7s} {'guess':>6s} {'solve':>6s} {'verify':>6s} "
        f"{'rest':>5s} {'iter':>5s} {'min sd mm':>8s}"
    )
    print(header + "\n" + " " * 67 + "(mean ms per plan)")
    print("-" * len(header))
    par = collect_arm(scene, robot, starts, workers=args.workers, **opts)
    row(f"assembled, {args.workers} workers", par, n)
    one = collect_arm(scene, robot, starts, workers=1, **opts)
    row("assembled, 1 worker", one, n)
    k = min(args.reference_starts, n)
    ref = None
    if k > 0:
        ref = collect_arm(scene, robot, starts[:k], workers=1, derivatives="casadi", **opts)
        row("casadi AD (ref), 1 w.", ref, k)
    print()
    if ref is not None:
        new, old = one.results[:k], ref.results
        plan = np.mean([r.total_time for r in old]) / np.mean([r.total_time for r in new])
        solve = np.mean([r.solve_time for r in old]) / np.mean([r.solve_time for r in new])
        same = sum(a.success == b.success for a, b in zip(new, old, strict=True))
        print(
            f"reference / assembled over the same {k} starts (1 worker): plan time {plan:.2f}x, "
            f"solve (NLP set-up + IPOPT) {solve:.2f}x; same verdict on {same}/{k} starts"
        )
    steady = (par.wall_time - build) / n
    est = build + TARGET_DEMOS * steady
    print(
        f"{args.workers} workers: {par.wall_time / n:.3f} s per demonstration with start-up, "
        f"{steady:.3f} s without; {TARGET_DEMOS} demonstrations ≈ {est / 60:.1f} min "
        f"(start-up {build:.0f} s + {TARGET_DEMOS} x {steady:.3f} s); target "
        f"<= {TARGET_WALL / 60:.0f} min on 2 workers -> "
        + ("PASS" if est <= TARGET_WALL and args.workers == 2 else "MISS / not comparable")
    )
    fails = [r for r in par.results if not r.success]
    for r in fails[:10]:
        print(
            f"  failed start {np.round(r.start, 4).tolist()}: {r.status}; {r.verification.message}"
        )


if __name__ == "__main__":
    main()
