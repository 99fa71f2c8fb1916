"""Latency of one control step: the library's B = 1 path vs the compiled ControlStep.

Issue #16 targets: 2D, 128³ network, 8 obstacles, modulated step p50 <= 20 µs and p99 <= 40 µs;
3D arm cycle (policy + payload modulation + IK step + link guard, Meca500 on the shelf)
p99 <= 1 ms. Each row is p50 / p99 / max over ``--calls`` single calls (perf_counter around
each), baseline and new path in the same run; the machine is shared, so the max is noisy.
The 3D rows cycle through the states of tracked runs from eight of the shelf's starts (each
until it reaches the goal): the library cycle (``ArmControlCycle(compiled=False)``: library
policy step, ``solve_ik``, ``LinkGuard``) against the compiled one, and each piece alone.

    python benchmarks/bench_control_step.py [--calls 100000] [--arm-calls 10000]
        [--arm-fast-calls 100000] [--arm-only] [--quick]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from lyapunov_policy.arm.ik import solve_ik
from lyapunov_policy.arm.meca500 import meca500
from lyapunov_policy.arm.starts import reachable_starts
from lyapunov_policy.avoidance.modulation import avoid
from lyapunov_policy.deploy.fast import ControlStep
from lyapunov_policy.deploy.fast_arm import ArmControlCycle
from lyapunov_policy.scene.scene import load_scene

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.deploy.test_fast import eight_obstacles, free_states, network_policy


def latencies(fn: Callable[[np.ndarray], object], xs: np.ndarray, calls: int) -> np.ndarray:
    """Per-call times (µs) of fn over ``calls`` calls cycling through the states xs."""
    out = np.empty(calls)
    clock = time.perf_counter
    n = len(xs)
    for i in range(calls):
        x = xs[i % n]
        t = clock()
        fn(x)
        out[i] = clock() - t
    return out * 1e6


def timed(fn: Callable[[int], object], count: int, calls: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-call wall-clock and thread CPU times (µs) of fn(i) over ``calls`` calls, i cycling
    through range(count); the CPU time leaves out the time the thread was preempted (the
    machine is shared), the wall clock does not."""
    wall, cpu = np.empty(calls), np.empty(calls)
    clock, tclock = time.perf_counter, time.thread_time
    for i in range(calls):
        j = i % count
        c, t = tclock(), clock()
        fn(j)
        wall[i], cpu[i] = clock() - t, tclock() - c
    return wall * 1e6, cpu * 1e6


def arm_row(name: str, wall: np.ndarray, cpu: np.ndarray, target: str) -> str:
    w50, w99 = np.percentile(wall, [50, 99])
    c50, c99 = np.percentile(cpu, [50, 99])
    return (
        f"| {name} | {len(wall)} | {w50:.1f} | {w99:.1f} | {wall.max():.0f} | {c50:.1f} | "
        f"{c99:.1f} | {target} |"
    )


def row(name: str, t: np.ndarray, target: str) -> str:
    p50, p99 = np.percentile(t, [50, 99])
    return f"| {name} | {len(t)} | {p50:.1f} | {p99:.1f} | {t.max():.0f} | {target} |"


def rows_2d(calls: int) -> list[str]:
    """The 2D rows: the library's modulated step against the compiled one."""
    scene = eight_obstacles()
    mp = avoid(network_policy(scene), scene)
    xs = free_states(scene, 5000)
    rows = [row("2D baseline `ModulatedPolicy.__call__(x)`", latencies(mp, xs, calls), "")]
    for dtype in ("float64", "float32"):
        step = ControlStep(mp, dtype)  # type: ignore[arg-type]
        rows.append(
            row(f"2D `ControlStep` {dtype}", latencies(step, xs, calls), "p50<=20, p99<=40")
        )
    return rows


