"""The falsifier: planted counterexamples of every kind are found, a good function is clean."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from lyapunov_policy import parse_scene
from lyapunov_policy.avoidance.modulation import ModulatedPolicy
from lyapunov_policy.errors import SettingsError
from lyapunov_policy.evaluation.rollout import rollout
from lyapunov_policy.guarantees.falsify import (
    KINDS,
    FalsifyError,
    FalsifySettings,
    _descend,
    falsify,
    falsify_settings,
)
from lyapunov_policy.learning.lyapunov import LyapunovNet, LyapunovPolicy
from lyapunov_policy.policy import SpeedProfile
from tests.scenes import block_scene

BLOCK = block_scene()

#: The same workspace without the obstacle.
OPEN = BLOCK.replace(
    '[[obstacles]]\nname = "block"\nbox = { center = [0.5, 0.75], size = [0.2, 0.2] }\n', ""
)

FAST = {"grid_step": 0.05, "max_rollouts": 150, "adversarial_starts": 8, "adversarial_steps": 60}


@pytest.fixture(scope="module")
def scene():
    return parse_scene(BLOCK, where="test:block")


def policy_of(net: LyapunovNet, scene) -> LyapunovPolicy:
    return LyapunovPolicy(net, SpeedProfile.for_scene(scene.velocity_limit, scene.scale))


def small_policy(scene, gain=0.05) -> LyapunovPolicy:
    torch.manual_seed(0)
    net = LyapunovNet(scene.goal, 1.0, (16, 16), dtype=torch.float64)
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(gain)
    return policy_of(net, scene)


def planted(scene, ridges) -> LyapunovPolicy:
    """φ = −Σ depth·(tanh(k(n·u − a)) − tanh(k(n·u − b)))/2: a dip on each strip a < n·u < b."""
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


def test_open_scene_and_norm_like_v_give_no_counterexample():
    scene = parse_scene(OPEN, where="test:open")
    assert not scene.obstacles
    result = falsify(small_policy(scene), scene, **FAST)
    assert not result.found, result.counts()
    assert result.n_grid > 300 and result.n_rollouts == 150
    assert set(result.counts()) == set(KINDS)


def test_negative_strip_is_found_with_its_location(scene):
    pol = planted(scene, [([1.0, 0.0], -0.6, -0.4, 2.0, 40.0)])  # V < 0 for 0.3 < x < 0.5
    result = falsify(pol, scene, **FAST)
    pts = result.of_kind("nonpositive")
    assert len(pts) > 10
    assert np.all((pts[:, 0] > 0.25) & (pts[:, 0] < 0.55))
    assert np.all(pol.value(pts) <= 0)
    assert np.all(scene.is_free(pts))


def test_spurious_minimum_is_found_as_critical_point_and_stuck_rollouts(scene):
    pol = planted(
        scene, [([1.0, 0.0], -0.5, -0.3, 0.12, 60.0), ([0.0, 1.0], -0.3, -0.1, 0.12, 60.0)]
    )
    xs = np.stack(np.meshgrid(np.linspace(0.5, 0.7, 201), np.linspace(0.3, 0.5, 201)), -1)
    x_min = xs.reshape(-1, 2)[np.argmin(pol.value(xs.reshape(-1, 2)))]
    result = falsify(pol, scene, **FAST)
    counts = result.counts()
    assert counts["critical"] >= 1 and counts["stuck"] >= 10
    crit = result.of_kind("critical")
    assert np.min(np.linalg.norm(crit - x_min, axis=1)) < 0.03
    assert np.all(np.linalg.norm(pol.value_and_gradient(crit)[1], axis=1) < 1e-2)
    # The stuck runs end at spurious minima (the dips are infinite strips, so there are a few),
    # one of them x_min, never at the goal.
    stuck_end = result.final[result.kinds == "stuck"]
    assert np.all(np.linalg.norm(stuck_end - scene.goal, axis=1) > scene.evaluation.tolerance)
    assert np.sum(np.linalg.norm(stuck_end - x_min, axis=1) < 0.03) >= 3
    # Adversarial search finds the critical point the grid misses.
    assert "adversarial" in set(result.sources[result.kinds == "critical"].tolist())


def test_no_decrease_at_a_too_large_step_is_found(scene):
    # With dt = 2 s every step overshoots the goal: V rises at many grid points.
    result = falsify(small_policy(scene), scene, dt=2.0, rollouts=False, **FAST)
    pts = result.of_kind("no_decrease")
    assert len(pts) > 10
    pol = small_policy(scene)
    v, v1 = pol.value(pts), pol.value(pts + 2.0 * pol(pts))
    assert np.all(v1 > (1 - pol.settings.epsilon) * v)


def test_rollout_kinds_collided_and_left_limits(scene):
    # At dt = 0.4 s a step is up to 0.2 m: modulated runs jump into the block or overshoot
    # the limits. The reported location is the start; rerunning from it reproduces the failure.
    pol = small_policy(scene)
    result = falsify(pol, scene, dt=0.4, **FAST)
    counts = result.counts()
    assert counts["collided"] >= 1 and counts["left_limits"] >= 1 and counts["stuck"] >= 1
    starts = result.of_kind("collided")
    ro = rollout(ModulatedPolicy(pol, scene), scene, starts, dt=0.4, record=False)
    assert np.all(ro.collided())
    assert np.all(result.margins[result.kinds == "collided"] < 0)
    assert np.all(scene.is_free(result.of_kind("left_limits")))


def test_same_seed_same_result_and_json(scene, tmp_path):
    pol = planted(scene, [([1.0, 0.0], -0.6, -0.4, 2.0, 40.0)])
    a = falsify(pol, scene, seed=3, **FAST)
    b = falsify(pol, scene, seed=3, **FAST)
    assert np.array_equal(a.points, b.points) and np.array_equal(a.kinds, b.kinds)
    data = json.loads(a.save(tmp_path / "cex.json").read_text())
    assert data["total"] == len(a) and data["counts"] == a.counts()
    assert {c["kind"] for c in data["counterexamples"]} <= set(KINDS)


def test_bad_input_raises(scene):
    pol = small_policy(scene)
    with pytest.raises(SettingsError, match="grid_step"):
        falsify(pol, scene, grid_step=-1.0)
    with pytest.raises(SettingsError, match="unknown setting"):
        falsify(pol, scene, steps=3)
    with pytest.raises(FalsifyError, match="unknown counterexample kind"):
        falsify(pol, scene, rollouts=False, **FAST).of_kind("wobbly")


def test_descent_takes_unit_steps_and_stops_at_a_minimum(scene):
    # f = ‖x − c‖²: the normalised steps reach c; a start at c (zero gradient) stays there.
    c = np.array([0.2, 0.3])
    f = lambda x: np.sum((x - c) ** 2, axis=1)  # noqa: E731
    x0 = np.array([[0.1, 0.1], [0.3, 0.4], c])
    x = _descend(scene, f, x0, 60, 0.02, 0.0)
    assert np.all(f(x) <= f(x0)) and np.all(f(x) < 1e-8)
    one = _descend(scene, f, x0, 1, 0.02, 0.0)
    assert np.allclose(np.linalg.norm(one - x0, axis=1), [0.02, 0.02, 0.0])


def test_settings_are_checked_on_every_construction():
    assert falsify_settings(seed=2, grid_step=0.1) == FalsifySettings(seed=2, grid_step=0.1)
    for bad in ({"step_fraction": 0.0}, {"adversarial_starts": -1}, {"max_rollouts": 0}):
        with pytest.raises(SettingsError, match=next(iter(bad))):
            FalsifySettings(**bad)
        with pytest.raises(SettingsError, match=next(iter(bad))):
            FalsifySettings().replace(**bad)


def _hessian_eigenvalues(pol: LyapunovPolicy, x: np.ndarray, h: float = 1e-4) -> np.ndarray:
    """(N, d) eigenvalues of the central-difference Hessian of V at x (N, d), ascending."""
    out = []
    for p in x:
        rows = [
            (pol.value_and_gradient((p + h * e)[None])[1][0]
             - pol.value_and_gradient((p - h * e)[None])[1][0]) / (2 * h)
            for e in np.eye(len(p))
        ]  # fmt: skip
        hess = np.array(rows)
        out.append(np.linalg.eigvalsh(0.5 * (hess + hess.T)))
    return np.array(out)


def test_kinds_limit_the_search_and_minimum_drops_the_saddles(scene):
    # Each dip strip makes V rise and fall along its normal: a minimum where the two strips
    # cross nearest the goal and saddles next to it, all critical points of V.
    pol = planted(
        scene, [([1.0, 0.0], -0.5, -0.3, 0.12, 60.0), ([0.0, 1.0], -0.3, -0.1, 0.12, 60.0)]
    )
    every = falsify(pol, scene, kinds=("critical",), **FAST)
    assert every.n_rollouts == 0 and set(every.kinds.tolist()) == {"critical"}
    eig = _hessian_eigenvalues(pol, every.of_kind("critical"))
    assert np.any(eig[:, 0] < 0) and np.any(eig[:, 0] > 0)  # saddles and a minimum
    minima = falsify(pol, scene, kinds=("critical", "stuck"), critical="minimum", **FAST)
    crit = minima.of_kind("critical")
    assert 1 <= len(crit) < len(every)
    assert np.all(_hessian_eigenvalues(pol, crit)[:, 0] > 0)  # only the minima are left
    assert minima.n_rollouts == 150 and minima.counts()["stuck"] >= 10
    assert minima.counts()["nonpositive"] == minima.counts()["no_decrease"] == 0
    assert list(minima.settings["kinds"]) == ["critical", "stuck"]
    with pytest.raises(SettingsError, match="critical"):
        falsify(pol, scene, critical="saddle")
    with pytest.raises(SettingsError, match="kinds"):
        falsify(pol, scene, kinds=())
    with pytest.raises(SettingsError, match="kinds"):
        falsify(pol, scene, kinds=("wobbly",))
    assert falsify_settings(kinds=np.array(["stuck"])).kinds == ("stuck",)
