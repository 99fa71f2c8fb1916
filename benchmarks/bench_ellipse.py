"""Latency of the exact ellipse columns of the clearance kernels (issue 18), against a polygon
obstacle of the same size in the same kernel (the baseline, same run).

    .venv/bin/python benchmarks/bench_ellipse.py

Prints p50 / p99 / max of ``PlanarClearance`` calls with B = 1 (``components_one``) and B = 1000
for (a) a box robot and one 64-gon (the ellipse's outline as a polygon) and (b) the same robot
and the exact ellipse.
"""

from __future__ import annotations

import time

import numpy as np

from lyapunov_policy.scene.clearance import PlanarClearance
from lyapunov_policy.scene.ellipse import EllipseHull
from lyapunov_policy.scene.hull import ConvexHull


def _times(fn, reps: int) -> np.ndarray:  # type: ignore[no-untyped-def]
    fn()
    out = np.empty(reps)
    for i in range(reps):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return out


def main() -> None:
    robot = ConvexHull.box([0.0, 0.0], [0.06, 0.04], angle=0.3)
    ell = EllipseHull.ellipse([0.5, 0.5], [0.2, 0.07], 0.5, name="egg")
    poly = ConvexHull(ell.world_vertices, name="outline")
    x = np.random.default_rng(0).uniform(0, 1, (1000, 2))
    for label, obstacle in (("polygon (64-gon)", poly), ("exact ellipse", ell)):
        k = PlanarClearance(robot, [obstacle])
        one = _times(lambda k=k: k.components_one(0.3, 0.2), 2000) * 1e6
        batch = _times(lambda k=k: k(x), 50) * 1e3
        print(f"{label:18s} B=1: p50 {np.median(one):7.1f} µs  p99 {np.percentile(one, 99):7.1f} "
              f"µs  max {one.max():7.1f} µs | B=1000: p50 {np.median(batch):6.2f} ms  p99 "
              f"{np.percentile(batch, 99):6.2f} ms  max {batch.max():6.2f} ms")  # fmt: skip


if __name__ == "__main__":
    main()
