"""Latency of ``ModulatedPolicy.update`` (moving obstacles from a perception loop), issue #18.

Target: <= 50 µs for 8 obstacles in 2D, so a perception loop can call it every cycle. Rows,
each p50 / p99 / max in µs over ``--calls`` calls (perf_counter around each, same run, same
machine): the baseline (rebuilding the avoidance for the moved obstacles: ``avoid(policy,
moved scene)``, what the issue measured at about 10 ms), ``update`` by name (poses and
velocities of all 8 obstacles as dicts), ``update`` with (8, 3) arrays, and one modulated
velocity query (B = 1) after an update. The kernel path (``set_displacements`` or the
``rebuild`` fallback) is printed: the target needs the kernel's own ``set_displacements``.

    python benchmarks/bench_update.py [--calls 20000] [--baseline-calls 200]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from lyapunov_policy.avoidance.modulation import avoid
from lyapunov_policy.policy import AttractorPolicy, SpeedProfile
from lyapunov_policy.scene.clearance import clearance_for
from lyapunov_policy.scene.scene import Obstacle

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.deploy.test_fast import eight_obstacles


def latencies(fn: Callable[[int], object], calls: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-call wall-clock and thread CPU times (µs); the CPU time leaves out the time the
    thread was preempted (the machine is shared), the wall clock does not."""
    wall, cpu = np.empty(calls), np.empty(calls)
    clock, tclock = time.perf_counter, time.thread_time
    for i in range(calls):
        c, t = tclock(), clock()
        fn(i)
        wall[i], cpu[i] = clock() - t, tclock() - c
    return wall * 1e6, cpu * 1e6


def row(name: str, times: tuple[np.ndarray, np.ndarray]) -> str:
    wall, cpu = times
    w50, w99 = np.percentile(wall, [50, 99])
    c50, c99 = np.percentile(cpu, [50, 99])
    return (
        f"| {name} | {w50:9.1f} | {w99:9.1f} | {wall.max():9.1f} | {c50:9.1f} | {c99:9.1f} "
        f"| {len(wall)} |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--calls", type=int, default=20_000)
    ap.add_argument("--baseline-calls", type=int, default=200)
    args = ap.parse_args()
    scene = eight_obstacles()
    inner = AttractorPolicy(scene.goal, SpeedProfile.for_scene(scene.velocity_limit, scene.scale))
    policy = avoid(inner, scene)
    names = [o.name for o in scene.obstacles]
    pivots = scene.pivots
    rng = np.random.default_rng(0)
    k = 64  # distinct perception frames, cycled
    shifts = rng.uniform(-0.01, 0.01, (k, len(names), 2))
    angles = rng.uniform(-0.1, 0.1, (k, len(names), 1))
    poses = np.concatenate([pivots[None] + shifts, angles], axis=2)  # (k, 8, 3)
    vels = np.concatenate([rng.uniform(-0.2, 0.2, (k, len(names), 2)), angles], axis=2)
    dicts = [
        ({n: p[j] for j, n in enumerate(names)}, {n: v[j] for j, n in enumerate(names)})
        for p, v in zip(poses, vels, strict=True)
    ]

    def rebuild(i: int) -> None:
        st = policy.obstacle_states  # any state: the cost is building the avoidance
        moved = replace(
            scene,
            obstacles=tuple(
                Obstacle(o.name, o.hull.at(st.translations[j] + 1e-6 * (i % 7), st.rotations[j]))
                for j, o in enumerate(scene.obstacles)
            ),
        )
        avoid(inner, moved).distances(scene.goal)

    def rebuild_kernel(i: int) -> None:
        st = policy.obstacle_states
        hulls = [
            o.hull.at(st.translations[j] + 1e-6 * (i % 7), st.rotations[j])
            for j, o in enumerate(scene.obstacles)
        ]
        clearance_for(scene.robot, hulls)

    def by_name(i: int) -> None:
        p, v = dicts[i % k]
        policy.update(poses=p, velocities=v)

    def by_array(i: int) -> None:
        policy.update(poses=poses[i % k], velocities=vels[i % k])

    x = np.array([[0.2, 0.5]])

    def query(i: int) -> None:
        policy(x)

    base = latencies(rebuild, args.baseline_calls)
    kernel = latencies(rebuild_kernel, args.baseline_calls)
    policy.update(poses=poses[0], velocities=vels[0])
    path = policy.kernel_path
    named = latencies(by_name, args.calls)
    arrays = latencies(by_array, args.calls)
    after = latencies(query, args.calls)
    print(
        f"# bench_update: {platform.node()} {platform.processor() or platform.machine()}, "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; kernel path: {path}"
    )
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print("| what (8 obstacles, 2D) | p50 µs | p99 µs | max µs | CPU p50 µs | CPU p99 µs | calls |")
    print("|---|---|---|---|---|---|---|")
    print(row("baseline: rebuild the avoidance (avoid on the moved scene)", base))
    print(row("baseline: rebuild the clearance kernel only (clearance_for)", kernel))
    print(row(f"update(poses=dict, velocities=dict) [{path}]", named))
    print(row(f"update(poses=(8, 3), velocities=(8, 3)) [{path}]", arrays))
    print(row("policy(x) after an update, B = 1 (plain-float twin)", after))
    ratio = np.median(kernel[0]) / np.median(named[0])
    print(f"ratio kernel rebuild / update by name (wall p50): {ratio:.0f}x")


if __name__ == "__main__":
    main()
