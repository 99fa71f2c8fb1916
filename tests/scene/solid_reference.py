"""An independent reference for the exact 3D solids (tests/scene/test_ellipsoid.py,
test_cylinder.py): sd(x) = max over unit u of u·x − h_C(u), from the support function alone —
a dense spiral of directions, then Nelder–Mead on the sphere from the best distinct seeds. It
shares nothing with scene.solid_terms but the support function (which the tests check
separately against the shapes' own definitions)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.optimize import minimize

Support = Callable[[np.ndarray], np.ndarray]


def spiral(n: int) -> np.ndarray:
    """(n, 3) near-uniform unit directions."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = k * np.pi * (3.0 - 5.0**0.5)
    rho = np.sqrt(1.0 - z * z)
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


def dense_lower_bound(support: Support, x: np.ndarray, n: int = 20_000) -> np.ndarray:
    """(B,) max over n spiral directions of u·x − h(u): a lower bound of sd(x)."""
    u = spiral(n)
    return np.max(x @ u.T - support(u)[None, :], axis=1)


def reference(support: Support, x: np.ndarray, seeds: int = 2, n: int = 20_000) -> np.ndarray:
    """(B,) sd(x) by the dense spiral and a local Nelder–Mead polish of the best ``seeds``
    distinct directions (each is still a lower bound: the max of φ at the points it visits)."""
    u = spiral(n)
    vals = x @ u.T - support(u)[None, :]
    out = np.empty(len(x))
    for b in range(len(x)):
        chosen: list[int] = []
        for i in np.argsort(-vals[b])[: 40 * seeds]:
            if all(u[i] @ u[j] < 0.99 for j in chosen):
                chosen.append(int(i))
            if len(chosen) == seeds:
                break
        best = -np.inf
        for i in chosen:
            start = [np.arccos(np.clip(u[i, 2], -1, 1)), np.arctan2(u[i, 1], u[i, 0])]

            def neg_phi(p: np.ndarray, xb: np.ndarray = x[b]) -> float:
                d = np.array([np.sin(p[0]) * np.cos(p[1]), np.sin(p[0]) * np.sin(p[1]),
                              np.cos(p[0])])  # fmt: skip
                return -float(d @ xb - support(d[None])[0])

            res = minimize(neg_phi, start, method="Nelder-Mead",
                           options={"xatol": 1e-9, "fatol": 1e-16, "maxiter": 2000})  # fmt: skip
            best = max(best, -float(res.fun), float(vals[b, i]))
        out[b] = best
    return out


def coal_distances(robot, obstacle, x: np.ndarray) -> np.ndarray:  # type: ignore[no-untyped-def]
    """(B,) coal's signed distance of the robot at each x (B, 3) to the obstacle (tight GJK
    tolerance, its result cleared before every query)."""
    import coal

    req = coal.DistanceRequest()
    req.gjk_tolerance = 1e-12
    req.gjk_max_iterations = 1000
    req.enable_signed_distance = True
    res = coal.DistanceResult()
    out = np.empty(len(x))
    for i, p in enumerate(x):
        res.clear()
        placed = robot.at(p)
        geoms = (placed.coal_geometry(), placed.coal_transform(), obstacle.coal_geometry())
        out[i] = coal.distance(*geoms, obstacle.coal_transform(), req, res)
    return out
