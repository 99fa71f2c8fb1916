"""Latency of ``kernel.set_displacements`` (obstacle pose updates of the clearance kernels), #18.

Target: <= ~30 µs for 8 box obstacles in 2D (``PlanarClearance``), so that
``ModulatedPolicy.update`` stays within 50 µs. Rows, each p50 / p99 / max in µs over ``--calls``
calls (perf_counter around each; same run, same machine): the baseline (rebuilding the kernel
from the moved hulls, ``PlanarClearance(robot, [h.at(...)])``), ``set_displacements`` with
translations only and with rotations, the same for the 3D ``TranslationalClearance`` (8 boxes),
and one query (B = 1) after an update. Whether the 2D merge is compiled (numba) is printed.

    python benchmarks/bench_displacements.py [--calls 20000] [--baseline-calls 300]
"""

from __future__ import annotations

import argparse
import platform
import time
from collections.abc import Callable

import numpy as np

from lyapunov_policy.scene.clearance import PlanarClearance, TranslationalClearance
from lyapunov_policy.scene.displace import HAVE_NUMBA, displaced
from lyapunov_policy.scene.hull import ConvexHull, rotation_matrix


def latencies(fn: Callable[[int], object], calls: int) -> np.ndarray:
    out = np.empty(calls)
    clock = time.perf_counter
    for i in range(calls):
        t = clock()
        fn(i)
        out[i] = clock() - t
    return out * 1e6


def row(name: str, us: np.ndarray) -> str:
    p50, p99 = np.percentile(us, [50, 99])
    return f"| {name} | {p50:9.1f} | {p99:9.1f} | {us.max():9.1f} | {len(us)} |"


def scene(d: int) -> tuple[ConvexHull, list[ConvexHull]]:
    """A box robot and 8 box obstacles on a ring (2D, or 3D at z = 0.5)."""
    if d == 2:
        robot = ConvexHull.box([0.0, 0.0], [0.06, 0.04], 0.2, name="robot")
    else:
        robot = ConvexHull.box([0.0] * 3, [0.06, 0.04, 0.05], [0.1, 0.2, 0.3], name="robot")
    obs = []
    for k in range(8):
        a = 2 * np.pi * k / 8
        c = [0.5 + 0.35 * np.cos(a), 0.5 + 0.35 * np.sin(a)] + ([0.5] if d == 3 else [])
        angle = 0.3 * k if d == 2 else [0.0, 0.0, 0.3 * k]
        obs.append(ConvexHull.box(c, [0.1, 0.15] + ([0.2] if d == 3 else []), angle, f"o{k}"))
    return robot, obs


def poses(d: int, n: int, rotate: bool, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = rng.uniform(-0.05, 0.05, (n, 8, d))
    if not rotate:
        return np.broadcast_to(np.eye(d), (n, 8, d, d)).copy(), t
    if d == 2:
        ang = rng.uniform(-np.pi, np.pi, (n, 8))
        c, s = np.cos(ang), np.sin(ang)
        return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2), t
    rpy = rng.uniform(-np.pi, np.pi, (n, 8, 3))
    return np.array([[rotation_matrix(a, 3) for a in step] for step in rpy]), t


def bench(d: int, calls: int, base_calls: int) -> list[str]:
    robot, obs = scene(d)
    cls = PlanarClearance if d == 2 else TranslationalClearance
    kernel = cls(robot, obs)
    lines = []
    rot, trans = poses(d, base_calls, True)
    lines.append(row(f"{d}D baseline: rebuild from moved hulls", latencies(
        lambda i: cls(robot, [displaced(o, rot[i, j], trans[i, j]) for j, o in enumerate(obs)]),
        base_calls,
    )))  # fmt: skip
    n = calls if d == 2 else max(calls // 10, 100)
    for rotate in (False, True):
        rot, trans = poses(d, n, rotate, seed=1)
        kernel.set_displacements(rot[0], trans[0])  # warm-up (compiles the merge once)
        name = "with rotation" if rotate else "translation only"
        us = latencies(lambda i, r=rot, t=trans: kernel.set_displacements(r[i], t[i]), n)
        lines.append(row(f"{d}D set_displacements, {name}", us))
    x = np.array([[0.5, 0.5] + ([0.5] if d == 3 else [])])
    lines.append(row(f"{d}D query after an update (B = 1)", latencies(lambda i: kernel(x), n)))
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--baseline-calls", type=int, default=300)
    args = ap.parse_args()
    print(f"# set_displacements, 8 box obstacles ({time.strftime('%Y-%m-%d')}, "
          f"{platform.processor() or platform.machine()}, numba merge: {HAVE_NUMBA})")  # fmt: skip
    print("| path | p50 µs | p99 µs | max µs | calls |")
    print("|---|---|---|---|---|")
    for d in (2, 3):
        for line in bench(d, args.calls, args.baseline_calls):
            print(line)


if __name__ == "__main__":
    main()
