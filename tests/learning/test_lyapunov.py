"""Tests of the Lyapunov network, its NumPy kernels, training (eq. 13) and model files (the CLI's
train is tested in tests/test_cli.py).

Demonstrations (the ``demos`` fixture and ``rosenbrock_demos`` in tests/conftest.py) are
synthesised: constant-speed gradient-descent paths of a Rosenbrock-like function
V*(x, y) = (1 − x)² + 10 (y − x²)² with the goal at its minimum (1, 1). Paths from above the
curved valley first drop into it, *away* from the goal, so no quadratic V explains them, while a
gradient policy can (they are gradient flow lines).
"""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from lyapunov_policy import (
    DatasetError,
    Demonstrations,
    ModelFileError,
    TrainingError,
    load_policy,
)
from lyapunov_policy.errors import SettingsError
from lyapunov_policy.learning.lyapunov import (
    LyapunovNet,
    LyapunovPolicy,
    LyapunovSettings,
    NumpyLyapunov,
    count_violations,
    default_hidden,
    fit_lyapunov,
    guide_box,
    guide_field,
    lyapunov_settings,
    workspace_points,
)
from lyapunov_policy.learning.train import train
from lyapunov_policy.policy import SpeedProfile
from lyapunov_policy.settings import settings_dict, settings_from_dict
from tests.conftest import ROSENBROCK_GOAL as GOAL
from tests.conftest import rosenbrock_demos

# Short runs end with violations on purpose; the loud report is tested on its own below.
pytestmark = pytest.mark.filterwarnings("ignore:Lyapunov training ended:RuntimeWarning")

# Fast, small training runs: one thread (the test machine is shared), a small φ.
FAST = {"hidden": (32, 32), "threads": 1, "progress": False}
# float64 finite differences: central, step h → truncation ~h², rounding ~1e-16/h.
FD_STEP = 1e-6
FD_TOL = 1e-7


@pytest.fixture(scope="module")
def trained(demos: Demonstrations):
    return fit_lyapunov(demos, epochs=300, **FAST)


def random_net(hidden=(16, 16), seed: int = 0) -> LyapunovNet:
    torch.manual_seed(seed)
    net = LyapunovNet([0.3, -0.7], 2.5, hidden, dtype=torch.float64)
    with torch.no_grad():  # larger weights than the default init: a strongly nonlinear φ
        for p in net.parameters():
            p.mul_(3.0)
    return net


def test_synthetic_demos_move_away_from_the_goal(demos: Demonstrations) -> None:
    away = 0
    for pos, _ in demos.trajectories():
        r = np.linalg.norm(pos - GOAL, axis=1)
        away += int(np.sum(np.diff(r) > 1e-9))
    assert away >= 10  # a quadratic V (positive definite) increases along radial outward moves


# -- the model ------------------------------------------------------------------------------------


def test_default_architecture_is_table_a1() -> None:
    assert default_hidden(2) == (128, 128, 128)
    assert default_hidden(3) == (256, 256, 256, 256)
    net = LyapunovNet(np.zeros(3), 1.0)
    assert [lin.out_features for lin in net.hidden_layers] == [256, 256, 256, 256]
    assert net.output.out_features == 1


@pytest.mark.parametrize("hidden", [(16, 16), (128, 128, 128)])
def test_value_is_exactly_zero_at_the_goal(hidden) -> None:
    net = random_net(hidden)
    goal = net.goal.numpy()
    x = torch.tensor(goal[None, :])
    assert net(x).item() == 0.0
    assert net.value_and_gradient(x)[0].item() == 0.0
    policy = LyapunovPolicy(net, SpeedProfile(1.0, 0.1))
    assert policy.value(goal) == 0.0
    assert policy.kernel.single(goal)[0] == 0.0
    for precision in ("float64", "float32"):
        v, _ = policy.kernel.batch(np.vstack([goal, goal + 0.1]), precision=precision)
        assert v[0] == 0.0 and v[1] != 0.0
    assert np.all(policy(goal) == 0.0)


