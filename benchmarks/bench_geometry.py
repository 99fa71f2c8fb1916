"""Signed-distance cost per query: our wrapper vs a bare coal call, and the batched NumPy path.

Prints a table of µs per query for separated and penetrating 2D pairs with 8/20/100 vertices
(and 3D for reference). The baseline is a bare coal call measured in the same run: prebuilt
geometry and transform, `DistanceResult.clear()`, `coal.distance`, and reading the normal and
both witness points (what our wrapper returns). Targets: wrapper ≤ 2× bare coal and ≤ 10 µs per
2D pair query.

    python benchmarks/bench_geometry.py [--repeat N]
"""

from __future__ import annotations

import argparse
import platform
import time

import coal
import numpy as np

from lyapunov_policy.scene.geometry import ConvexHull, TranslationalClearance, signed_distance


def polygon(n, radius, center, d):
    rng = np.random.default_rng(n)
    if d == 2:
        t = np.sort(rng.uniform(0, 2 * np.pi, n))
        pts = np.column_stack([np.cos(t), np.sin(t)])
    else:
        pts = rng.normal(size=(n, 3))
        pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    return ConvexHull.of_points(pts * radius + center)


def best_of(fn, n, repeat):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(n)
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


def bench_pair(d, n_vertices, separated, n_queries, repeat):
    robot = polygon(n_vertices, 0.1, np.zeros(d), d)
    obstacle = polygon(n_vertices, 0.3, np.zeros(d), d)
    x = np.zeros(d)
    x[0] = 0.6 if separated else 0.1
    placed = robot.at(x)
    assert (signed_distance(placed, obstacle).distance > 0) == separated

    ga, gb = robot.coal_geometry(), obstacle.coal_geometry()
    ta, tb = placed.coal_transform(), obstacle.coal_transform()
    req = coal.DistanceRequest()
    req.enable_signed_distance = True
    res = coal.DistanceResult()
    x3 = np.array([*x, 0.0])[:3]

    def bare(n):
        for _ in range(n):
            ta.setTranslation(x3)
            res.clear()
            coal.distance(ga, ta, gb, tb, req, res)
            res.normal, res.getNearestPoint1(), res.getNearestPoint2()

    def wrapper(n):
        for _ in range(n):
            signed_distance(robot.at(x), obstacle)

    tc = TranslationalClearance(robot, [obstacle] * 8)
    xs = np.tile(x, (4096, 1))

    def batched(n):
        for _ in range(n):
            tc(xs)

    us_bare = best_of(bare, n_queries, repeat)
    us_wrap = best_of(wrapper, n_queries, repeat)
    us_batch = best_of(batched, 3, repeat) / (4096 * 8)
    return us_bare, us_wrap, us_batch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--queries", type=int, default=20000)
    args = ap.parse_args()
    print(
        f"# bench_geometry  {time.strftime('%Y-%m-%d')}  "
        f"{platform.processor() or platform.machine()}"
    )
    print("| dim | vertices | case | bare coal µs | wrapper µs | wrapper/bare | batched µs/pair |")
    print("|---|---|---|---|---|---|---|")
    for d in (2, 3):
        for nv in (8, 20, 100):
            for sep in (True, False):
                b, w, bt = bench_pair(d, nv, sep, args.queries, args.repeat)
                case = "separated" if sep else "penetrating"
                print(f"| {d}D | {nv} | {case} | {b:.2f} | {w:.2f} | {w / b:.2f} | {bt:.3f} |")


if __name__ == "__main__":
    main()
