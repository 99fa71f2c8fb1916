"""Fitting SEDS (:func:`fit_seds`): normalise, choose K, initialise from a GMM, minimise the
MSE objective over the stable parametrisation, and map the result back to physical units."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.errors import DatasetError, TrainingError
from lyapunov_policy.learning.result import TrainResult
from lyapunov_policy.learning.seds.objective import Objective, minimise, pack, unpack
from lyapunov_policy.learning.seds.policy import (
    SEDSPolicy,
    gmm_factors,
    gmm_responsibilities,
    stability_eigenvalues,
)
from lyapunov_policy.learning.seds.selection import select_components
from lyapunov_policy.learning.seds.settings import SEDSSettings, seds_settings
from lyapunov_policy.learning.speed import default_speed
from lyapunov_policy.policy import FloatArray
from lyapunov_policy.settings import settings_dict


def fit_seds(
    demos: Demonstrations,
    components: int | None = None,
    settings: SEDSSettings | None = None,
    seed: int = 0,
    progress: bool = True,
    **overrides: Any,
) -> TrainResult:
    """Fit SEDS to ``demos`` (see the module docstring for the model and the objective).

    K is ``components``, else the scene's ``[seds] components`` (when ``demos.scene`` is set),
    else the BIC choice of :func:`select_components` on K = 1..``max_components``. The speed
    profile is that of the Lyapunov policy: :meth:`SpeedProfile.for_scene` of the scene, or (no
    scene) the 90th percentile of the demonstrated speeds with a taper over 5% of the
    demonstrations' extent; ``max_speed`` / ``taper_radius`` override it. Deterministic for a
    given ``seed``.

    Raises :class:`DatasetError` for non-finite data or trajectories that do not end at
    ``demos.goal`` (within ``goal_tolerance`` × the data extent), :class:`TrainingError` for a
    K < 1 or K larger than the number of points, no motion (all velocities zero) or all points
    at the goal. Singular data covariances (e.g. collinear demonstrations) are handled by the
    covariance floor ε.

    Returns a :class:`TrainResult`: ``status`` "converged" when L-BFGS met its tolerances (or
    stopped because no line-search step could improve J at float64 precision), "budget" when it
    hit ``max_iterations``; ``history`` one row per iteration (normalised MSE);
    ``violations["stability"]`` the number of A_k with A_k + A_kᵀ not negative definite in
    physical units (0 by construction; checked); ``info`` the MSEs, K and where it came from.
    """
    t0 = time.perf_counter()
    cfg = seds_settings(settings, **overrides)
    import torch
    from threadpoolctl import threadpool_limits

    # the arrays are small: on a shared machine, extra BLAS/OpenMP threads mostly spin
    threads = torch.get_num_threads()
    torch.set_num_threads(max(1, cfg.threads))
    try:
        with threadpool_limits(limits=max(1, cfg.threads)):
            result = _fit(demos, components, cfg, seed, progress)
    finally:
        torch.set_num_threads(threads)
    result.wall_time = time.perf_counter() - t0
    return result


@dataclass
class _Data:
    """The demonstrations, checked, and their normalised form."""

    goal: FloatArray  # (d,) x*, m
    pos: FloatArray  # (N, d) m
    vel: FloatArray  # (N, d) m/s
    s_x: float  # m, RMS distance of the positions from the goal
    s_v: float  # m/s, RMS speed
    xi: FloatArray  # (N, d) (x − x*) / s_x
    eta: FloatArray  # (N, d) v / s_v
    scene: Any  # the parsed scene of the demonstrations, or None


@dataclass
class _Fit:
    """The restart that won: its θ, J before and after, the optimiser result and history."""

    mse: float
    mse_init: float
    theta: FloatArray
    res: Any  # scipy.optimize.OptimizeResult
    history: list[dict[str, float]]


def _fit(
    demos: Demonstrations,
    components: int | None,
    cfg: SEDSSettings,
    seed: int,
    progress: bool,
) -> TrainResult:
    rng = np.random.default_rng(seed)
    data = _prepare(demos, cfg)
    k, source, bics = _components(data, components, cfg, seed, rng)
    n_points, d = data.pos.shape
    fit_idx = _subsample(n_points, cfg.fit_points, rng)
    init_idx = _subsample(n_points, cfg.init_points, rng)
    best, restart_mse = _optimise(data, fit_idx, init_idx, k, cfg, seed, progress)

    priors, means_n, covs_n, A_n = unpack(best.theta, k, d, cfg)
    A_phys = (data.s_v / data.s_x) * A_n
    means = data.goal + data.s_x * means_n
    covs = data.s_x**2 * covs_n
    eig = stability_eigenvalues(A_phys)
    n_unstable = int(np.sum(np.max(eig, axis=1) >= 0))
    if n_unstable:
        raise TrainingError(
            f"SEDS: {n_unstable} fitted A_k violate A_k + A_kᵀ ≺ 0 (largest eigenvalue "
            f"{float(eig.max()):.3g}); this should be impossible by construction"
        )

    speed = default_speed(demos, data.scene, cfg.max_speed, cfg.taper_radius)
    policy = SEDSPolicy(data.goal, priors, means, covs, A_phys, speed, settings_dict(cfg))
    # physical MSE over every demonstrated point (not only the optimised subsample)
    v_hat = policy.dynamics(data.pos)
    mse_all_phys = float(np.mean(np.sum((v_hat - data.vel) ** 2, axis=1)))
    info: dict[str, Any] = {
        "components": k,
        "components_source": source,
        "bic": bics,
        "objective": "mse",
        "mse_normalised": float(best.mse),  # J on the optimised points (velocity scale s_v = 1)
        "mse_initial_normalised": float(best.mse_init),  # of the restart that won
        "restart_mse_normalised": restart_mse,
        "mse": mse_all_phys,  # mean ‖f(x_n) − v_n‖² over all demonstrated points, (m/s)²
        "relative_mse": mse_all_phys / data.s_v**2,  # the same, divided by the mean ‖v_n‖²
        "position_scale": data.s_x,
        "velocity_scale": data.s_v,
        "points": n_points,
        "fit_points": len(fit_idx),
        "iterations": int(best.res.nit),
        "evaluations": int(best.res.nfev),
        "optimizer_message": str(best.res.message),
        "max_stability_eigenvalue": float(eig.max()),
        "seed": seed,
    }
    return TrainResult(
        policy=policy,
        status="budget" if best.res.status == 1 else "converged",
        history=best.history,
        violations={"stability": n_unstable},
        info=info,
    )


def _prepare(demos: Demonstrations, cfg: SEDSSettings) -> _Data:
    """Check the demonstrations and normalise them (step 1 of the package docstring)."""
    x_goal = np.asarray(demos.goal, dtype=np.float64)
    pos, vel = np.asarray(demos.positions), np.asarray(demos.velocities)
    _check_data(demos, pos, vel, x_goal, cfg)
    d = pos.shape[1]
    e = pos - x_goal  # (N, d)
    s_x = float(np.sqrt(np.mean(np.sum(e * e, axis=1))))
    s_v = float(np.sqrt(np.mean(np.sum(vel * vel, axis=1))))
    if s_x <= 0:
        raise TrainingError("SEDS: every demonstrated position is at the goal; nothing to fit")
    if s_v <= 0:
        raise TrainingError("SEDS: every demonstrated velocity is zero; nothing to fit")
    scene = None
    if demos.scene:
        from lyapunov_policy.scene.scene import parse_scene

        scene = parse_scene(demos.scene, "<demonstrations scene>")
        if scene.dimension != d:
            raise DatasetError(
                f"SEDS: the demonstrations are {d}-D but their scene {scene.name!r} is "
                f"{scene.dimension}-D"
            )
    return _Data(x_goal, pos, vel, s_x, s_v, e / s_x, vel / s_v, scene)


def _components(
    data: _Data,
    components: int | None,
    cfg: SEDSSettings,
    seed: int,
    rng: np.random.Generator,
) -> tuple[int, str, list[float]]:
    """(K, where it came from, the BIC per K when the BIC chose it)."""
    n_points = data.pos.shape[0]
    bics: list[float] = []
    if components is not None:
        k, source = int(components), "argument"
    elif data.scene is not None and data.scene.seds_components is not None:
        k, source = int(data.scene.seds_components), "scene"
    else:
        sub = _subsample(n_points, cfg.bic_points, rng)
        joint = np.hstack([data.xi[sub], data.eta[sub]])
        k, bics = select_components(joint, min(cfg.max_components, n_points), seed, cfg.threads)
        source = "bic"
    if k < 1:
        raise TrainingError(f"SEDS: the number of components must be >= 1, got {k}")
    if k > n_points:
        raise TrainingError(
            f"SEDS: {k} components but only {n_points} demonstrated points; "
            "choose components <= the number of points"
        )
    return k, source, bics


def _optimise(
    data: _Data,
    fit_idx: NDArray[np.int64],
    init_idx: NDArray[np.int64],
    k: int,
    cfg: SEDSSettings,
    seed: int,
    progress: bool,
) -> tuple[_Fit, list[float]]:
    """Initialisation and L-BFGS for each of ``restarts``: the best run and every run's J."""
    d = data.pos.shape[1]
    xi_fit, eta_fit = data.xi[fit_idx], data.eta[fit_idx]
    xi_init, eta_init = data.xi[init_idx], data.eta[init_idx]
    objective = Objective(xi_fit, eta_fit, k, d, cfg)
    best: _Fit | None = None
    restart_mse: list[float] = []
    for r in range(cfg.restarts):
        theta0 = _initial_theta(xi_init, eta_init, xi_fit, eta_fit, k, cfg, seed, r)
        mse_init = objective.mse(theta0)
        history: list[dict[str, float]] = []
        label = f"SEDS L-BFGS {r + 1}/{cfg.restarts}" if cfg.restarts > 1 else "SEDS L-BFGS"
        res = minimise(objective, theta0, cfg, history, progress, label)
        theta, mse = res.x, objective.mse(res.x)
        if not np.isfinite(mse):
            raise TrainingError("SEDS: the objective became non-finite during the optimisation")
        if mse > mse_init:  # L-BFGS never accepts an increase; guard against a bad run anyway
            theta, mse = theta0, mse_init
        restart_mse.append(float(mse))
        if best is None or mse < best.mse:
            best = _Fit(mse, mse_init, theta, res, history)
    assert best is not None  # restarts >= 1 is checked by the settings
    return best, restart_mse