def test_gradients_numpy_autograd_and_finite_differences_agree() -> None:
    net = random_net()
    rng = np.random.default_rng(1)
    x = net.goal.numpy() + rng.uniform(-2.5, 2.5, size=(20, 2))
    xt = torch.tensor(x, requires_grad=True)
    (g_auto,) = torch.autograd.grad(net(xt).sum(), xt)
    _, g_manual = net.value_and_gradient(torch.tensor(x))
    kernel = NumpyLyapunov(net)
    v_np, g_np = kernel.batch(x)
    g_fd = np.zeros_like(x)
    for i in range(2):
        e = np.zeros(2)
        e[i] = FD_STEP
        vp, _ = kernel.batch(x + e, gradient=False)
        vm, _ = kernel.batch(x - e, gradient=False)
        g_fd[:, i] = (vp - vm) / (2 * FD_STEP)
    np.testing.assert_allclose(g_manual.detach().numpy(), g_auto.numpy(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(g_np, g_auto.numpy(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(g_np, g_fd, rtol=0, atol=FD_TOL)
    np.testing.assert_allclose(v_np, net(torch.tensor(x)).detach().numpy(), rtol=0, atol=1e-12)
    for k in range(3):  # the single-state path too
        v1, g1 = kernel.single(x[k])
        assert abs(v1 - v_np[k]) < 1e-12
        np.testing.assert_allclose(g1, g_auto.numpy()[k], rtol=0, atol=1e-12)


def test_float32_batch_is_close_to_float64() -> None:
    net = random_net((128, 128, 128))
    kernel = NumpyLyapunov(net)
    x = net.goal.numpy() + np.random.default_rng(2).uniform(-2, 2, size=(500, 2))
    v64, g64 = kernel.batch(x)
    v32, g32 = kernel.batch(x, precision="float32")
    assert v32.dtype == np.float32
    np.testing.assert_allclose(v32, v64, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(g32, g64, rtol=1e-3, atol=1e-4)
    with pytest.raises(ValueError, match="precision"):
        kernel.batch(x, precision="float16")


@pytest.mark.parametrize("batch", [1, 10])
def test_batched_equals_per_sample_loop(batch: int) -> None:
    net = random_net()
    kernel = NumpyLyapunov(net, chunk=3)  # several chunks and a ragged last one
    x = net.goal.numpy() + np.random.default_rng(3).normal(size=(batch, 2))
    v, g = kernel.batch(x)
    assert v.shape == (batch,) and g is not None and g.shape == (batch, 2)
    for i in range(batch):
        vi, gi = kernel.single(x[i])
        assert abs(vi - v[i]) <= 1e-12 * max(1.0, abs(vi))
        np.testing.assert_allclose(gi, g[i], rtol=1e-12, atol=1e-13)


def test_policy_contract_shapes_types_and_descent() -> None:
    net = random_net()
    speed = SpeedProfile(0.5, 0.2, (0.4, 0.4))
    policy = LyapunovPolicy(net, speed)
    rng = np.random.default_rng(4)
    x = policy.goal + rng.uniform(-2, 2, size=(8, 2))
    v = policy(x)
    assert v.shape == (8, 2) and isinstance(v, np.ndarray)
    assert policy(x[0]).shape == (2,)
    np.testing.assert_allclose(policy(x[0]), v[0], rtol=1e-12, atol=1e-14)
    vt = policy(torch.tensor(x, dtype=torch.float32))
    assert isinstance(vt, torch.Tensor) and vt.dtype == torch.float32 and vt.shape == (8, 2)
    assert policy.value(x).shape == (8,)
    assert np.all(np.abs(v) <= 0.4 + 1e-12)  # the per-axis velocity limit
    direction = policy.direction(x)
    np.testing.assert_allclose(np.linalg.norm(direction, axis=1), 1.0, rtol=1e-12)
    _, grad = policy.value_and_gradient(x)
    assert np.all(np.sum(v * grad, axis=1) < 0)  # V decreases along the policy
    d1, v1 = policy.query(x[0])
    np.testing.assert_allclose(d1, direction[0], rtol=1e-12, atol=1e-14)
    assert abs(v1 - policy.value(x)[0]) < 1e-12
    # The speed tapers to 0 at the goal, along an unchanged direction.
    near = policy.goal + 1e-3 * direction[0]
    assert np.linalg.norm(policy(near)) < 0.5 * 1e-3 / 0.2 + 1e-12
    with pytest.raises(ValueError, match="expected positions"):
        policy(np.zeros(3))


# -- training -------------------------------------------------------------------------------------


def test_training_satisfies_the_constraints_on_every_pair(trained, demos) -> None:
    res = trained
    assert res.status in ("converged", "budget"), res.info
    assert res.violations["positivity"] == 0 and res.violations["decrease"] == 0
    policy = res.policy
    x0, x1, vel = demos.pairs()
    v0, v1 = policy.value(x0), policy.value(x1)
    at_goal = np.linalg.norm(x0 - GOAL, axis=1) == 0
    assert np.all(v0[~at_goal] > 0)
    eps = policy.settings.epsilon
    assert np.all(v1[~at_goal] <= (1 - eps) * v0[~at_goal])
    # The objective fell and the learned directions beat the straight line to the goal, most
    # of all on the demonstrations that first move away from it.
    assert res.history[-1]["objective"] < 0.5 * res.history[0]["objective"]
    unit = vel / np.linalg.norm(vel, axis=1, keepdims=True)
    learned = np.mean(np.sum((policy.direction(x0) - unit) ** 2, axis=1))
    straight = (GOAL - x0) / np.linalg.norm(GOAL - x0, axis=1, keepdims=True)
    attractor = np.mean(np.sum((straight - unit) ** 2, axis=1))
    assert learned < 0.3 * attractor
    assert count_violations(policy, demos) == res.violations
    row = res.history[-1]
    assert {"loss", "objective", "violations_positivity", "violations_decrease", "mu"} <= set(row)
    assert res.info["first_feasible_epoch"] >= 1 and res.info["time_to_feasible"] > 0


def test_multipliers_are_updated_and_mu_grows(demos) -> None:
    res = fit_lyapunov(demos, epochs=15, **FAST)
    ts = res.policy.training_state
    assert ts is not None and ts.epoch == 15
    mus = [row["mu"] for row in res.history]
    assert mus[0] == LyapunovSettings().mu_init
    if res.history[0]["max_violation"] > 0:  # violated at first: μ and the λ must have moved
        assert max(mus) > mus[0]
    assert np.all(ts.lambda_decrease >= 0) and np.all(ts.lambda_positivity >= 0)
    assert ts.lambda_decrease.shape == (res.info["pairs"],)


def test_same_seed_is_bit_identical_other_seed_differs(demos) -> None:
    a = fit_lyapunov(demos, epochs=8, seed=3, **FAST)
    b = fit_lyapunov(demos, epochs=8, seed=3, **FAST)
    c = fit_lyapunov(demos, epochs=8, seed=4, **FAST)
    wa, wb, wc = (r.policy.net.arrays() for r in (a, b, c))
    assert all(np.array_equal(wa[k], wb[k]) for k in wa)
    assert not all(np.array_equal(wa[k], wc[k]) for k in wa)
    assert [r["loss"] for r in a.history] == [r["loss"] for r in b.history]


def test_float64_training_runs_and_matches_its_policy(demos) -> None:
    res = fit_lyapunov(demos, epochs=3, dtype="float64", **FAST)
    ts = res.policy.training_state
    assert ts is not None and ts.weights["output.weight"].dtype == np.float64
    v, g = res.policy.value_and_gradient(demos.positions[5])
    assert v.shape == () and g.shape == (2,)
    vb, gb = res.policy.value_and_gradient(demos.positions[5:6])
    assert abs(float(v) - vb[0]) < 1e-12 and np.allclose(g, gb[0], rtol=1e-12, atol=1e-14)


def test_metres_and_millimetres_train_alike(demos) -> None:
    mm = rosenbrock_demos(unit=1000.0)
    a = fit_lyapunov(demos, epochs=5, **FAST)
    b = fit_lyapunov(mm, epochs=5, **FAST)
    assert b.policy.scale == pytest.approx(1000.0 * a.policy.scale)
    x = demos.positions[::7]
    np.testing.assert_allclose(b.policy.value(1000.0 * x), a.policy.value(x), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(
        b.policy.direction(1000.0 * x), a.policy.direction(x), rtol=0, atol=1e-4
    )


def test_train_dispatcher_and_settings(demos) -> None:
    res = train(demos, method="lyapunov", epochs=2, **FAST)
    assert res.policy.kind == "lyapunov" and len(res.history) == 2
    assert res.policy.settings.epochs == 2 and res.policy.settings.hidden == (32, 32)
    with pytest.raises(SettingsError, match="unknown setting"):
        fit_lyapunov(demos, epochs=2, learning_rate=1.0, **FAST)
    with pytest.raises(SettingsError, match="epsilon"):
        fit_lyapunov(demos, epsilon=1.5, **FAST)


def test_time_budget_stops_training(demos) -> None:
    res = fit_lyapunov(demos, epochs=100000, time_budget=0.5, **FAST)
    assert res.info["stop_reason"] == "time" and res.wall_time < 10


def test_violated_training_is_reported_loudly(capsys) -> None:
    # A demonstration that comes back to where it started: no V can decrease along it.
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.1], [0.0, 0.0], [2.0, 0.0]])
    loop = Demonstrations.from_trajectories(
        [(pos, np.vstack([np.diff(pos, axis=0), [[0.0, 0.0]]]))], [2.0, 0.0], 1.0
    )
    with pytest.warns(RuntimeWarning, match="NOT a valid Lyapunov function"):
        res = fit_lyapunov(loop, epochs=5, **FAST)
    assert res.status == "violated" and res.violations["decrease"] >= 1
    assert "WARNING" in capsys.readouterr().err


# -- bad input ------------------------------------------------------------------------------------


def test_zero_length_velocities_are_dropped_and_counted(demos) -> None:
    vel = demos.velocities.copy()
    vel[[0, 5, 9]] = 0.0
    d = Demonstrations(demos.positions, vel, demos.lengths, demos.goal, demos.dt)
    res = fit_lyapunov(d, epochs=2, **FAST)
    assert res.info["dropped_zero_velocity"] == 3
    assert np.isfinite(res.history[-1]["loss"])


def test_repeated_points_are_dropped_from_the_decrease_constraint() -> None:
    pos = np.array([[0.0, 1.0], [0.0, 0.5], [0.0, 0.5], [0.0, 0.0], [0.0, 0.0]])
    vel = np.vstack([np.diff(pos, axis=0), [[0.0, 0.0]]])
    d = Demonstrations.from_trajectories([(pos, vel)], [0.0, 0.0], 1.0)
    res = fit_lyapunov(d, epochs=3, **FAST)
    assert res.info["dropped_zero_displacement"] == 1  # (0, .5) → (0, .5)
    assert res.info["dropped_at_goal"] == 1  # (0, 0) → (0, 0)
    assert res.info["dropped_zero_velocity"] == 2


def test_bad_demonstrations_raise(demos) -> None:
    ends_elsewhere = Demonstrations(
        demos.positions, demos.velocities, demos.lengths, demos.goal + 0.5, demos.dt
    )
    with pytest.raises(DatasetError, match="do not end at the goal"):
        fit_lyapunov(ends_elsewhere, epochs=1, **FAST)
    res = fit_lyapunov(ends_elsewhere, epochs=1, end_tolerance=float("inf"), **FAST)
    assert np.isfinite(res.history[0]["loss"])
    vel = demos.velocities.copy()
    vel[3, 0] = np.nan
    with pytest.raises(DatasetError, match="NaN"):
        Demonstrations(demos.positions, vel, demos.lengths, demos.goal, demos.dt)
    with pytest.raises(DatasetError):
        Demonstrations.from_trajectories([(np.zeros((1, 2)), np.zeros((1, 2)))], [0, 0], 0.1)
    still = Demonstrations.from_trajectories([(np.zeros((3, 2)), np.zeros((3, 2)))], [0, 0], 0.1)
    with pytest.raises(DatasetError, match="no usable training pairs"):
        fit_lyapunov(still, epochs=1, **FAST)


def test_non_finite_loss_raises(demos) -> None:
    with pytest.raises(TrainingError, match="loss became"):
        fit_lyapunov(demos, epochs=5, lr=1e30, **FAST)


def test_device_errors(demos) -> None:
    if not torch.cuda.is_available():
        with pytest.raises(TrainingError, match="CUDA is not available"):
            fit_lyapunov(demos, device="cuda", epochs=1, **FAST)
    with pytest.raises(TrainingError, match="device"):
        fit_lyapunov(demos, device="tpu", epochs=1, **FAST)


# -- model files and resuming ---------------------------------------------------------------------


def test_save_load_round_trip_is_exact(trained, demos, tmp_path: Path) -> None:
    policy = trained.policy
    path = policy.save(tmp_path / "model.lp")
    loaded = load_policy(path)
    assert isinstance(loaded, LyapunovPolicy)
    x = demos.positions
    assert np.array_equal(loaded(x), policy(x))
    assert np.array_equal(loaded.value(x), policy.value(x))
    assert np.array_equal(loaded.direction(x[3]), policy.direction(x[3]))
    assert np.array_equal(loaded.goal, policy.goal) and loaded.scale == policy.scale
    assert loaded.speed == policy.speed and loaded.settings == policy.settings
    assert loaded.net.hidden == (32, 32)
    ts, lts = policy.training_state, loaded.training_state
    assert ts is not None and lts is not None
    assert lts.epoch == ts.epoch and lts.mu == ts.mu and lts.fingerprint == ts.fingerprint
    assert np.array_equal(lts.lambda_decrease, ts.lambda_decrease)
    assert loaded.info["status"] == trained.status


def test_corrupt_and_mismatched_files_raise(trained, tmp_path: Path) -> None:
    path = trained.policy.save(tmp_path / "model.lp")
    raw = path.read_bytes()
    truncated = tmp_path / "truncated.lp"
    truncated.write_bytes(raw[: len(raw) // 2])
    garbage = tmp_path / "garbage.lp"
    garbage.write_bytes(b"\x00\x01 not a model" * 10)
    for bad in (truncated, garbage, tmp_path / "missing.lp"):
        with pytest.raises(ModelFileError):
            load_policy(bad)
    # A file whose weights do not match its architecture.
    tensors, config = trained.policy.state()
    config["hidden"] = [16, 16]
    with pytest.raises(ModelFileError, match="shape"):
        LyapunovPolicy.from_state(tensors, config)
    del tensors["net.output.bias"]
    config["hidden"] = [32, 32]
    with pytest.raises(ModelFileError, match="missing"):
        LyapunovPolicy.from_state(tensors, config)


def test_resume_continues_exactly(demos, tmp_path: Path) -> None:
    kw = {**FAST, "patience": 10**6}
    full = fit_lyapunov(demos, epochs=12, **kw)
    first = fit_lyapunov(demos, epochs=6, **kw)
    path = first.policy.save(tmp_path / "half.lp")
    second = fit_lyapunov(demos, epochs=6, resume_from=path, **kw)
    assert second.info["resume"].startswith("full training state")
    a, b = full.policy.training_state, second.policy.training_state
    assert a is not None and b is not None and b.epoch == 12
    assert all(np.array_equal(a.weights[k], b.weights[k]) for k in a.weights)
    assert np.array_equal(a.lambda_decrease, b.lambda_decrease) and a.mu == b.mu
    assert [r["loss"] for r in full.history[6:]] == [r["loss"] for r in second.history]
    # Other data of the same scene: the weights are kept, the multipliers start afresh.
    other = demos.subset([0, 1, 2])
    res = fit_lyapunov(other, epochs=1, resume_from=first.policy, **kw)
    assert res.info["resume"].startswith("weights only")


def test_resume_mismatches_raise(trained, demos) -> None:
    d3 = Demonstrations.from_trajectories(
        [(np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]]), np.array([[-1.0, -1, -1], [0, 0, 0]]))],
        [0.0, 0.0, 0.0],
        1.0,
    )
    with pytest.raises(ModelFileError, match="3D"):
        fit_lyapunov(d3, resume_from=trained.policy, **FAST)
    moved = Demonstrations(
        demos.positions + 0.1, demos.velocities, demos.lengths, demos.goal + 0.1, demos.dt
    )
    with pytest.raises(ModelFileError, match="goal"):
        fit_lyapunov(moved, resume_from=trained.policy, **FAST)
    with pytest.raises(ModelFileError, match="hidden"):
        fit_lyapunov(demos, resume_from=trained.policy, **{**FAST, "hidden": (8,)})


# ---------------------------------------------------------------------------------------------
# The optional workspace (radial) condition
# ---------------------------------------------------------------------------------------------


def arc_demos() -> Demonstrations:
    """Two arcs that wind 3/4 of a turn around the goal (the origin) while closing in on it."""
    dt, trajs = 0.05, []
    for r0 in (1.0, 1.15):
        t = np.linspace(0.0, 1.0, 60)
        angle, radius = np.pi / 2 + 1.5 * np.pi * t, r0 * (1.0 - t) ** 0.7
        pos = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=1)
        pos[-1] = 0.0
        trajs.append((pos, np.vstack([np.diff(pos, axis=0) / dt, np.zeros((1, 2))])))
    return Demonstrations.from_trajectories(trajs, np.zeros(2), dt)


def _box(d: Demonstrations, pad: float) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = d.positions.min(axis=0), d.positions.max(axis=0)
    return lo - pad * np.max(hi - lo), hi + pad * np.max(hi - lo)


def _grid(lo: np.ndarray, hi: np.ndarray, n: int) -> np.ndarray:
    axes = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
    return np.stack(axes, axis=-1).reshape(-1, 2)


def _radial_violations(policy: LyapunovPolicy, x: np.ndarray) -> int:
    _, g = policy.kernel.batch(x)
    return int(np.sum(np.sum(g * (x - policy.goal), axis=1) <= 0))


def _stalled_rollouts(policy: LyapunovPolicy, x: np.ndarray, h: float, steps: int = 800) -> int:
    """Euler steps of length min(h, ‖x‖) along the policy's direction; runs left > 2h away."""
    for _ in range(steps):
        r = np.linalg.norm(x - policy.goal, axis=1, keepdims=True)
        x = x + policy.direction(x) * np.minimum(h, r)
    return int(np.sum(np.linalg.norm(x - policy.goal, axis=1) > 2 * h))


def test_workspace_condition_removes_critical_points() -> None:
    d = arc_demos()
    lo, hi = _box(d, 0.1)
    h = 0.01 * float(np.max(hi - lo))
    common = {"epochs": 300, "seed": 1, **FAST}
    plain = fit_lyapunov(d, **common)
    # Without the condition V has critical points in the box: ∇V points away from the goal
    # on part of a grid and Euler rollouts from the grid stall there.
    assert _radial_violations(plain.policy, _grid(lo, hi, 40)) > 0
    assert _stalled_rollouts(plain.policy, _grid(lo, hi, 15), h) > 0
    assert "workspace" not in plain.violations
    res = fit_lyapunov(d, workspace_points=256, workspace_pad=0.3, **common)
    assert res.status in ("converged", "budget")
    assert res.violations["workspace"] == 0 and res.violations["workspace_points"] == 256
    assert res.violations["positivity"] == 0 and res.violations["decrease"] == 0
    assert "violations_workspace" in res.history[-1]
    x_ws = workspace_points(d, res.policy.settings)
    assert x_ws.shape == (256, 2) and _radial_violations(res.policy, x_ws) == 0
    # ... and on a dense grid between the points; every grid rollout reaches the goal.
    assert _radial_violations(res.policy, _grid(lo, hi, 60)) == 0
    assert _stalled_rollouts(res.policy, _grid(lo, hi, 15), h) == 0


def test_workspace_points_are_fixed_and_inside_the_box() -> None:
    d = arc_demos()
    s = lyapunov_settings(workspace_points=64, workspace_box=((-2.0, -1.0), (1.0, 3.0)))
    a, b = workspace_points(d, s), workspace_points(d, s)
    assert np.array_equal(a, b) and a.shape == (64, 2)
    assert np.all(a >= [-2.0, -1.0]) and np.all(a <= [1.0, 3.0])
    lo, hi = _box(d, 0.25)
    c = workspace_points(d, lyapunov_settings(workspace_points=64, workspace_pad=0.25))
    assert np.all(c >= lo - 1e-12) and np.all(c <= hi + 1e-12)
    assert c[:, 0].max() > d.positions[:, 0].max()  # the pad reaches outside the data
    assert workspace_points(d, LyapunovSettings()).shape == (0, 2)


def test_workspace_off_by_default_is_bit_identical(demos) -> None:
    a = fit_lyapunov(demos, epochs=8, seed=3, **FAST)
    b = fit_lyapunov(demos, epochs=8, seed=3, workspace_points=0, **FAST)
    c = fit_lyapunov(demos, epochs=8, seed=3, workspace_points=32, **FAST)
    wa, wb = (r.policy.net.arrays() for r in (a, b))
    assert all(np.array_equal(wa[k], wb[k]) for k in wa)
    # The option is bookkept when on (whether it moves the weights depends on the data).
    assert "violations_workspace" in c.history[0] and c.violations["workspace_points"] == 32
    assert [r["loss"] for r in a.history] == [r["loss"] for r in b.history]
    assert set(a.history[0]) == set(b.history[0]) and "violations_workspace" not in a.history[0]
    assert a.violations == b.violations and set(a.violations) == {"positivity", "decrease", "pairs"}


def test_workspace_state_round_trips_and_bad_settings_raise(tmp_path: Path) -> None:
    d = arc_demos()
    res = fit_lyapunov(d, epochs=5, workspace_points=32, **FAST)
    ts = res.policy.training_state
    assert ts is not None and ts.lambda_workspace.shape == (32,)
    loaded = load_policy(res.policy.save(tmp_path / "m.lp"))
    assert isinstance(loaded, LyapunovPolicy) and loaded.training_state is not None
    np.testing.assert_array_equal(loaded.training_state.lambda_workspace, ts.lambda_workspace)
    assert count_violations(loaded, d) == res.violations
    with pytest.raises(SettingsError, match="workspace_points"):
        fit_lyapunov(d, workspace_points=-1, **FAST)
    with pytest.raises(SettingsError, match="lower < upper"):
        fit_lyapunov(d, workspace_points=8, workspace_box=((0.0, 0.0), (1.0, -1.0)), **FAST)
    with pytest.raises(SettingsError, match="corners"):
        fit_lyapunov(d, workspace_points=8, workspace_box=1.0, **FAST)
    # a box of another dimension than the data is bad input, not a bad setting
    with pytest.raises(TrainingError, match="3-D corners"):
        fit_lyapunov(d, workspace_points=8, workspace_box=((0, 0, 0), (1, 1, 1)), **FAST)


# ---------------------------------------------------------------------------------------------
# The optional guide condition and goal_radius
# ---------------------------------------------------------------------------------------------


def line_demo() -> Demonstrations:
    """One straight demonstration from (1, 0) to the goal (the origin), 11 points."""
    pos = np.stack([np.linspace(1.0, 0.0, 11), np.zeros(11)], axis=1)
    vel = np.vstack([np.diff(pos, axis=0) / 0.1, np.zeros((1, 2))])
    return Demonstrations.from_trajectories([(pos, vel)], np.zeros(2), 0.1)


def test_guide_field_aims_ahead_along_the_nearest_demonstration() -> None:
    d = line_demo()  # scale s = 1 (the extent), lookahead 0.2: two points ahead
    s = lyapunov_settings(guide_lookahead=0.2)
    x = np.array([[0.52, 0.1], [0.7, -0.3], [0.03, 0.02], [2.0, 0.0], [-0.5, 0.0]])
    g = guide_field(d, x, s)
    # nearest points 0.5, 0.7, 0 (the goal, its own target), 1, 0: targets 0.3, 0.5, 0, 0.8, 0
    targets = np.array([[0.3, 0.0], [0.5, 0.0], [0.0, 0.0], [0.8, 0.0], [0.0, 0.0]])
    expected = (targets - x) / np.linalg.norm(targets - x, axis=1, keepdims=True)
    np.testing.assert_allclose(g, expected, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0)
    # on the demonstration the guide is its own direction
    np.testing.assert_allclose(guide_field(d, d.positions[:8], s), [[-1.0, 0.0]] * 8, atol=1e-12)
    assert np.array_equal(guide_field(d, np.zeros((1, 2)), s), np.zeros((1, 2)))  # at the goal
    with pytest.raises(ValueError, match="positions"):
        guide_field(d, np.zeros(3), s)


def test_guide_condition_removes_spurious_attractors() -> None:
    d = arc_demos()
    lo, hi = _box(d, 0.1)
    h = 0.01 * float(np.max(hi - lo))
    common = {"epochs": 300, "seed": 1, **FAST}
    plain = fit_lyapunov(d, **common)
    assert _stalled_rollouts(plain.policy, _grid(lo, hi, 15), h) > 0  # local minima of V
    res = fit_lyapunov(d, guide_points=64, guide_hard=16, guide_pad=0.3, **common)
    assert res.status in ("converged", "budget")
    assert res.violations["positivity"] == 0 and res.violations["decrease"] == 0
    assert _stalled_rollouts(res.policy, _grid(lo, hi, 15), h) == 0
    # V decreases along the guide nearly everywhere in the box (not across its seams).
    x = _grid(lo, hi, 60)
    _, grad = res.policy.kernel.batch(x)
    assert grad is not None
    descent = np.sum(-grad * guide_field(d, x, res.policy.settings), axis=1)
    assert np.mean(descent > 0) > 0.95
    v = res.policy.value(x)
    assert np.all(v[np.linalg.norm(x, axis=1) > 1e-6] > 0)  # positive off the data too
    frac = [r["guide_violation_fraction"] for r in res.history]
    assert all(0 <= f <= 1 for f in frac) and frac[-1] < frac[0]


def test_guide_off_by_default_is_bit_identical(demos) -> None:
    a = fit_lyapunov(demos, epochs=8, seed=3, **FAST)
    b = fit_lyapunov(demos, epochs=8, seed=3, guide_points=0, goal_radius=0.0, **FAST)
    c = fit_lyapunov(demos, epochs=8, seed=3, guide_points=16, guide_hard=4, **FAST)
    c2 = fit_lyapunov(demos, epochs=8, seed=3, guide_points=16, guide_hard=4, **FAST)
    wa, wb, wc, wc2 = (r.policy.net.arrays() for r in (a, b, c, c2))
    assert all(np.array_equal(wa[k], wb[k]) for k in wa)
    assert "guide_violation_fraction" not in a.history[0]
    assert "guide_violation_fraction" in c.history[0]
    assert not all(np.array_equal(wa[k], wc[k]) for k in wa)  # the guide moves the weights
    assert all(np.array_equal(wc[k], wc2[k]) for k in wc)  # deterministic per seed


def test_guide_box_and_bad_guide_settings() -> None:
    d = arc_demos()
    lo, hi = guide_box(d, lyapunov_settings(guide_pad=0.5))
    elo, ehi = _box(d, 0.5)
    np.testing.assert_allclose(lo, elo)  # the demonstrations end at the goal: it is inside
    np.testing.assert_allclose(hi, ehi)
    box = ((-3.0, -2.0), (1.0, 2.0))
    lo, hi = guide_box(d, lyapunov_settings(guide_box=box))
    assert lo.tolist() == [-3.0, -2.0] and hi.tolist() == [1.0, 2.0]
    for bad, match in (
        ({"guide_points": -1}, "guide_points"),
        ({"guide_hard": -2}, "guide_hard"),
        ({"guide_delta": 1.0}, "guide_delta"),
        ({"guide_weight": -1.0}, "guide_weight"),
        ({"goal_radius": -0.1}, "goal_radius"),
        ({"guide_points": 8, "guide_box": ((0.0, 0.0), (1.0, -1.0))}, "lower < upper"),
        ({"guide_points": 8, "guide_box": 2.0}, "guide_box must be"),
    ):
        with pytest.raises(SettingsError, match=match):
            fit_lyapunov(d, epochs=1, **bad, **FAST)
    # a box of another dimension than the data is bad input, not a bad setting
    with pytest.raises(TrainingError, match="3-D corners"):
        fit_lyapunov(d, epochs=1, guide_points=8, guide_box=((0, 0, 0), (1, 1, 1)), **FAST)


def overshoot_demo() -> Demonstrations:
    """A straight demonstration to the goal that overshoots it by 0.03 and comes back."""
    x = np.concatenate([np.linspace(1.0, 0.02, 50), [-0.01, -0.03, -0.015, 0.0]])
    pos = np.stack([x, 0.2 * x], axis=1)
    vel = np.vstack([np.diff(pos, axis=0) / 0.1, np.zeros((1, 2))])
    return Demonstrations.from_trajectories([(pos, vel)], np.zeros(2), 0.1)


def test_goal_radius_exempts_the_overshoot_at_the_goal() -> None:
    d = overshoot_demo()
    common = {"epochs": 300, "seed": 0, **FAST}
    # Moving away from the goal right next to it: no V with its minimum there decreases.
    plain = fit_lyapunov(d, **common)
    assert plain.status == "violated" and plain.violations["decrease"] > 0
    res = fit_lyapunov(d, goal_radius=0.035, **common)
    assert res.status in ("converged", "budget") and res.violations["decrease"] == 0
    assert res.info["dropped_at_goal"] == 4  # the pairs that start within 0.035 of the goal
    assert plain.info["dropped_at_goal"] == 0
    assert res.violations["pairs"] == plain.violations["pairs"] == 53
    # count_violations takes the radius from the policy's settings
    assert count_violations(res.policy, d) == res.violations


# ---------------------------------------------------------------------------------------------
# One home per concept: the grouped settings, the twins of V, torch-free loading
# ---------------------------------------------------------------------------------------------

#: The flat settings layout of model files written before the settings were grouped.
FLAT_NAMES = {
    "hidden", "epochs", "time_budget", "lr", "batch_size", "epsilon", "positivity_margin",
    "decrease_margin", "mu_init", "mu_growth", "mu_max", "violation_shrink", "patience", "tol",
    "end_tolerance", "max_speed", "taper_radius", "dtype", "threads", "workspace_points",
    "workspace_box", "workspace_pad", "workspace_delta", "goal_radius", "guide_points",
    "guide_box", "guide_pad", "guide_lookahead", "guide_delta", "guide_weight", "guide_hard",
    "guide_positivity", "checkpoint_every", "cpu_budget", "learned_speed",
    "learned_speed_hidden", "learned_speed_steps", "learned_speed_lr", "learned_speed_floor",
    "learned_speed_taper", "lr_final", "density_radius", "density_power", "init_gain",
}  # fmt: skip
#: Added after the first model files: a file without them still reads (their defaults).
NEWER_NAMES = {name for name in FLAT_NAMES if name.startswith("learned_speed")} | {
    "cpu_budget", "lr_final", "density_radius", "density_power", "init_gain",
}  # fmt: skip


def test_grouped_settings_keep_every_flat_name() -> None:
    assert set(LyapunovSettings.ALIASES) == FLAT_NAMES
    s = lyapunov_settings(guide_points=256, epochs=5, hidden=[8, 8], workspace_box=[[0, 0], [1, 2]])
    assert s.guide.points == 256 and s.guide_points == 256 and s.optimiser.epochs == 5
    assert s.network.hidden == (8, 8) and s.workspace.box == ((0.0, 0.0), (1.0, 2.0))
    flat = settings_dict(s)
    assert set(flat) == FLAT_NAMES  # files keep the flat layout
    assert flat["workspace_box"] == [[0.0, 0.0], [1.0, 2.0]]
    assert settings_from_dict(LyapunovSettings, flat) == s  # and read it back
    older = {k: v for k, v in flat.items() if k not in NEWER_NAMES}
    assert settings_from_dict(LyapunovSettings, older) == s  # an older file's settings
    assert s.replace(guide_weight=1.0).guide.weight == 1.0 and s.replace().guide.points == 256
    with pytest.raises(SettingsError, match="dtype"):
        lyapunov_settings(dtype="float16")
    with pytest.raises(SettingsError, match="decrease_margin"):
        lyapunov_settings(epsilon=0.5, decrease_margin=0.6)


def test_torch_value_twins_agree() -> None:
    # V without the gradient pass (the multiplier update) equals V of the gradient pass.
    net = random_net((16, 16, 16))
    u = torch.tensor(np.random.default_rng(5).normal(size=(33, 2)))
    u[3] = 0.0  # the goal
    v_grad, _ = net.value_and_gradient_normalised(u)
    assert torch.equal(net.value_normalised(u), v_grad) and v_grad[3].item() == 0.0
    x = net.goal + net.scale * u
    assert torch.equal(net(x), net.value_normalised(net.normalise(x)))


def test_policy_from_weights_equals_policy_from_net(tmp_path: Path) -> None:
    net = random_net((16, 16))
    speed = SpeedProfile(0.5, 0.2)
    a = LyapunovPolicy(net, speed)
    b = LyapunovPolicy.from_weights(net.goal.numpy(), net.scale, net.hidden, net.arrays(), speed)
    x = a.goal + np.random.default_rng(6).uniform(-2, 2, size=(40, 2))
    assert np.array_equal(a(x), b(x)) and np.array_equal(a.value(x), b.value(x))
    kernel = NumpyLyapunov.from_layers(net.goal.numpy(), net.scale, net.layers())
    for k in (kernel, b.kernel):
        v, g = k.batch(x)
        v0, g0 = NumpyLyapunov(net).batch(x)
        assert np.array_equal(v, v0) and g is not None and np.array_equal(g, g0)
    # the torch network is created on demand, from the same weights
    assert all(np.array_equal(b.net.arrays()[k], w) for k, w in net.arrays().items())
    assert not b.net.training and not any(p.requires_grad for p in b.net.parameters())
    with pytest.raises(ModelFileError, match="shape"):
        LyapunovPolicy.from_weights(net.goal.numpy(), net.scale, (8, 8), net.arrays(), speed)


def test_loading_a_model_does_not_import_torch(trained, tmp_path: Path) -> None:
    path = trained.policy.save(tmp_path / "model.lp")
    code = (
        "import sys, numpy as np\n"
        "from lyapunov_policy.policy import load_policy\n"
        f"p = load_policy({str(path)!r})\n"
        "v = p(np.zeros((3, 2))); p.value(np.ones(2))\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
        "print(type(p).__name__)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "LyapunovPolicy"


def test_data_fingerprint_is_the_sha256_of_the_old_checkpoints(trained, demos) -> None:
    h = hashlib.sha256()
    for a in (demos.positions, demos.velocities, demos.lengths, demos.goal):
        h.update(np.ascontiguousarray(a).tobytes())
    ts = trained.policy.training_state
    assert ts is not None and ts.fingerprint == h.hexdigest()
