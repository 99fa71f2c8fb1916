"""The certificate: sound interval bounds, known-good functions certified, planted ones not."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch

from lyapunov_policy import parse_scene
from lyapunov_policy.avoidance.modulation import ModulatedPolicy
from lyapunov_policy.errors import SettingsError
from lyapunov_policy.guarantees.certify import (
    BLOCKED,
    BOUNDARY,
    CERTIFIED,
    GOAL,
    REFUTED,
    CertificateError,
    CertifySettings,
    IntervalLyapunov,
    certify,
    certify_settings,
    interval_network,
    interval_network_hessian,
)
from lyapunov_policy.learning.lyapunov import LyapunovNet, LyapunovPolicy
from lyapunov_policy.policy import AttractorPolicy, SpeedProfile
from tests.scenes import block_scene

SCENE = block_scene()


@pytest.fixture(scope="module")
def scene():
    return parse_scene(SCENE, where="test:block")


def policy_of(net: LyapunovNet, scene) -> LyapunovPolicy:
    return LyapunovPolicy(net, SpeedProfile.for_scene(scene.velocity_limit, scene.scale))


def random_policy(scene, hidden=(16, 16), seed=0, gain=1.0) -> LyapunovPolicy:
    torch.manual_seed(seed)
    net = LyapunovNet(scene.goal, 1.0, hidden, dtype=torch.float64)
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(gain)
    return policy_of(net, scene)


def planted(scene, ridges) -> LyapunovPolicy:
    """φ(u) = −Σ depth·(tanh(k(n·u − a)) − tanh(k(n·u − b)))/2: a dip along each strip
    a < n·u < b; deep enough, V = φ − φ(0) + ‖u‖ is negative there by construction."""
    net = LyapunovNet(scene.goal, 1.0, (2 * len(ridges),), dtype=torch.float64)
    w, b, out = [], [], []
    for n, lo, hi, depth, k in ridges:
        n = np.asarray(n, dtype=np.float64)
        w += [k * n, k * n]
        b += [-k * lo, -k * hi]
        out += [-depth / 2, depth / 2]
    net.load_arrays(
        {
            "hidden_layers.0.weight": np.array(w),
            "hidden_layers.0.bias": np.array(b),
            "output.weight": np.array([out]),
            "output.bias": np.zeros(1),
        }
    )
    return policy_of(net, scene)


# ---------------------------------------------------------------------------------------------
# Soundness of the interval bounds
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("linear", [False, True])
@pytest.mark.parametrize("gain", [1.0, 3.0])
def test_value_and_gradient_bounds_hold_at_dense_samples_inside_every_box(scene, gain, linear):
    pol = random_policy(scene, (16, 16, 16), seed=1, gain=gain)
    ivl = IntervalLyapunov(pol, linear=linear)
    rng = np.random.default_rng(0)
    lo = rng.uniform(-0.1, 1.0, (150, 2))
    hi = lo + rng.uniform(1e-4, 0.2, (150, 2))
    vb = ivl.value_bounds(lo, hi)
    x = lo[:, None, :] + (hi - lo)[:, None, :] * rng.uniform(0, 1, (150, 400, 2))
    corners = np.stack([lo, hi, np.c_[lo[:, 0], hi[:, 1]], np.c_[hi[:, 0], lo[:, 1]]], 1)
    x = np.concatenate([x, corners], axis=1)  # (150, 404, 2): corners are the usual extremes
    v, g = pol.value_and_gradient(x.reshape(-1, 2))
    v, g = v.reshape(150, -1), g.reshape(150, -1, 2)
    assert np.all(v >= vb.v_lo[:, None]) and np.all(v <= vb.v_hi[:, None])
    has = np.all(np.isfinite(vb.g_lo), axis=1)  # boxes without the goal
    assert has.sum() > 100
    assert np.all(g[has] >= vb.g_lo[has, None, :]) and np.all(g[has] <= vb.g_hi[has, None, :])
    # The bounds are not vacuous: small boxes give tight intervals.
    small = np.prod(hi - lo, axis=1) < 1e-4
    assert np.median((vb.v_hi - vb.v_lo)[small]) < 0.05


def test_interval_network_is_exact_on_a_point_up_to_the_rounding_margin(scene):
    pol = random_policy(scene, (8, 8))
    layers = pol.net.layers()
    u = np.array([[0.1, -0.2], [0.0, 0.0], [-0.5, 0.7]])
    p_lo, p_hi, d_lo, d_hi = interval_network(layers, u, u)
    phi = pol.net.phi(torch.as_tensor(u)).numpy()
    assert np.all(p_lo <= phi) and np.all(phi <= p_hi)
    assert np.max(p_hi - p_lo) < 1e-9
    assert d_lo is not None and d_hi is not None and np.max(d_hi - d_lo) < 1e-9


def autograd_derivatives(pol: LyapunovPolicy, x: np.ndarray):
    """V (N,), ∇V (N, d), ∇²V (N, d, d) in float64 by autograd (the reference)."""
    xt = torch.tensor(x, dtype=torch.float64, requires_grad=True)
    v = pol.net(xt)
    (g,) = torch.autograd.grad(v.sum(), xt, create_graph=True)
    rows = [torch.autograd.grad(g[:, i].sum(), xt, retain_graph=True)[0] for i in range(x.shape[1])]
    return v.detach().numpy(), g.detach().numpy(), torch.stack(rows, 1).detach().numpy()


def samples_in(lo: np.ndarray, hi: np.ndarray, k: int, rng) -> np.ndarray:
    """(B, k + 2^d, d): k uniform samples and the corners of every box."""
    n, d = lo.shape
    x = lo[:, None, :] + (hi - lo)[:, None, :] * rng.uniform(0, 1, (n, k, d))
    corners = [np.where(np.array(c, dtype=bool), hi, lo) for c in np.ndindex(*([2] * d))]
    return np.concatenate([x, np.stack(corners, 1)], axis=1)


def test_hessian_of_the_network_matches_finite_differences_and_is_tight_on_a_point(scene):
    pol = random_policy(scene, (8, 8), seed=3, gain=2.0)
    layers = pol.net.layers()
    u = np.array([[0.1, -0.2], [-0.5, 0.7], [0.3, 0.3]])
    p_lo, p_hi, g_lo, g_hi, h_lo, h_hi = interval_network_hessian(layers, u, u)
    assert np.max(h_hi - h_lo) < 1e-9 and np.max(g_hi - g_lo) < 1e-9
    # Central differences of the (point) gradient bounds, float64.
    step = 1e-6
    for i in range(2):
        e = np.zeros(2)
        e[i] = step
        _, _, a, _, _, _ = interval_network_hessian(layers, u + e, u + e)
        _, _, b, _, _, _ = interval_network_hessian(layers, u - e, u - e)
        np.testing.assert_allclose(h_lo[:, i, :], (a - b) / (2 * step), atol=1e-6)
    phi = pol.net.phi(torch.as_tensor(u)).numpy()
    assert np.all(p_lo <= phi) and np.all(phi <= p_hi)


@pytest.mark.parametrize("linear", [False, True])
@pytest.mark.parametrize(("gain", "d"), [(1.0, 2), (3.0, 2), (2.0, 3)])
def test_second_order_bounds_hold_at_dense_samples_inside_every_box(scene, gain, d, linear):
    # V, ∇V and ∇²V (the tanh network and the norm term) at samples and corners of 120 boxes
    # of widths 1e-4 to 0.2 m lie inside the bounds of IntervalLyapunov.second_order.
    torch.manual_seed(4)
    net = LyapunovNet(np.full(d, 0.5), 1.0, (16, 16, 16), dtype=torch.float64)
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(gain)
    pol = LyapunovPolicy(net, SpeedProfile(0.5, 0.05))
    ivl = IntervalLyapunov(pol, chunk=50, linear=linear)  # several chunks
    rng = np.random.default_rng(d)
    lo = rng.uniform(-0.1, 1.0, (120, d))
    hi = lo + rng.uniform(1e-4, 0.2, (120, d))
    b = ivl.second_order(lo, hi)
    x = samples_in(lo, hi, 200, rng)
    v, g, h = autograd_derivatives(pol, x.reshape(-1, d))
    v, g, h = v.reshape(120, -1), g.reshape(120, -1, d), h.reshape(120, -1, d, d)
    assert np.all(v >= b.v_lo[:, None]) and np.all(v <= b.v_hi[:, None])
    has = np.all(np.isfinite(b.g_lo), axis=1)
    assert has.sum() > 100
    assert np.all(g[has] >= b.g_lo[has, None]) and np.all(g[has] <= b.g_hi[has, None])
    assert np.all(h[has] >= b.h_lo[has, None]) and np.all(h[has] <= b.h_hi[has, None])
    assert np.all(np.isnan(b.h_lo[~has]))  # boxes that hold the goal: no derivatives
    # Not vacuous: the Hessian interval shrinks with the box (10× smaller boxes, ≥ 5× tighter).
    centre = rng.uniform(0.0, 0.4, (50, d))
    wide = ivl.second_order(centre - 5e-3, centre + 5e-3)
    narrow = ivl.second_order(centre - 5e-4, centre + 5e-4)
    ratio = np.median(narrow.h_hi - narrow.h_lo) / np.median(wide.h_hi - wide.h_lo)
    assert ratio < 0.2


@pytest.mark.parametrize("linear", [False, True])
def test_taylor_cell_bounds_hold_at_samples(scene, linear):
    # The second-order V bounds and the decrease bound of a cell contain the point values.
    from lyapunov_policy.guarantees.bounds import _taylor_cells

    pol = random_policy(scene, (16, 16), seed=5, gain=2.0)
    ivl = IntervalLyapunov(pol, linear=linear)
    rng = np.random.default_rng(2)
    lo = rng.uniform(0.0, 0.6, (200, 2))
    hi = lo + rng.uniform(1e-3, 0.05, (200, 2))
    dt, eps = 0.01, 1e-3
    cb = _taylor_cells(ivl, pol, lo, hi, dt, eps)
    x = samples_in(lo, hi, 200, rng)
    flat = x.reshape(-1, 2)
    v = pol.value(flat).reshape(200, -1)
    step = dt * pol(flat)
    v1 = pol.value(flat + step).reshape(200, -1)
    step = step.reshape(200, -1, 2)
    assert np.all(v >= cb.v_lo[:, None]) and np.all(v <= cb.v_hi[:, None])
    fin = np.isfinite(cb.decrease)
    assert fin.sum() > 100
    assert np.all((v1 - (1 - eps) * v)[fin] <= cb.decrease[fin, None])
    assert np.all(step >= cb.step_lo[:, None]) and np.all(step <= cb.step_hi[:, None])


def test_quadratic_form_bounds_hold_for_random_matrices_and_steps():
    from lyapunov_policy.guarantees.bounds import _quadratic_range, _step_curvature

    rng = np.random.default_rng(3)
    n, d = 300, 3
    a = rng.normal(size=(n, d, d))
    a = a + a.transpose(0, 2, 1)
    w = rng.uniform(0, 1, (n, d, d))
    w = w + w.transpose(0, 2, 1)
    h_lo, h_hi = a - w, a + w
    r = rng.uniform(0, 1, (n, d))
    d_lo = rng.normal(size=(n, d))
    d_hi = d_lo + rng.uniform(0, 1, (n, d))
    length = np.linalg.norm(np.maximum(np.abs(d_lo), np.abs(d_hi)), axis=1)
    q_lo, q_hi = _quadratic_range(h_lo, h_hi, r)
    curv = _step_curvature(h_lo, h_hi, d_lo, d_hi, length)
    for _ in range(50):
        t = rng.uniform(0, 1, (n, d, d))
        hm = h_lo + (h_hi - h_lo) * 0.5 * (t + t.transpose(0, 2, 1))  # symmetric, in the box
        delta = r * rng.uniform(-1, 1, (n, d))
        q = np.einsum("ni,nij,nj->n", delta, hm, delta)
        assert np.all(q >= q_lo) and np.all(q <= q_hi)
        step = d_lo + (d_hi - d_lo) * rng.uniform(0, 1, (n, d))
        assert np.all(np.einsum("ni,nij,nj->n", step, hm, step) <= curv)


@pytest.mark.parametrize(
    ("bound", "linear"),
    [("taylor", "fallback"), ("taylor", "always"), ("taylor", "off"), ("interval", "fallback")],
)
def test_decrease_certified_cells_really_decrease_at_samples(scene, bound, linear):
    pol = random_policy(scene, (16, 16), seed=2, gain=2.0)
    cert = certify(pol, scene, depth=3, cell_size=0.125, bound=bound, linear=linear)
    cells = np.flatnonzero(cert.status == CERTIFIED)
    assert len(cells) > 50
    rng = np.random.default_rng(1)
    pick = rng.choice(cells, 50, replace=False)
    lo, hi = cert.lower[pick], cert.upper[pick]
    x = (lo[:, None, :] + (hi - lo)[:, None, :] * rng.uniform(0, 1, (50, 200, 2))).reshape(-1, 2)
    dt, eps = cert.settings["dt"], cert.settings["epsilon"]
    v = pol.value(x)
    v1 = pol.value(x + dt * pol(x))
    assert np.all(v > 0)
    assert np.all(v1 <= (1 - eps) * v)
    assert np.all(scene.is_free(x))


# ---------------------------------------------------------------------------------------------
# Known-good and planted functions
# ---------------------------------------------------------------------------------------------


def test_small_weights_give_nearly_the_norm_and_are_certified_nearly_everywhere(scene):
    # φ with tiny weights: V ≈ ‖x − x_g‖/s, a Lyapunov function everywhere except the goal.
    pol = random_policy(scene, (16, 16), gain=0.05)
    cert = certify(pol, scene, depth=4, cell_size=0.125)
    assert cert.certified_fraction > 0.99
    counts = cert.counts()
    assert counts["refuted"] == 0 and counts["goal"] >= 1
    assert cert.info["goal_reach_radius"] < 0.02 + 2 * np.linalg.norm(cert.info["finest_cell"])
    # ρ: V ≈ ‖x − x_g‖ and the nearest bad region (the block, the limits) is > 0.08 m away.
    assert 0.05 < cert.rho <= cert.value_lower[cert.status == BLOCKED].max()
    assert cert.rho_sublevel <= cert.rho
    # The region {V < ρ} holds no refuted, boundary or blocked cell next to certified ones:
    # sampled points of the free space with V < ρ lie in certified or goal cells.
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (4000, 2))
    x = x[pol.value(x) < cert.rho_sublevel]
    inside = np.all(
        (x[:, None, :] >= cert.lower[None]) & (x[:, None, :] <= cert.upper[None]), axis=2
    )
    ok = inside & np.isin(cert.status, [CERTIFIED, GOAL])[None]
    assert len(x) > 50 and np.all(ok.any(axis=1))


@pytest.mark.parametrize("linear", ["off", "always"])
def test_planted_negative_strip_is_refuted_and_never_certified(scene, linear):
    # V < 0 on the strip 0.3 < x < 0.5 (u_x in (−0.6, −0.4)) by construction.
    pol = planted(scene, [([1.0, 0.0], -0.6, -0.4, 2.0, 40.0)])
    assert pol.value(np.array([0.4, 0.2])) < 0
    cert = certify(pol, scene, depth=3, cell_size=0.125, linear=linear)
    counts = cert.counts()
    assert counts["refuted"] > 0 and counts["certified"] > 0
    in_strip = (cert.upper[:, 0] > 0.32) & (cert.lower[:, 0] < 0.48)
    assert not np.any(in_strip & (cert.status == CERTIFIED))
    assert np.any(in_strip & (cert.status == REFUTED))
    kinds = set(cert.counterexample_kinds.tolist())
    assert "nonpositive" in kinds
    assert np.all(pol.value(cert.counterexamples[cert.counterexample_kinds == "nonpositive"]) <= 0)
    assert cert.rho == 0.0  # refuted cells with V < 0 touch certified ones
    assert cert.certified_fraction < 0.9


@pytest.mark.parametrize("linear", ["off", "always"])
def test_planted_spurious_minimum_is_not_certified_around_it(scene, linear):
    # Two shallow crossing dips make a local minimum of V near x = (0.6, 0.4).
    pol = planted(
        scene, [([1.0, 0.0], -0.5, -0.3, 0.12, 60.0), ([0.0, 1.0], -0.3, -0.1, 0.12, 60.0)]
    )
    cert = certify(pol, scene, depth=3, cell_size=0.125, linear=linear)
    # Locate the minimum by brute force: the lowest V in its basin.
    xs = np.stack(np.meshgrid(np.linspace(0.5, 0.7, 201), np.linspace(0.3, 0.5, 201)), -1)
    xs = xs.reshape(-1, 2)
    x_min = xs[np.argmin(pol.value(xs))]
    assert np.linalg.norm(x_min - scene.goal) > 0.2
    holds = np.all((cert.lower <= x_min) & (cert.upper >= x_min), axis=1)
    assert holds.any() and not np.any(holds & (cert.status == CERTIFIED))


# ---------------------------------------------------------------------------------------------
# Output, bad input, CLI
# ---------------------------------------------------------------------------------------------


def test_statuses_respect_the_free_space_and_areas_add_up(scene):
    pol = random_policy(scene, (8,), gain=0.1)
    cert = certify(pol, scene, depth=2, cell_size=0.125)
    total = float(np.prod(scene.upper - scene.lower))
    assert cert.areas.sum() == pytest.approx(total, rel=1e-9)
    centre = 0.5 * (cert.lower + cert.upper)
    free = np.isin(cert.status, [CERTIFIED, GOAL, REFUTED])
    assert np.all(scene.min_distance(centre[free]) >= scene.safety_distance)
    assert np.all(scene.min_distance(centre[cert.status == BLOCKED]) < scene.safety_distance)


def test_max_cells_stops_the_refinement_and_keeps_a_partition(scene):
    pol = random_policy(scene, (8,), gain=2.0)
    full = certify(pol, scene, depth=3, cell_size=0.125)
    cut = certify(pol, scene, depth=3, cell_size=0.125, max_cells=200)
    assert cut.info["stopped_at_max_cells"] and not full.info["stopped_at_max_cells"]
    assert cut.info["cells_evaluated"] <= 200 < full.info["cells_evaluated"]
    total = float(np.prod(scene.upper - scene.lower))
    assert cut.areas.sum() == pytest.approx(total, rel=1e-9)
    assert cut.area_by_status()["certified"] <= full.area_by_status()["certified"] + 1e-12
    quick = certify(pol, scene, depth=3, cell_size=0.125, time_budget=1e-9)
    assert quick.info["stopped_at_time_budget"] and not full.info["stopped_at_time_budget"]
    assert len(quick.status) == 64  # the base grid only: no level was split
    assert quick.areas.sum() == pytest.approx(total, rel=1e-9)


def test_taylor_bound_certifies_more_than_first_order_intervals(scene):
    pol = random_policy(scene, (16, 16), seed=2, gain=2.0)
    # Without the linear relaxations (which tighten both: test_crown.py).
    taylor = certify(pol, scene, depth=3, cell_size=0.125, boundary_depth=0, linear="off")
    first = certify(
        pol, scene, depth=3, cell_size=0.125, boundary_depth=0, bound="interval", linear="off"
    )
    assert taylor.info["bound"] == "taylor" and first.info["bound"] == "interval"
    assert taylor.certified_fraction > first.certified_fraction + 0.01
    # Same partition rules: the free area (certified + refuted + undecided + goal) agrees.
    assert taylor.free_area == pytest.approx(first.free_area, rel=1e-12)


def test_boundary_cells_are_split_further_and_bound_the_free_area(scene):
    pol = random_policy(scene, (8,), gain=0.1)
    flat = certify(pol, scene, depth=2, cell_size=0.125, boundary_depth=0)
    deep = certify(pol, scene, depth=2, cell_size=0.125, boundary_depth=2)
    side = lambda c, k: (c.upper - c.lower)[c.status == k, 0]  # noqa: E731
    assert side(deep, BOUNDARY).max() == pytest.approx(side(flat, BOUNDARY).max() / 4)
    assert side(deep, REFUTED).size == 0 or side(deep, REFUTED).min() >= side(deep, BOUNDARY).max()
    a, b = flat.area_by_status(), deep.area_by_status()
    assert b["boundary"] < 0.5 * a["boundary"]
    assert b["certified"] > a["certified"]
    for c in (flat, deep):
        assert c.certified_fraction_lower <= c.certified_fraction
        total = c.free_area + c.area_by_status()["boundary"]
        assert c.certified_fraction_lower == pytest.approx(c.area_by_status()["certified"] / total)
    # The true free area (dense samples) lies between the proven-free and the non-blocked area.
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (40_000, 2))
    free = scene.is_free(x).mean()
    assert deep.free_area - 0.01 <= free <= deep.free_area + b["boundary"] + 0.01


def test_three_dimensional_scene_is_certified_soundly():
    scene3 = parse_scene(
        """
