"""The certified region of attraction of a certificate's leaves: the levels ρ and ρ_sublevel.

:see docs/guarantees.md#region-of-attraction for the claim and its proof.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.guarantees.bounds import IntervalLyapunov
from lyapunov_policy.guarantees.certificate import CERTIFIED, GOAL
from lyapunov_policy.numerics import FloatArray
from lyapunov_policy.scene.scene import Scene


def region_levels(
    ivl: IntervalLyapunov,
    scene: Scene,
    m_lo: NDArray[np.int64],
    m_hi: NDArray[np.int64],
    status: NDArray[np.int64],
    v_lo: FloatArray,
    reach: tuple[FloatArray, FloatArray],
    mask_shape: NDArray[np.int64],
) -> tuple[float, float]:
    """(ρ, ρ_sublevel) on a mask grid of ``mask_shape`` cells (docs: "Region of attraction").

    ``m_lo``/``m_hi`` (N, d): every leaf as the integer range [m_lo, m_hi) of mask cells that
    covers it; ``reach`` (N, d) ×2: per leaf, a box that holds every successor x + dt·π(x) of
    the leaf. Both are rounded outwards to whole mask cells, so "a bad leaf meets a reach box"
    is never missed (it may be reported for boxes that only come close: ρ is then lower).
    """
    cert = status == CERTIFIED
    bad = (status != CERTIFIED) & (status != GOAL)
    rho_sub = float(v_lo[bad].min()) if bad.any() else math.inf
    if not cert.any():
        return 0.0, 0.0
    unit = (scene.upper - scene.lower) / mask_shape
    r_lo, r_hi = reach[0][cert], reach[1][cert]
    # Cover of the certified cells' reach boxes on the mask grid (outwards to whole cells).
    lo = np.clip(np.floor((r_lo - scene.lower) / unit).astype(np.int64), 0, mask_shape)
    hi = np.clip(np.ceil((r_hi - scene.lower) / unit).astype(np.int64), 0, mask_shape)
    near_bad = _meets(_cover(lo, hi, mask_shape), m_lo[bad], m_hi[bad])
    rho = float(v_lo[bad][near_bad].min()) if near_bad.any() else math.inf
    # Reach boxes that leave the workspace: V must be at least ρ on the part outside.
    outside = _outside_parts(r_lo, r_hi, scene)
    if outside is not None:
        rho = min(rho, float(ivl.value_bounds(*outside).v_lo.min()))
    rho_sub = min(rho_sub, rho)
    return max(rho, 0.0), max(rho_sub, 0.0)


def invariant_leaves(
    scene: Scene,
    m_lo: NDArray[np.int64],
    m_hi: NDArray[np.int64],
    status: NDArray[np.int64],
    reach: tuple[FloatArray, FloatArray],
    mask_shape: NDArray[np.int64],
) -> tuple[NDArray[np.bool_], int]:
    """(N,) the leaves of the largest certified invariant set S, and the sweeps it took.

    S is the largest set of certified leaves whose reach boxes lie inside the workspace limits
    and meet no leaf outside S ∪ goal leaves (docs: "Region of attraction", the invariant
    set): start from every certified leaf, remove those whose reach box leaves the limits, then
    repeatedly those whose reach box meets a leaf that is neither goal nor in S, until nothing
    changes (the greatest fixed point). "Meets" is decided on the mask grid as for
    :func:`region_levels` (``m_lo``/``m_hi`` (N, d) the leaves' mask ranges, rounded outwards),
    the reach boxes (N, d) ×2 widened by 1e-9 of a mask cell before rounding outwards, so a
    contact is never missed (S can only come out smaller).
    """
    keep = status == CERTIFIED
    cert = np.flatnonzero(keep)
    if not len(cert):
        return keep, 0
    unit = (scene.upper - scene.lower) / mask_shape
    r_lo, r_hi = reach[0][cert], reach[1][cert]
    inside = np.all(r_lo >= scene.lower, axis=1) & np.all(r_hi <= scene.upper, axis=1)
    keep[cert[~inside]] = False
    lo = np.clip(np.floor((r_lo - scene.lower) / unit - 1e-9).astype(np.int64), 0, mask_shape)
    hi = np.clip(np.ceil((r_hi - scene.lower) / unit + 1e-9).astype(np.int64), 0, mask_shape)
    new = ~keep & (status != GOAL)  # the leaves that left S (or never were in it) last sweep
    cover = np.zeros(tuple(int(f) for f in mask_shape), dtype=np.int64)
    sweeps = 0
    while new.any():
        sweeps += 1
        cover |= _cover(m_lo[new], m_hi[new], mask_shape)
        alive = np.flatnonzero(keep[cert])
        hit = _meets(cover, lo[alive], hi[alive])
        new = np.zeros_like(keep)
        new[cert[alive[hit]]] = True
        keep &= ~new
    return keep, sweeps


def _cover(
    lo: NDArray[np.int64], hi: NDArray[np.int64], shape: NDArray[np.int64]
) -> NDArray[np.int64]:
    """0/1 mask (``shape``) of the union of the integer boxes [lo, hi) (M, d) (a difference
    array summed along every axis)."""
    d = lo.shape[1]
    diff = np.zeros(tuple(int(f) + 1 for f in shape), dtype=np.int32)
    for corner in itertools.product((0, 1), repeat=d):
        sign = (-1) ** sum(corner)
        at = tuple(np.where(np.array(corner)[:, None] == 1, hi.T, lo.T))
        np.add.at(diff, at, sign)
    cover = diff
    for ax in range(d):
        cover = np.cumsum(cover, axis=ax)
    return (cover[tuple(slice(0, int(f)) for f in shape)] > 0).astype(np.int64)


def _meets(
    cover: NDArray[np.int64], b_lo: NDArray[np.int64], b_hi: NDArray[np.int64]
) -> NDArray[np.bool_]:
    """(K,) whether each integer box [b_lo, b_hi) (K, d) meets ``cover`` (an integral image)."""
    d = cover.ndim
    integral = np.zeros(tuple(int(f) + 1 for f in cover.shape), dtype=np.int64)
    integral[tuple(slice(1, None) for _ in range(d))] = cover
    for ax in range(d):
        integral = np.cumsum(integral, axis=ax)
    total = np.zeros(len(b_lo), dtype=np.int64)
    for corner in itertools.product((0, 1), repeat=d):
        sign = (-1) ** (d - sum(corner))
        at = tuple(np.where(np.array(corner)[:, None] == 1, b_hi.T, b_lo.T))
        total += sign * integral[at]
    return np.asarray(total > 0)


def _outside_parts(
    r_lo: FloatArray, r_hi: FloatArray, scene: Scene
) -> tuple[FloatArray, FloatArray] | None:
    """The slabs (lo, hi) (K, d) of the boxes [r_lo, r_hi] (M, d) beyond each workspace limit,
    or None when every box lies inside the limits."""
    slabs_lo, slabs_hi = [], []
    for ax in range(r_lo.shape[1]):
        out = r_lo[:, ax] < scene.lower[ax]
        if out.any():
            a, b = r_lo[out].copy(), r_hi[out].copy()
            b[:, ax] = scene.lower[ax]
            slabs_lo.append(a)
            slabs_hi.append(b)
        out = r_hi[:, ax] > scene.upper[ax]
        if out.any():
            a, b = r_lo[out].copy(), r_hi[out].copy()
            a[:, ax] = scene.upper[ax]
            slabs_lo.append(a)
            slabs_hi.append(b)
    if not slabs_lo:
        return None
    return np.concatenate(slabs_lo), np.concatenate(slabs_hi)


__all__ = ["invariant_leaves", "region_levels"]
