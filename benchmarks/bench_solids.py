"""Latency of the exact 3D ellipsoid and exact-cylinder columns (issue 18) and of an exact 2D
ellipse robot, against polytope baselines measured in the same run.

    .venv/bin/python benchmarks/bench_solids.py

3D: ``TranslationalClearance`` with a 12-gon prism robot (the shelf's can) and one obstacle —
a box of the solid's size (the polytope path), the solid's circumscribed outline as a polytope,
and the exact solid — at B = 1 and B = 1000 positions around the obstacle (a third inside).
2D: ``PlanarClearance`` with a box robot against a box, and an ellipse robot against the box.
Prints machine, date (UTC), load average, p50 / p99 / max and the ratio of p50s to the box.
"""

from __future__ import annotations

import os
import platform
import time
from datetime import UTC, datetime

import numpy as np

from lyapunov_policy.scene.clearance import PlanarClearance, TranslationalClearance
from lyapunov_policy.scene.ellipse import EllipseHull
from lyapunov_policy.scene.hull import ConvexHull
from lyapunov_policy.scene.solids import CylinderHull, EllipsoidHull


def _times(fn, reps: int) -> np.ndarray:  # type: ignore[no-untyped-def]
    fn()
    out = np.empty(reps)
    for i in range(reps):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return out


def _row(label: str, one: np.ndarray, batch: np.ndarray, base: float | None) -> float:
    ratio = "" if base is None else f"  ({np.median(batch) / base:5.1f}× the box)"
    print(f"{label:28s} B=1: p50 {np.median(one):7.1f} µs p99 {np.percentile(one, 99):7.1f} max "
          f"{one.max():7.1f} | B=1000: p50 {np.median(batch):7.2f} ms p99 "
          f"{np.percentile(batch, 99):7.2f} max {batch.max():7.2f}{ratio}")  # fmt: skip
    return float(np.median(batch))


def main() -> None:
    print(f"{platform.node()} {platform.processor() or platform.machine()}, "
          f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC, load average {os.getloadavg()}")  # fmt: skip
    robot = ConvexHull.cylinder([0.0, 0.0, 0.0], 0.0156, 0.03, 12)
    centre = np.array([0.5, 0.5, 0.5])
    x = centre + np.random.default_rng(0).normal(size=(1000, 3)) * 0.15
    egg = EllipsoidHull.of(centre, [0.2, 0.08, 0.12], [0.3, 0.2, 0.6], name="egg")
    can = CylinderHull.of(centre, 0.07, 0.5, [0.2, 0.0, 1.0], name="can")
    cases = [
        ("box 0.4×0.16×0.24 (polytope)", ConvexHull.box(centre, [0.4, 0.16, 0.24])),
        ("ellipsoid outline (polytope)", ConvexHull(egg.world_vertices)),
        ("exact ellipsoid", egg),
        ("exact cylinder", can),
    ]
    base = None
    for label, obstacle in cases:
        k = TranslationalClearance(robot, [obstacle])
        one = _times(lambda k=k: k(x[:1]), 300) * 1e6
        batch = _times(lambda k=k: k(x), 10) * 1e3
        p50 = _row(label, one, batch, base)
        base = p50 if base is None else base
    x2 = np.random.default_rng(1).uniform(0, 1, (1000, 2))
    box = ConvexHull.box([0.5, 0.5], [0.2, 0.1], 0.4)
    base = None
    for label, rob in (("2D box robot, box", ConvexHull.box([0, 0], [0.06, 0.04], 0.3)),
                       ("2D ellipse robot, box", EllipseHull.robot_ellipse([0, 0], [0.03, 0.02],
                                                                           0.3))):  # fmt: skip
        k2 = PlanarClearance(rob, [box])
        one = _times(lambda k2=k2: k2.components_one(0.3, 0.2), 1000) * 1e6
        batch = _times(lambda k2=k2: k2(x2), 20) * 1e3
        p50 = _row(label, one, batch, base)
        base = p50 if base is None else base


if __name__ == "__main__":
    main()