name = "box3"
dimension = 3
goal = [0.8, 0.5, 0.5]
lower = [0.0, 0.0, 0.0]
upper = [1.0, 1.0, 1.0]
velocity_limit = 0.5
safety_distance = 0.02
[robot]
box = { center = [0.0, 0.0, 0.0], size = [0.04, 0.04, 0.04] }
[[obstacles]]
name = "block"
box = { center = [0.4, 0.5, 0.5], size = [0.2, 0.2, 0.2] }
[demonstrations]
grid_step = 0.25
[evaluation]
dt = 0.01
steps = 300
tolerance = 0.03
""",
        where="test:box3",
    )
    torch.manual_seed(0)
    net = LyapunovNet(scene3.goal, 1.0, (8, 8), dtype=torch.float64)
    pol = LyapunovPolicy(net, SpeedProfile.for_scene(scene3.velocity_limit, scene3.scale))
    cert = certify(pol, scene3, depth=1, cell_size=0.25, boundary_depth=1)
    assert cert.areas.sum() == pytest.approx(1.0, rel=1e-9)
    cells = np.flatnonzero(cert.status == CERTIFIED)
    assert cert.certified_fraction > 0.9 and len(cells) > 20
    rng = np.random.default_rng(0)
    x = samples_in(cert.lower[cells], cert.upper[cells], 20, rng).reshape(-1, 3)
    dt, eps = cert.settings["dt"], cert.settings["epsilon"]
    v = pol.value(x)
    assert np.all(v > 0) and np.all(pol.value(x + dt * pol(x)) <= (1 - eps) * v)
    assert np.all(scene3.is_free(x))


def test_splitting_certified_cells_at_the_edges_tightens_rho(scene):
    # A large certified cell at the limits has a direction box wide enough to poke out of the
    # workspace; its children (certified by inheritance) have tighter reach boxes.
    pol = random_policy(scene, (16, 16), gain=0.05)
    flat = certify(pol, scene, depth=3, cell_size=0.125, reach_depth=0)
    split = certify(pol, scene, depth=3, cell_size=0.125)
    a, b = flat.area_by_status(), split.area_by_status()
    assert b["certified"] >= a["certified"] - 1e-12
    assert split.rho > flat.rho
    assert len(split.status) > len(flat.status)


def test_a_coarser_region_of_attraction_mask_only_lowers_rho(scene, monkeypatch):
    import lyapunov_policy.guarantees.levels as levels_module

    pol = random_policy(scene, (16, 16), gain=0.05)
    fine = certify(pol, scene, depth=3, cell_size=0.125)
    monkeypatch.setattr(levels_module, "MASK_CELLS", 16 * 16)
    coarse = certify(pol, scene, depth=3, cell_size=0.125)
    assert fine.info["mask_grid"] == [64, 64] and coarse.info["mask_grid"] == [16, 16]
    assert np.array_equal(fine.status, coarse.status)
    assert 0 < coarse.rho <= fine.rho
    monkeypatch.setattr(levels_module, "MASK_CELLS", 8)
    with pytest.raises(CertificateError, match="too fine"):
        certify(pol, scene, depth=1, cell_size=0.125)


def test_certificate_is_deterministic_and_saves_json(scene, tmp_path):
    pol = random_policy(scene, (8,), gain=0.5)
    a = certify(pol, scene, depth=2, cell_size=0.25)
    b = certify(pol, scene, depth=2, cell_size=0.25)
    assert np.array_equal(a.status, b.status) and a.rho == b.rho
    path = a.save(tmp_path / "c.json")
    data = json.loads(path.read_text())
    assert data["counts"] == a.counts()
    assert len(data["leaves"]["status"]) == len(a.status)


def test_saved_json_is_strict_json(scene, tmp_path):
    # A level without any bad leaf is +inf in memory and null (not Infinity) in the file.
    cert = certify(random_policy(scene, (8,), gain=0.5), scene, depth=1, cell_size=0.25)
    cert = dataclasses.replace(cert, rho=math.inf)
    text = cert.save(tmp_path / "c.json").read_text()

    def no_constants(name):
        raise AssertionError(f"non-standard JSON constant {name}")

    data = json.loads(text, parse_constant=no_constants)
    assert data["rho"] is None and data["rho_sublevel"] == cert.rho_sublevel


def test_settings_are_checked_on_every_construction():
    assert certify_settings(bound="interval", depth=3) == CertifySettings(bound="interval", depth=3)
    s = CertifySettings(cell_size=0.1)
    assert CertifySettings.from_dict(s.to_dict()) == s
    for bad in ({"depth": 17}, {"pieces": 0}, {"epsilon": 1.0}, {"bound": "crown"}):
        with pytest.raises(SettingsError, match=next(iter(bad))):
            CertifySettings(**bad)
        with pytest.raises(SettingsError, match=next(iter(bad))):
            s.replace(**bad)


def test_modulated_policy_is_certified_through_its_nominal_policy(scene):
    pol = random_policy(scene, (8,), gain=0.1)
    a = certify(pol, scene, depth=1, cell_size=0.25)
    b = certify(ModulatedPolicy(pol, scene), scene, depth=1, cell_size=0.25)
    assert np.array_equal(a.status, b.status)


def test_bad_input_raises(scene):
    with pytest.raises(CertificateError, match="Lyapunov network"):
        certify(AttractorPolicy(scene.goal, SpeedProfile(0.5, 0.05)), scene)
    pol = random_policy(scene, (8,))
    with pytest.raises(SettingsError, match="depth"):
        certify(pol, scene, depth=-1)
    with pytest.raises(SettingsError, match="boundary_depth"):
        certify(pol, scene, boundary_depth=9)
    with pytest.raises(SettingsError, match="bound must be one of"):
        certify(pol, scene, bound="crown")
    with pytest.raises(SettingsError, match="unknown setting"):
        certify(pol, scene, resolution=3)


def test_cell_batches_do_not_change_the_certificate(scene):
    """The cell bounds run in batches of ``cell_batch`` (bounded memory): any batch size gives
    the same leaves, statuses and V bounds."""
    pol = random_policy(scene, (16, 16), gain=0.05)
    whole = certify(pol, scene, depth=3, cell_size=0.125)
    small = certify(pol, scene, depth=3, cell_size=0.125, cell_batch=97)
    for name in ("lower", "upper", "status", "value_lower", "value_upper"):
        np.testing.assert_array_equal(getattr(small, name), getattr(whole, name))
    assert small.rho == whole.rho


def test_speed_bounds_hold_with_a_learned_speed(scene):
    """σ(x) ∈ [floor, 1] scales the speed: the cell bounds must hold the true ‖π(x)‖."""
    from lyapunov_policy.guarantees.bounds import _speed_bounds
    from lyapunov_policy.policy.speed import LearnedSpeed

    rng = np.random.default_rng(3)
    base = random_policy(scene)
    learned = LearnedSpeed(
        [(rng.normal(size=(8, 2)) * 3, rng.normal(size=8)), (rng.normal(size=(1, 8)) * 3, [0.0])],
        scale=scene.scale,
        floor=0.05,
    )
    policy = LyapunovPolicy(base.net, dataclasses.replace(base.speed, learned=learned))
    lo = rng.uniform(scene.lower, scene.upper - 0.1, size=(200, 2))
    hi = lo + rng.uniform(0.01, 0.1, size=(200, 2))
    s_lo, s_hi = _speed_bounds(policy, lo, hi)
    x = lo[:, None, :] + rng.uniform(size=(200, 50, 1)) * (hi - lo)[:, None, :]
    speed = np.linalg.norm(policy(x.reshape(-1, 2)), axis=1).reshape(200, 50)
    assert np.all(speed >= s_lo[:, None]) and np.all(speed <= s_hi[:, None])
    # The floor matters: without it some sampled speeds fall below the old lower bound.
    s_lo_plain, _ = _speed_bounds(base, lo, hi)
    assert np.any(speed < s_lo_plain[:, None])