def _check_data(
    demos: Demonstrations, pos: FloatArray, vel: FloatArray, goal: FloatArray, cfg: SEDSSettings
) -> None:
    """Non-finite data or a demonstration that ends farther than ``goal_tolerance`` × the data
    extent (the largest distance of a position from the goal) from x* raise
    :class:`DatasetError`."""
    for name, arr in (("positions", pos), ("velocities", vel), ("goal", goal)):
        if not np.all(np.isfinite(arr)):
            raise DatasetError(f"SEDS: the demonstration {name} contain NaN or infinite values")
    extent = float(np.max(np.linalg.norm(pos - goal, axis=1)))
    tol = cfg.goal_tolerance * extent
    demos.check_ends_at_goal(
        tol,
        allowed=f"{tol:.4g} = goal_tolerance {cfg.goal_tolerance} × data extent {extent:.4g}; "
        "SEDS needs every demonstration to end at the one goal x*",
    )


def _initial_theta(
    xi_init: FloatArray,
    eta_init: FloatArray,
    xi_fit: FloatArray,
    eta_fit: FloatArray,
    k: int,
    cfg: SEDSSettings,
    seed: int,
    restart: int,
) -> FloatArray:
    """θ of restart ``restart``: a GMM on the joint normalised data (ξ, η), then A_k.

    Restart 0 uses scikit-learn's k-means initialisation seeded by ``seed``; later restarts use
    k-means++ seeded by ``seed + restart`` (more diverse starting points: the MSE objective is
    non-convex and different GMMs lead to different local minima).
    """
    from sklearn.mixture import GaussianMixture

    d = xi_init.shape[1]
    gmm = GaussianMixture(
        k,
        covariance_type="full",
        random_state=seed + restart,
        reg_covar=1e-6,
        n_init=cfg.gmm_restarts,
        max_iter=200,
        init_params="kmeans" if restart == 0 else "k-means++",
    )
    gmm.fit(np.hstack([xi_init, eta_init]))
    priors = np.maximum(gmm.weights_, 1e-8)
    priors = priors / priors.sum()
    means = gmm.means_[:, :d].copy()
    covs = gmm.covariances_[:, :d, :d].copy()
    chol_inv, log_weight = gmm_factors(priors, covs + cfg.covariance_floor * np.eye(d))
    h = gmm_responsibilities(xi_fit, means, chol_inv, log_weight)
    A = _least_squares_A(xi_fit, eta_fit, h)
    return pack(priors, means, covs, A, cfg)


def _subsample(n: int, cap: int, rng: np.random.Generator) -> NDArray[np.int64]:
    """Sorted indices of min(n, cap) points drawn without replacement (all when n <= cap)."""
    if n <= cap:
        return np.arange(n, dtype=np.int64)
    return np.sort(rng.choice(n, size=cap, replace=False)).astype(np.int64)


def _least_squares_A(xi: FloatArray, eta: FloatArray, h: FloatArray) -> FloatArray:
    """A_k (K, d, d) minimising Σ_n ‖η_n − Σ_k h_nk A_k ξ_n‖² (small ridge), unconstrained."""
    n, d = xi.shape
    k = h.shape[1]
    phi = (h[:, :, None] * xi[:, None, :]).reshape(n, k * d)  # (N, K d)
    gram = phi.T @ phi
    ridge = 1e-8 * (np.trace(gram) / (k * d) + 1.0)
    w = np.linalg.solve(gram + ridge * np.eye(k * d), phi.T @ eta)  # (K d, d)
    return np.transpose(w.reshape(k, d, d), (0, 2, 1)).copy()  # A_k[i, j] = w[k d + j, i]
