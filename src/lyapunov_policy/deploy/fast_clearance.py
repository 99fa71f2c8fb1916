"""Compiled clearance of one position: twins of the library's exact kernels.

:func:`planar_clearance` is :meth:`~lyapunov_policy.scene.clearance.PlanarClearance.
components_one`; :func:`translational_clearance` is one row of
:class:`~lyapunov_policy.scene.clearance.TranslationalClearance` (2D or 3D). Both write the
signed distances sd (J,) m and the unit normals (J, d), obstacle to robot, into buffers.
"""

from __future__ import annotations

import math
from typing import Any

from lyapunov_policy.deploy.fast_jit import jit


@jit()
def planar_clearance(x: Any, table: Any, counts: Any, sd: Any, normals: Any) -> None:
    """Signed distances sd (J,) m and normals (J, 2) at x (2,) (twin of ``components_one``);
    ``table`` (J, M, 8) rows (n_x, n_y, offset, p0_x, p0_y, e_x, e_y, |e|²), ``counts`` (J,)
    the real facets of each obstacle."""  # pragma: no cover - compiled
    x0, x1 = x[0], x[1]
    for j in range(table.shape[0]):
        best = -math.inf
        kbest = 0
        for k in range(counts[j]):
            v = table[j, k, 0] * x0 + table[j, k, 1] * x1 - table[j, k, 2]
            if v > best:
                best, kbest = v, k
        f = table[j, kbest]
        rx, ry = x0 - f[3], x1 - f[4]
        t = (rx * f[5] + ry * f[6]) / f[7]
        t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
        dx, dy = rx - t * f[5], ry - t * f[6]
        dist = math.sqrt(dx * dx + dy * dy)
        if best <= 0.0 or 0.0 < t < 1.0 or dist < 1e-12:
            sd[j] = best if best <= 0.0 else dist
            normals[j, 0], normals[j, 1] = f[0], f[1]
        else:
            sd[j] = dist
            normals[j, 0], normals[j, 1] = dx / dist, dy / dist


@jit()
def translational_clearance(
    x: Any,
    fn: Any,
    fo: Any,
    p0: Any,
    e: Any,
    ee: Any,
    p0e: Any,
    p0p0: Any,
    tri: Any,
    sd: Any,
    normals: Any,
) -> None:
    """Signed distances sd (J,) and normals (J, d) at x (d,): facets fn (J, F, d) with offsets
    fo (J, F), edge segments p0 + t·e (J, S, d) with ee = e·e, p0e = p0·e, p0p0 = p0·p0 (J, S);
    3D triangles ``tri`` (J, T, 14): plane normal (3), c, then three (m (3), q) in-plane edge
    tests (2D: T = 0). The same selection arithmetic as the batched kernel."""  # pragma: no cover
    n_obs, n_f, d = fn.shape
    n_s = p0.shape[1]
    n_t = tri.shape[1]
    xx = 0.0
    for i in range(d):
        xx += x[i] * x[i]
    for j in range(n_obs):
        kf, depth = 0, -math.inf
        for k in range(n_f):
            v = -fo[j, k]
            for i in range(d):
                v += x[i] * fn[j, k, i]
            if v > depth:
                kf, depth = k, v
        ks, best, ts = 0, math.inf, 0.0
        for k in range(n_s):
            xe, xp = 0.0, 0.0
            for i in range(d):
                xe += x[i] * e[j, k, i]
                xp += x[i] * p0[j, k, i]
            xe -= p0e[j, k]
            t = min(max(xe / ee[j, k], 0.0), 1.0)
            d2 = xx - 2.0 * xp + p0p0[j, k] - 2.0 * t * xe + t * t * ee[j, k]
            if d2 < best:
                ks, best, ts = k, d2, t
        seg_d = math.sqrt(max(best, 0.0))
        kt, face_d, h_t = -1, math.inf, 0.0
        for k in range(n_t):
            h = -tri[j, k, 3]
            for i in range(3):
                h += x[i] * tri[j, k, i]
            inside = True
            for m in range(3):
                s = -tri[j, k, 7 + 4 * m]
                for i in range(3):
                    s += x[i] * tri[j, k, 4 + 4 * m + i]
                inside = inside and s >= -1e-12
            if inside and abs(h) < face_d:
                kt, face_d, h_t = k, abs(h), h
        surf2 = 0.0
        for i in range(d):
            if kt >= 0 and face_d < seg_d:
                diff = h_t * tri[j, kt, i]
            else:
                diff = x[i] - (p0[j, ks, i] + ts * e[j, ks, i])
            normals[j, i] = diff
            surf2 += diff * diff
        surf = math.sqrt(surf2)
        sd[j] = depth if depth <= 0.0 else surf
        for i in range(d):
            if depth <= 0.0 or surf < 1e-12:
                normals[j, i] = fn[j, kf, i]
            else:
                normals[j, i] /= surf
