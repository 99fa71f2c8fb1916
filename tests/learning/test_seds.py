"""SEDS baseline: planted solutions, the stability invariant, rollouts, persistence, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.linalg import expm

from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.errors import DatasetError, ModelFileError, SettingsError, TrainingError
from lyapunov_policy.learning.seds import (
    SEDSPolicy,
    SEDSSettings,
    fit_seds,
    select_components,
    stability_eigenvalues,
)
from lyapunov_policy.learning.seds.policy import gmm_factors, gmm_responsibilities
from lyapunov_policy.learning.train import train
from lyapunov_policy.policy import SpeedProfile, load_policy
from lyapunov_policy.scene.scene import load_scene

A_TRUE = np.array([[-1.0, 2.0], [-2.0, -1.5]])  # A + Aᵀ = diag(-2, -3) ≺ 0, not symmetric
GOAL = np.array([0.3, -0.2])


def linear_demos(
    A: np.ndarray = A_TRUE, goal: np.ndarray = GOAL, n: int = 8, seed: int = 0, scene: str = ""
) -> Demonstrations:
    """Exact trajectories x(t) = x* + e^{At}(x0 − x*) with velocities A(x − x*)."""
    rng = np.random.default_rng(seed)
    dt, steps = 0.05, 140
    trajs = []
    step = expm(A * dt)  # e^{A dt}: exact one-step propagator
    for _ in range(n):
        e = [rng.uniform(-0.4, 0.4, goal.shape[0])]
        for _ in range(steps - 1):
            e.append(step @ e[-1])
        err = np.array(e)  # (L, d) x − x*
        trajs.append((goal + err, err @ A.T))
    return Demonstrations.from_trajectories(trajs, goal, dt, scene=scene)


def mixture_truth() -> SEDSPolicy:
    """A 3-component SEDS model with clearly different (stable) local dynamics."""
    A = np.array(
        [
            [[-1.0, 3.0], [-3.0, -1.0]],  # spiral, anticlockwise
            [[-2.0, 0.0], [0.0, -0.5]],  # node, slow along y
            [[-0.7, -2.5], [2.5, -1.2]],  # spiral, clockwise
        ]
    )
    means = GOAL + np.array([[0.8, 0.0], [-0.6, 0.6], [-0.3, -0.8]])
    covs = np.stack([np.eye(2) * 0.08] * 3)
    return SEDSPolicy(GOAL, np.full(3, 1 / 3), means, covs, A, SpeedProfile(1.0, 0.05))


def simulate(field: SEDSPolicy, starts: np.ndarray, steps: int, dt: float) -> np.ndarray:
    """RK4 trajectories (n, steps, d) of the raw field f, 10 substeps per sample."""
    x, out, h = starts.copy(), [starts.copy()], dt / 10
    for _ in range(steps - 1):
        for _ in range(10):
            k1 = field.dynamics(x)
            k2 = field.dynamics(x + 0.5 * h * k1)
            k3 = field.dynamics(x + 0.5 * h * k2)
            k4 = field.dynamics(x + h * k3)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x.copy())
    return np.stack(out, axis=1)


def mixture_demos(n: int = 16, seed: int = 1) -> Demonstrations:
    truth = mixture_truth()
    rng = np.random.default_rng(seed)
    starts = GOAL + rng.uniform(-1.0, 1.0, (n, 2))
    dt, steps = 0.1, 80
    paths = simulate(truth, starts, steps, dt)
    return Demonstrations.from_trajectories([(p, truth.dynamics(p)) for p in paths], GOAL, dt)


@pytest.fixture(scope="module")
def linear_fit():
    demos = linear_demos()
    return demos, fit_seds(demos, components=1, progress=False)


@pytest.fixture(scope="module")
def mixture_fit():
    demos = mixture_demos()
    # the MSE objective is non-convex: three initialisations make the planted recovery robust
    return demos, fit_seds(demos, components=3, restarts=3, progress=False)


# -- planted solutions ------------------------------------------------------------------------
def test_linear_system_is_recovered(linear_fit):
    _, res = linear_fit
    A = res.policy.A_matrices
    assert A.shape == (1, 2, 2)
    np.testing.assert_allclose(A[0], A_TRUE, atol=1e-5)
    assert res.info["relative_mse"] < 1e-9
    assert res.status == "converged"
    assert res.violations == {"stability": 0}


def test_linear_system_is_recovered_in_3d():
    A3 = np.array([[-1.2, 0.8, 0.0], [-0.8, -1.0, 0.5], [0.3, -0.5, -1.5]])
    assert np.all(np.linalg.eigvalsh(A3 + A3.T) < 0)
    demos = linear_demos(A=A3, goal=np.array([0.1, 0.2, 0.3]), n=6)
    res = fit_seds(demos, components=1, progress=False)
    np.testing.assert_allclose(res.policy.A_matrices[0], A3, atol=1e-5)
    assert res.info["relative_mse"] < 1e-9


def test_mixture_is_fitted_with_small_error(mixture_fit):
    demos, res = mixture_fit
    assert res.info["relative_mse"] < 1e-3
    assert res.info["mse_normalised"] <= res.info["mse_initial_normalised"]
    assert res.info["mse_normalised"] == min(res.info["restart_mse_normalised"])
    # every planted A_k is found among the fitted ones (the labels are arbitrary)
    fitted = res.policy.A_matrices
    for A in mixture_truth().A_matrices:
        assert min(np.abs(fitted - A).max(axis=(1, 2))) < 0.1
    # one linear system cannot explain the data: the mixture is what brings the error down
    single = fit_seds(demos, components=1, progress=False)
    assert single.info["relative_mse"] > 10 * res.info["relative_mse"]


def test_fit_is_invariant_to_the_unit_of_length():
    demos = mixture_demos(n=8)
    mm = Demonstrations.from_trajectories(
        [(1000 * p, 1000 * v) for p, v in demos.trajectories()], 1000 * GOAL, demos.dt
    )
    a = fit_seds(demos, components=2, progress=False).policy
    b = fit_seds(mm, components=2, progress=False).policy
    assert isinstance(a, SEDSPolicy) and isinstance(b, SEDSPolicy)
    np.testing.assert_allclose(b.A_matrices, a.A_matrices, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(b.means, 1000 * a.means, rtol=1e-4, atol=1e-3)


# -- the stability invariant and rollouts ---------------------------------------------------
@pytest.mark.parametrize("which", ["linear", "mixture"])
def test_every_fit_is_globally_stable(which, linear_fit, mixture_fit):
    _, res = linear_fit if which == "linear" else mixture_fit
    pol = res.policy
    assert np.all(stability_eigenvalues(pol.A_matrices) < 0)
    assert res.info["max_stability_eigenvalue"] < 0
    # V̇ = 2 (x − x*)ᵀ f(x) < 0 everywhere, near the goal and far outside the data
    rng = np.random.default_rng(3)
    for radius in (1e-4, 0.5, 3.0, 1e3):
        x = GOAL + radius * rng.normal(size=(500, 2))
        vdot = 2 * np.sum((x - GOAL) * pol.dynamics(x), axis=1)
        assert np.all(vdot < 0)
        assert np.all(np.sum((x - GOAL) * pol(x), axis=1) < 0)


@pytest.mark.parametrize("which", ["linear", "mixture"])
def test_rollouts_from_a_grid_converge(which, linear_fit, mixture_fit):
    _, res = linear_fit if which == "linear" else mixture_fit
    pol = res.policy
    g = np.linspace(-1.0, 1.0, 9)
    x = GOAL + np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)  # (81, 2)
    v0 = pol.value(x)
    for _ in range(1500):
        x = x + 0.01 * pol(x)
    assert np.all(np.linalg.norm(x - GOAL, axis=1) < 0.01)
    moved = v0 > 0  # the grid holds the goal itself
    assert np.all(pol.value(x)[moved] < v0[moved])


# -- the policy contract ------------------------------------------------------------------
def test_policy_contract(mixture_fit):
    _, res = mixture_fit
    pol = res.policy
    assert pol.kind == "seds" and pol.dimension == 2
    assert pol.value(GOAL) == 0.0
    np.testing.assert_array_equal(pol(GOAL), np.zeros(2))
    x = GOAL + np.random.default_rng(0).uniform(-1, 1, (10, 2))
    batched = pol(x)
    loop = np.stack([pol(xi) for xi in x])
    np.testing.assert_allclose(batched, loop, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(pol.dynamics(x), np.stack([pol.dynamics(xi) for xi in x]))
    np.testing.assert_allclose(pol.value(x), np.sum((x - GOAL) ** 2, axis=1))
    # the direction of policy(x) is the direction of the raw SEDS field
    f = pol.dynamics(x)
    cos = np.sum(f * batched, axis=1) / np.linalg.norm(f, axis=1) / np.linalg.norm(batched, axis=1)
    np.testing.assert_allclose(cos, 1.0, atol=1e-12)
    t = torch.as_tensor(x, dtype=torch.float32)
    out = pol(t)
    assert isinstance(out, torch.Tensor) and out.dtype == torch.float32 and out.shape == (10, 2)
    with pytest.raises(ValueError, match="expected positions"):
        pol(np.zeros((4, 3)))


def test_responsibilities_are_stable_far_from_the_data(mixture_fit):
    _, res = mixture_fit
    x = np.array([[1e6, -1e6], [1e3, 0.0], [0.0, 0.0]])
    h = res.policy.responsibilities(x)
    assert np.all(np.isfinite(h))
    np.testing.assert_allclose(h.sum(axis=1), 1.0)
    assert np.all(np.isfinite(res.policy(x)))


def test_speed_comes_from_the_demonstrations_without_a_scene(linear_fit):
    demos, res = linear_fit
    speeds = np.linalg.norm(demos.velocities, axis=1)
    assert res.policy.speed.max_speed == pytest.approx(np.percentile(speeds[speeds > 0], 90))
    assert res.policy.speed.velocity_limit is None
    x = GOAL + np.array([[2.0, 0.0], [0.0, -3.0]])  # far outside the taper radius
    np.testing.assert_allclose(np.linalg.norm(res.policy(x), axis=1), res.policy.speed.max_speed)
    custom = fit_seds(demos, components=1, progress=False, max_speed=0.25, taper_radius=0.1)
    assert custom.policy.speed == SpeedProfile(0.25, 0.1, None)


def test_scene_sets_components_and_velocity_limits():
    scene = load_scene("hallway")
    demos = linear_demos(goal=scene.goal, n=6, scene=scene.source)
    res = fit_seds(demos, progress=False)
    assert res.info["components"] == 6 and res.info["components_source"] == "scene"
    assert res.policy.A_matrices.shape == (6, 2, 2)
    assert np.all(stability_eigenvalues(res.policy.A_matrices) < 0)
    x = scene.grid(0.1)
    v = res.policy(x)
    assert np.all(np.abs(v) <= scene.velocity_limit + 1e-12)
    assert np.max(np.abs(v)) == pytest.approx(float(np.min(scene.velocity_limit)), rel=1e-6)
    # the argument wins over the scene
    assert fit_seds(demos, components=2, progress=False).info["components"] == 2


# -- persistence ------------------------------------------------------------------------------
def test_save_load_round_trip(mixture_fit, tmp_path):
    _, res = mixture_fit
    pol = res.policy
    path = pol.save(tmp_path / "seds.lp")
    back = load_policy(path)
    assert isinstance(back, SEDSPolicy)
    for name in ("goal", "priors", "means", "covariances"):
        np.testing.assert_array_equal(getattr(back, name), getattr(pol, name))
    np.testing.assert_array_equal(back.A_matrices, pol.A_matrices)
    assert back.speed == pol.speed and back.settings == pol.settings
    x = GOAL + np.random.default_rng(1).uniform(-2, 2, (50, 2))
    np.testing.assert_array_equal(back(x), pol(x))
    np.testing.assert_array_equal(back.dynamics(x), pol.dynamics(x))
    np.testing.assert_array_equal(back.value(x), pol.value(x))


def test_bad_state_is_rejected(mixture_fit):
    tensors, config = mixture_fit[1].policy.state()
    with pytest.raises(ModelFileError, match="state version"):
        SEDSPolicy.from_state(tensors, {**config, "state_version": 99})
    with pytest.raises(ModelFileError, match="components"):
        SEDSPolicy.from_state(tensors, {**config, "components": 4})
    unstable = tensors["A"].copy()
    unstable[0] = np.eye(2)
    with pytest.raises(ValueError, match="negative definite"):
        SEDSPolicy.from_state({**tensors, "A": unstable}, config)


def test_train_dispatches_to_seds():
    res = train(linear_demos(n=3), method="seds", components=1, seed=0, progress=False)
    assert isinstance(res.policy, SEDSPolicy)
    np.testing.assert_allclose(res.policy.A_matrices[0], A_TRUE, atol=1e-5)


# -- determinism, model selection -----------------------------------------------------------
def test_same_seed_same_model():
    demos = mixture_demos(n=6)
    a = fit_seds(demos, components=3, seed=5, progress=False, max_iterations=60).policy
    b = fit_seds(demos, components=3, seed=5, progress=False, max_iterations=60).policy
    tensors_a, config_a = a.state()
    tensors_b, config_b = b.state()
    for k in tensors_a:
        np.testing.assert_array_equal(tensors_a[k], tensors_b[k])
    assert config_a == config_b


def test_bic_picks_the_number_of_clusters():
    rng = np.random.default_rng(0)
    centres = np.array([[0.0, 0.0, 0.0, 0.0], [2.0, 0.0, 1.0, 0.0], [0.0, 2.0, 0.0, -1.0]])
    data = np.vstack([rng.normal(c, 0.1, (200, 4)) for c in centres])
    k, bics = select_components(data, 6)
    assert k == 3 and len(bics) == 6


def test_bic_is_the_default():
    res = fit_seds(linear_demos(n=4), progress=False, max_components=4)
    bics = res.info["bic"]
    assert res.info["components_source"] == "bic" and len(bics) == 4
    assert res.info["components"] == int(np.argmin(bics)) + 1


# -- bad input ------------------------------------------------------------------------------
def test_too_many_components():
    demos = Demonstrations.from_trajectories(
        [(np.array([[1.0, 0.0], [0.5, 0.0], [0.0, 0.0]]), np.array([[-1.0, 0], [-1, 0], [0, 0]]))],
        np.zeros(2),
        0.5,
    )
    with pytest.raises(TrainingError, match="only 3 demonstrated points"):
        fit_seds(demos, components=4, progress=False)
    with pytest.raises(TrainingError, match=">= 1"):
        fit_seds(demos, components=0, progress=False)


def test_demonstrations_must_end_at_the_goal():
    demos = linear_demos(n=3)
    moved = Demonstrations(
        demos.positions, demos.velocities, demos.lengths, demos.goal + 0.1, demos.dt
    )
    with pytest.raises(DatasetError, match="do not end at the goal"):
        fit_seds(moved, components=1, progress=False)


def test_scene_of_another_dimension_is_rejected():
    scene = load_scene("hallway")  # 2-D
    demos = linear_demos(A=-np.eye(3), goal=np.zeros(3), n=2, scene=scene.source)
    with pytest.raises(DatasetError, match="3-D but their scene 'hallway' is 2-D"):
        fit_seds(demos, components=1, progress=False)


def test_non_finite_data_is_rejected():
    demos = linear_demos(n=2)
    bad = demos.velocities.copy()
    bad[3, 0] = np.nan
    object.__setattr__(demos, "velocities", bad)  # bypass the dataset's own validation
    with pytest.raises(DatasetError, match="NaN"):
        fit_seds(demos, components=1, progress=False)


def test_no_motion_is_rejected():
    demos = linear_demos(n=2)
    still = Demonstrations(
        demos.positions, np.zeros_like(demos.velocities), demos.lengths, demos.goal, demos.dt
    )
    with pytest.raises(TrainingError, match="velocity is zero"):
        fit_seds(still, components=1, progress=False)


def test_bad_settings_raise():
    demos = linear_demos(n=2)
    with pytest.raises(SettingsError, match="unknown setting"):
        fit_seds(demos, components=1, progress=False, learning_rate=1.0)
    with pytest.raises(SettingsError, match="restarts"):
        fit_seds(demos, components=1, progress=False, restarts=0)
    with pytest.raises(SettingsError, match="covariance_floor"):
        fit_seds(demos, components=1, progress=False, covariance_floor=0.0)


def test_a_prior_of_zero_switches_its_component_off():
    A = np.stack([-np.eye(2), np.array([[-1.0, 5.0], [-5.0, -1.0]])])
    covs = np.stack([np.eye(2)] * 2)
    pol = SEDSPolicy(GOAL, [1.0, 0.0], [GOAL, GOAL], covs, A, SpeedProfile(1.0, 0.1))
    x = GOAL + np.array([[1.0, 0.5], [-0.2, 0.3]])
    np.testing.assert_array_equal(pol.responsibilities(x), [[1.0, 0.0], [1.0, 0.0]])
    np.testing.assert_allclose(pol.dynamics(x), -(x - GOAL))


def test_singular_covariances_are_floored():
    # every point on the line y = y*: the data covariance is singular in y
    line = np.linspace(1.0, 0.0, 40)[:, None] * np.array([[1.0, 0.0]])
    trajs = [(GOAL + s * line, -1.5 * s * line) for s in (1.0, 0.7, -0.8)]
    demos = Demonstrations.from_trajectories(trajs, GOAL, 0.05)
    res = fit_seds(demos, components=2, progress=False)
    pol = res.policy
    s_x = res.info["position_scale"]
    floor = SEDSSettings().covariance_floor * s_x**2
    assert np.all(np.linalg.eigvalsh(pol.covariances) >= floor * (1 - 1e-9))
    assert res.info["relative_mse"] < 1e-6
    x = GOAL + np.random.default_rng(0).normal(size=(100, 2))
    assert np.all(np.isfinite(pol(x)))
    assert np.all(np.sum((x - GOAL) * pol.dynamics(x), axis=1) < 0)


def test_one_responsibilities_kernel_batch_equals_loop():
    # The policy and the initialisation share gmm_responsibilities; a batch equals its rows.
    rng = np.random.default_rng(7)
    a = rng.normal(size=(3, 2, 2))
    covs = a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(2)
    means = GOAL + rng.normal(size=(3, 2))
    priors = np.array([0.5, 0.3, 0.2])
    pol = SEDSPolicy(GOAL, priors, means, covs, np.stack([-np.eye(2)] * 3), SpeedProfile(1.0, 0.1))
    x = GOAL + rng.normal(size=(10, 2))
    h = pol.responsibilities(x)
    chol_inv, log_weight = gmm_factors(priors, covs)
    np.testing.assert_array_equal(h, gmm_responsibilities(x, means, chol_inv, log_weight))
    for i in range(len(x)):
        np.testing.assert_allclose(pol.responsibilities(x[i]), h[i : i + 1], rtol=1e-14, atol=0)
    np.testing.assert_allclose(h.sum(axis=1), 1.0, rtol=1e-14)