def arm_states(
    cycle: ArmControlCycle, runs: int = 8, steps: int = 400
) -> list[tuple[np.ndarray, np.ndarray]]:
    """(p, q) pairs along tracked runs (library cycle) from ``runs`` of the shelf's starts,
    each until it reaches the goal or after ``steps`` steps."""
    robot, scene = cycle.robot, load_scene("shelf")
    x, q0 = reachable_starts(scene, robot, step=0.054)
    out = []
    for i in np.linspace(0, len(x) - 1, runs).astype(int):
        p, q = x[i], q0[i]
        for _ in range(steps):
            if np.linalg.norm(p - scene.goal) <= scene.evaluation.tolerance:
                break
            out.append((p.copy(), q.copy()))
            q = cycle(p, q)
            p = robot.payload_position(q)
    return out


def arm_rows(arm_calls: int, fast_calls: int) -> list[str]:
    """The 3D rows: the whole cycle, library and compiled, then each piece alone."""
    shelf = load_scene("shelf")
    arm_mp = avoid(network_policy(shelf), shelf)
    robot = meca500()
    base = ArmControlCycle(robot, shelf, arm_mp, compiled=False)
    fast = ArmControlCycle(robot, shelf, arm_mp)
    guard, fguard, ik, fik = base.guard, fast.fast_guard, base.ik, fast.fast_ik
    assert guard is not None and fguard is not None and fik is not None
    states = arm_states(base)
    err = max(float(np.abs(fast(p, q) - base(p, q)).max()) for p, q in states)
    coal = 0
    for p, q in states:
        fast(p, q)
        coal += fguard.coal_pairs > 0
    zero = np.zeros(robot.n_joints)

    def on_states(fn: Callable[..., object]) -> Callable[[int], object]:
        return lambda i: fn(*states[i])

    pieces: list[tuple[str, Callable[..., object], int, str]] = [
        ("3D cycle baseline (library step + IK + guard)", base, arm_calls, ""),
        ("3D cycle, compiled (`ArmControlCycle`)", fast, fast_calls, "p99<=1000"),
        ("3D policy + modulation, library", lambda p, q: arm_mp(p), arm_calls, ""),
        ("3D policy + modulation, `ControlStep`", lambda p, q: fast.step(p), arm_calls, ""),
        ("3D IK step, `solve_ik`",
         lambda p, q: solve_ik(robot, p[None], q0=q[None], settings=ik), arm_calls, ""),
        ("3D IK step, `FastIK`", lambda p, q: fik(p, q), arm_calls, ""),
        ("3D link guard, `LinkGuard`", lambda p, q: guard(q[None], zero[None]), arm_calls, ""),
        ("3D link guard, `FastGuard`", lambda p, q: fguard(q, zero), arm_calls, ""),
    ]  # fmt: skip
    rows = [
        "\n| 3D path | calls | p50 µs | p99 µs | max µs | CPU p50 µs | CPU p99 µs | target µs |",
        "|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for name, fn, n, target in pieces:
        rows.append(arm_row(name, *timed(on_states(fn), len(states), n), target))
    rows.append(
        f"\n{len(states)} states from 8 tracked runs; compiled cycle = library to {err:.1e} rad;"
        f" {coal} of them send a pair to coal"
    )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=100_000, help="calls per 2D row")
    ap.add_argument("--arm-calls", type=int, default=10_000, help="calls per 3D row")
    ap.add_argument("--arm-fast-calls", type=int, default=100_000, help="compiled cycle calls")
    ap.add_argument("--arm-only", action="store_true", help="the 3D rows only")
    ap.add_argument("--quick", action="store_true", help="10x fewer calls (a smoke run)")
    args = ap.parse_args()
    calls, arm_calls, fast_calls = args.calls, args.arm_calls, args.arm_fast_calls
    if args.quick:
        calls, arm_calls, fast_calls = calls // 10, arm_calls // 10, fast_calls // 10
    rows = [] if args.arm_only else rows_2d(calls)
    arm = arm_rows(arm_calls, fast_calls)
    print(
        f"# bench_control_step: {platform.platform()}, {platform.processor() or platform.machine()}"
        f", {os.cpu_count()} CPUs, numpy {np.__version__}, "
        f"{time.strftime('%Y-%m-%d %H:%M')} (shared machine: p99/max are noisy)"
    )
    if rows:
        print("\n| path | calls | p50 µs | p99 µs | max µs | target µs |")
        print("|---|---:|---:|---:|---:|---|")
        print("\n".join(rows))
    print("\n".join(arm))


if __name__ == "__main__":
    main()
