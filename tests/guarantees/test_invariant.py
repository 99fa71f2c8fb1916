"""The certified invariant set S: the largest set of certified leaves that the nominal flow
cannot leave except into goal leaves (docs/guarantees.md, "Region of attraction")."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from lyapunov_policy import parse_scene
from lyapunov_policy.guarantees.certify import BLOCKED, CERTIFIED, GOAL, certify
from lyapunov_policy.guarantees.region import invariant_leaves
from lyapunov_policy.learning.lyapunov import LyapunovNet, LyapunovPolicy
from lyapunov_policy.policy import SpeedProfile
from tests.guarantees.test_certify import planted
from tests.scenes import block_scene


@pytest.fixture(scope="module")
def scene():
    return parse_scene(block_scene(), where="test:block")


def near_norm(scene, seed=0, gain=0.05, hidden=(16, 16)) -> LyapunovPolicy:
    torch.manual_seed(seed)
    net = LyapunovNet(scene.goal, 1.0, hidden, dtype=torch.float64)
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(gain)
    return LyapunovPolicy(net, SpeedProfile.for_scene(scene.velocity_limit, scene.scale))


def leaf_lookup(cert, scene):
    """A function mapping points (N, d) to the index of a leaf holding each (floor on the
    finest grid of the certificate)."""
    unit = np.asarray(cert.info["finest_boundary_cell"])
    lo = np.rint((cert.lower - scene.lower) / unit).astype(int)
    hi = np.rint((cert.upper - scene.lower) / unit).astype(int)
    label = np.full(tuple(hi.max(axis=0)), -1)
    for k, (a, b) in enumerate(zip(lo, hi, strict=True)):
        label[tuple(slice(i, j) for i, j in zip(a, b, strict=True))] = k
    assert (label >= 0).all()
    top = np.array(label.shape) - 1

    def find(x: np.ndarray) -> np.ndarray:
        i = np.clip(np.floor((x - scene.lower) / unit).astype(int), 0, top)
        return label[tuple(i.T)]

    return find


def check_rollouts_stay_and_arrive(cert, pol, scene, n=1500, seed=0):
    """Nominal Euler rollouts from points sampled in S stay in S ∪ goal leaves, free and
    within the limits, and enter a goal leaf within the certificate's step bound."""
    s_leaves = np.flatnonzero(cert.invariant_mask)
    assert len(s_leaves) > 10
    rng = np.random.default_rng(seed)
    pick = rng.choice(s_leaves, n)
    x = cert.lower[pick] + rng.random((n, 2)) * (cert.upper[pick] - cert.lower[pick])
    dt, eps = cert.settings["dt"], cert.settings["epsilon"]
    v_min = cert.value_lower[s_leaves].min()
    assert v_min > 0
    steps = math.ceil(math.log(v_min / pol.value(x).max()) / math.log(1 - eps)) + 1
    good = cert.invariant_mask | (cert.status == GOAL)
    find = leaf_lookup(cert, scene)
    arrived = np.zeros(n, dtype=bool)
    for _ in range(steps):
        arrived |= cert.status[find(x)] == GOAL
        if arrived.all():
            break
        move = ~arrived
        v0 = pol.value(x[move])
        x[move] = x[move] + dt * pol(x[move])
        assert np.all(pol.value(x[move]) <= (1 - eps) * v0)
        assert np.all(good[find(x[move])])
        assert np.all(scene.is_free(x[move]))
        assert np.all((x >= scene.lower) & (x <= scene.upper))
    assert arrived.all()


def test_invariant_set_is_sound_and_larger_than_the_sublevel_region(scene):
    pol = near_norm(scene)
    cert = certify(pol, scene, depth=4, cell_size=0.125)
    inv = cert.invariant_mask
    assert np.all(cert.status[inv] == CERTIFIED)
    # The block caps ρ (the flow from behind it runs into it); S keeps the cells beside it.
    assert cert.invariant_area > 3 * cert.region_of_attraction_area > 0
    check_rollouts_stay_and_arrive(cert, pol, scene)
    # The cells straight behind the block (the nominal flow crosses it) are not in S.
    behind = np.array([[0.2, 0.75], [0.25, 0.8]])
    assert not cert.in_region(behind, level="invariant").any()
    assert cert.in_region(np.array([[0.3, 0.3]]), level="invariant").all()
    assert cert.summary()["invariant_fraction"] == pytest.approx(
        cert.invariant_area / cert.free_area
    )


@pytest.mark.parametrize("ridge", [0, 1])
def test_invariant_set_of_planted_bad_functions_avoids_them(scene, ridge):
    # A negative strip (V < 0 on 0.3 < x < 0.5) and a spurious minimum: no point of S may flow
    # into either (the rollouts would stay or stop there).
    ridges = [
        [((1.0, 0.0), -0.6, -0.4, 1.5, 40.0)],
        [((1.0, 0.0), -0.45, -0.35, 0.15, 30.0), ((0.0, 1.0), 0.05, 0.15, 0.15, 30.0)],
    ][ridge]
    pol = planted(scene, ridges)
    cert = certify(pol, scene, depth=4, cell_size=0.125)
    if cert.invariant_mask.sum() > 10:
        check_rollouts_stay_and_arrive(cert, pol, scene, n=600)
    if ridge == 0:
        strip = np.array([[0.4, 0.2], [0.4, 0.5], [0.35, 0.3]])
        assert not cert.in_region(strip, level="invariant").any()


def test_invariant_leaves_remove_chains_into_bad_leaves_and_keep_chains_into_the_goal():
    # Five 0.2 m leaves in a row on a 5 × 1 mask: each certified leaf's reach box pokes into
    # its right neighbour; the rightmost is the goal (kept) or a blocked leaf (all removed).
    scene = parse_scene(block_scene(), where="test:block")
    m_lo = np.array([[i, 0] for i in range(5)])
    m_hi = m_lo + 1
    shape = np.array([5, 1])
    lo = np.array([[0.2 * i, 0.0] for i in range(5)])
    reach = (lo + np.array([0.05, 0.01]), lo + np.array([0.25, 0.99]))
    for last, kept in ((GOAL, 4), (BLOCKED, 0)):
        status = np.array([CERTIFIED] * 4 + [last])
        inv, sweeps = invariant_leaves(scene, m_lo, m_hi, status, reach, shape)
        assert inv.sum() == kept and not inv[4]
        assert sweeps == (0 if last == GOAL else 5)
    # A reach box that leaves the limits takes its leaf out, and the leaves flowing into it.
    status = np.array([CERTIFIED] * 4 + [GOAL])
    out = (reach[0].copy(), reach[1].copy())
    out[0][2, 1] = -0.01
    inv, _ = invariant_leaves(scene, m_lo, m_hi, status, out, shape)
    assert inv.tolist() == [False, False, False, True, False]
    # A reach box that only touches the next mask cell's face within 1e-12 still counts.
    touch = (reach[0].copy(), reach[1].copy())
    touch[1][:, 0] = lo[:, 0] + 0.2 - 1e-13
    status = np.array([CERTIFIED] * 4 + [BLOCKED])
    inv, _ = invariant_leaves(scene, m_lo, m_hi, status, touch, shape)
    assert not inv.any()
