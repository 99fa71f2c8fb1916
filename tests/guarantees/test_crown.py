"""The forward linear relaxations through the tanh network: sound at dense samples, tighter
than interval propagation, and what they give the certificate."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lyapunov_policy import parse_scene
from lyapunov_policy.guarantees.certify import certify
from lyapunov_policy.guarantees.crown import linear_bounds, tanh_relaxation
from lyapunov_policy.guarantees.intervals import interval_network
from lyapunov_policy.learning.lyapunov import LyapunovNet
from tests.guarantees.test_certify import random_policy, samples_in
from tests.scenes import block_scene


@pytest.fixture(scope="module")
def scene():
    return parse_scene(block_scene(), where="test:block")


def network(d: int, gain: float, hidden=(16, 16, 16), seed=4) -> LyapunovNet:
    torch.manual_seed(seed)
    net = LyapunovNet(np.full(d, 0.5), 1.0, hidden, dtype=torch.float64)
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(gain)
    return net


def pre_activations(net: LyapunovNet, u: np.ndarray) -> list[np.ndarray]:
    """Every hidden layer's pre-activations (N, n_k) and φ (N, 1), float64, at points u."""
    out, h = [], u
    layers = net.layers()
    for w, b in layers[:-1]:
        z = h @ w + b
        out.append(z)
        h = np.tanh(z)
    return [*out, h @ layers[-1][0] + layers[-1][1]]


def test_the_tanh_relaxation_holds_on_dense_grids_of_every_kind_of_range():
    rng = np.random.default_rng(0)
    centre = rng.normal(0, 3, 400)
    width = np.concatenate([np.full(100, 1e-12), 10 ** rng.uniform(-9, 1.5, 300)])
    lo, hi = centre - width / 2, centre + width / 2
    alpha, b_lo, b_hi = tanh_relaxation(lo, hi)
    assert np.all((alpha >= 0) & (alpha <= 1)) and np.all(b_lo <= b_hi)
    z = lo[:, None] + (hi - lo)[:, None] * np.linspace(0, 1, 2001)[None]
    t = np.tanh(z)
    assert np.all(t >= alpha[:, None] * z + b_lo[:, None])
    assert np.all(t <= alpha[:, None] * z + b_hi[:, None])
    # The gap shrinks with the square of the range (IBP's with the range itself).
    c = rng.normal(0, 1, 100)
    gaps = [np.median(np.subtract(*tanh_relaxation(c - w, c + w)[:0:-1])) for w in (1e-2, 1e-3)]
    assert gaps[1] < gaps[0] / 50


@pytest.mark.parametrize(("gain", "d"), [(1.0, 2), (3.0, 2), (2.0, 3)])
def test_linear_bounds_hold_at_dense_samples_and_are_tighter_than_intervals(gain, d):
    net = network(d, gain)
    layers = net.layers()
    rng = np.random.default_rng(d)
    lo = rng.uniform(-0.6, 0.5, (120, d))
    hi = lo + rng.uniform(1e-5, 0.3, (120, d))
    p_lo, p_hi, ranges = linear_bounds(layers, lo, hi)
    x = samples_in(lo, hi, 300, rng)
    values = pre_activations(net, x.reshape(-1, d))
    for (z_lo, z_hi), z in zip(ranges, values[:-1], strict=True):
        z = z.reshape(120, -1, z.shape[1])
        assert np.all(z >= z_lo[:, None]) and np.all(z <= z_hi[:, None])
    phi = values[-1].reshape(120, -1)
    assert np.all(phi >= p_lo[:, None]) and np.all(phi <= p_hi[:, None])
    i_lo, i_hi, _, _ = interval_network(layers, lo, hi, gradient=False)
    # Never wider than the intervals (they are intersected), much narrower on small boxes.
    assert np.all(p_hi - p_lo <= (i_hi - i_lo) * (1 + 1e-9) + 1e-12)
    small = np.max(hi - lo, axis=1) < 0.05
    assert np.median(((p_hi - p_lo) / (i_hi - i_lo))[small]) < 0.5


def test_linear_bounds_are_exact_up_to_rounding_on_a_point():
    net = network(3, 2.0)
    u = np.array([[0.1, -0.2, 0.3], [0.0, 0.0, 0.0]])
    p_lo, p_hi, _ = linear_bounds(net.layers(), u, u)
    phi = pre_activations(net, u)[-1][:, 0]
    assert np.all(p_lo <= phi) and np.all(phi <= p_hi) and np.max(p_hi - p_lo) < 1e-9


def test_relaxed_certificates_certify_more_of_the_free_cells(scene):
    """At the same depth, the relaxations certify more than the Taylor forms alone (their
    soundness at samples, and planted functions refuted with them: the tests of
    test_certify.py, parametrized on the mode)."""
    pol = random_policy(scene, (32, 32, 32), seed=2, gain=1.5)
    plain = certify(pol, scene, depth=0, cell_size=0.125, boundary_depth=0, linear="off")
    for mode in ("fallback", "always"):
        relaxed = certify(pol, scene, depth=0, cell_size=0.125, boundary_depth=0, linear=mode)
        assert relaxed.certified_fraction > plain.certified_fraction + 0.2  # 0.79 against 0.52
        assert np.all(relaxed.status[plain.status == 0] == 0)  # certified stays certified
