"""SEDS: the Stable Estimator of Dynamical Systems (Khansari-Zadeh & Billard, 2011), the baseline.

The model is a mixture of linear systems that all share the goal x* as their equilibrium,

    f(x) = Σ_k h_k(x) A_k (x − x*),      h_k(x) = π_k N(x; μ_k, Σ_k) / Σ_j π_j N(x; μ_j, Σ_j),

h_k the responsibilities of a Gaussian mixture over positions. With A_k + A_kᵀ ≺ 0 for every k
(the SEDS paper's sufficient conditions, with b_k = −A_k x*) the system is globally
asymptotically stable at x* with the quadratic Lyapunov function V(x) = (x − x*)ᵀ(x − x*):
V̇ = 2 Σ_k h_k eᵀ A_k e < 0 for every e = x − x* ≠ 0, as the h_k are non-negative and sum to one.

Fitting (:func:`fit_seds`):

1. Normalise: ξ = (x − x*) / s_x and η = v / s_v with *scalar* scales (s_x the RMS distance of
   the demonstrated positions from the goal, s_v the RMS demonstrated speed), so metres and
   millimetres (LASA) behave alike. A uniform scale maps a normalised Ã_k to the physical
   A_k = (s_v / s_x) Ã_k, a positive multiple, so negative definiteness carries over exactly;
   a per-axis scale would not preserve it in general, which is why none is used.
2. Initialise a Gaussian mixture on the joint normalised data (ξ, η) (scikit-learn, seeded);
   its position marginals give π_k, μ_k, Σ_k, and the A_k start from a joint least-squares fit
   of η ≈ Σ_k h_k(ξ) A_k ξ, projected onto the stable set. With ``restarts`` > 1, several such
   initialisations are each optimised and the lowest J wins (the objective is non-convex).
3. Minimise the MSE objective of the SEDS paper, J = (1/N) Σ_n ‖η̂(ξ_n) − η_n‖² (the paper's
   1/(2T) Σ‖·‖² up to a constant factor), over all parameters at once with L-BFGS (SciPy, with
   torch float64 gradients). The stability constraints hold *by construction* of the
   parametrisation, so the optimisation is unconstrained:

       A_k   = −(L_k L_kᵀ + δ I) + (S_k − S_kᵀ)    ⇒  A_k + A_kᵀ = −2 (L_k L_kᵀ + δ I) ≼ −2δ I,
       Σ_k   = C_k C_kᵀ + ε I                       (ε: the covariance floor, never singular),
       π     = softmax(logits),

   L_k, C_k lower triangular, S_k strictly upper triangular. δ (``stability_margin``) and ε
   (``covariance_floor``) are in normalised units.

The likelihood objective of the SEDS paper is not implemented: the MSE objective measures
directly what the evaluation compares, the reproduced velocities.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.errors import DatasetError, ModelFileError, TrainingError
from lyapunov_policy.learning.result import TrainResult
from lyapunov_policy.policy import FloatArray, Policy, SpeedProfile
from lyapunov_policy.settings import build_settings, settings_dict

STATE_VERSION = 1  # layout of the arrays / config in a saved SEDS policy


@dataclass(frozen=True)
class SEDSSettings:
    """Tunables of :func:`fit_seds` (keyword overrides go through ``build_settings``)."""

    max_components: int = 12  # largest K tried by the BIC default (when K is not given)
    bic_points: int = 4000  # points subsampled for the BIC model selection
    init_points: int = 10000  # points subsampled for the GMM initialisation
    fit_points: int = 20000  # points subsampled for the MSE optimisation (all when fewer)
    restarts: int = 1  # independent GMM initialisations, each fully optimised; the best wins
    gmm_restarts: int = 1  # scikit-learn GaussianMixture n_init for each initialisation
    max_iterations: int = 1000  # L-BFGS iteration budget
    tolerance: float = 1e-7  # L-BFGS stops when an iteration lowers J by less than this (J ~ 1)
    gradient_tolerance: float = 1e-8  # L-BFGS stops when the largest |∂J/∂θ| falls below this
    threads: int = 1  # BLAS / torch threads during the fit (small arrays: 1 avoids overhead)
    covariance_floor: float = 1e-4  # ε added to every Σ_k, normalised position units squared
    stability_margin: float = 1e-3  # δ: Ã_k + Ã_kᵀ ≼ −2δ I in normalised units
    goal_tolerance: float = 0.02  # max trajectory-end distance from x*, fraction of data extent
    max_speed: float | None = None  # m/s; None: the scene's velocity limit, else demo speeds
    taper_radius: float | None = None  # m; None: 5% of the scene / demonstration extent


def _check_settings(s: SEDSSettings) -> SEDSSettings:
    checks = [
        (s.max_components >= 1, f"max_components must be >= 1, got {s.max_components}"),
        (min(s.bic_points, s.init_points, s.fit_points) >= 1, "the *_points caps must be >= 1"),
        (s.restarts >= 1 and s.gmm_restarts >= 1, "restarts and gmm_restarts must be >= 1"),
        (s.max_iterations >= 1, f"max_iterations must be >= 1, got {s.max_iterations}"),
        (s.tolerance >= 0 and s.gradient_tolerance >= 0, "tolerances must be >= 0"),
        (s.threads >= 1, f"threads must be >= 1, got {s.threads}"),
        (s.covariance_floor > 0, f"covariance_floor must be > 0, got {s.covariance_floor}"),
        (s.stability_margin > 0, f"stability_margin must be > 0, got {s.stability_margin}"),
        (s.goal_tolerance >= 0, "goal_tolerance must be >= 0 (inf: no check)"),
        (s.max_speed is None or s.max_speed > 0, "max_speed must be > 0 or None"),
        (s.taper_radius is None or s.taper_radius > 0, "taper_radius must be > 0 or None"),
    ]
    for ok, msg in checks:
        if not ok:
            raise TrainingError(f"SEDSSettings: {msg}")
    return s


# ---------------------------------------------------------------------------------------------
# the policy
# ---------------------------------------------------------------------------------------------
class SEDSPolicy(Policy):
    """A fitted SEDS model as a policy (physical units: m, m/s).

    ``dynamics(x)`` is the raw SEDS vector field f(x) (B, d); ``policy(x)`` keeps its direction
    f/‖f‖ and takes the magnitude from the :class:`SpeedProfile` (as the Lyapunov policy does);
    ``value(x)`` = ‖x − x*‖². The arrays are priors (K,), means (K, d), covariances (K, d, d)
    and A (K, d, d); every A_k + A_kᵀ must be negative definite (checked on construction).
    """

    kind = "seds"

    def __init__(
        self,
        goal: ArrayLike,
        priors: ArrayLike,
        means: ArrayLike,
        covariances: ArrayLike,
        A: ArrayLike,
        speed: SpeedProfile,
        settings: dict[str, Any] | None = None,
    ) -> None:
        self.goal = np.asarray(goal, dtype=np.float64).ravel()
        d = self.goal.shape[0]
        self.priors = np.asarray(priors, dtype=np.float64).ravel()
        k = self.priors.shape[0]
        self.means = np.asarray(means, dtype=np.float64)
        self.covariances = np.asarray(covariances, dtype=np.float64)
        self._A = np.asarray(A, dtype=np.float64)
        for name, arr, shape in (
            ("means", self.means, (k, d)),
            ("covariances", self.covariances, (k, d, d)),
            ("A", self._A, (k, d, d)),
        ):
            if arr.shape != shape:
                raise ValueError(f"SEDSPolicy: {name} has shape {arr.shape}, expected {shape}")
        if k == 0 or np.any(self.priors < 0) or not np.isclose(self.priors.sum(), 1.0):
            raise ValueError("SEDSPolicy: priors must be >= 0 and sum to 1")
        arrays = (self.goal, self.priors, self.means, self.covariances, self._A)
        if not all(np.all(np.isfinite(a)) for a in arrays):
            raise ValueError("SEDSPolicy: the parameters contain NaN or infinite values")
        worst = float(np.max(stability_eigenvalues(self._A)))
        if worst >= 0:
            raise ValueError(
                f"SEDSPolicy: A_k + A_kᵀ is not negative definite (largest eigenvalue {worst:.3g})"
            )
        try:
            chol = np.linalg.cholesky(self.covariances)  # (K, d, d)
        except np.linalg.LinAlgError:
            raise ValueError("SEDSPolicy: a covariance is not positive definite") from None
        eye = np.broadcast_to(np.eye(d), chol.shape)
        self._chol_inv = np.linalg.solve(chol, eye)  # (K, d, d) L_k⁻¹
        diag = np.diagonal(chol, axis1=1, axis2=2)  # (K, d)
        # log π_k − ½ log det Σ_k (the (2π)^(d/2) factor cancels in h_k); a prior that
        # underflowed to 0 gives −inf: that component never takes part
        with np.errstate(divide="ignore"):
            log_prior = np.log(self.priors)
        self._log_weight = log_prior - np.sum(np.log(diag), axis=1)  # (K,)
        self.speed = speed
        self.settings = dict(settings or {})

    @property
    def n_components(self) -> int:
        return int(self.priors.shape[0])

    @property
    def A_matrices(self) -> FloatArray:
        """(K, d, d) the A_k of the model, physical units (1/s); a copy."""
        return self._A.copy()

    def responsibilities(self, x: ArrayLike) -> FloatArray:
        """h_k(x): (B, K) for positions x (B, d) m; rows sum to 1 (log-sum-exp, no underflow)."""
        arr = np.atleast_2d(np.asarray(x, dtype=np.float64))
        diff = arr[:, None, :] - self.means[None, :, :]  # (B, K, d)
        z = np.einsum("kij,bkj->bki", self._chol_inv, diff)  # (B, K, d)
        log_p = self._log_weight[None, :] - 0.5 * np.sum(z * z, axis=2)  # (B, K)
        log_p -= np.max(log_p, axis=1, keepdims=True)
        p = np.exp(log_p)
        return p / np.sum(p, axis=1, keepdims=True)

    def dynamics(self, x: Any) -> Any:
        """The raw SEDS field f(x) = Σ_k h_k(x) A_k (x − x*), m/s; x (B, d) or (d,)."""
        arr, single, back = self._prepare(x)
        f = self._dynamics(arr)
        return back(f[0] if single else f)

    def _dynamics(self, x: FloatArray) -> FloatArray:
        h = self.responsibilities(x)  # (B, K)
        e = x - self.goal  # (B, d)
        Ae = np.einsum("kij,bj->bki", self._A, e)  # (B, K, d)
        return np.einsum("bk,bki->bi", h, Ae)

    def batch_velocity(self, x: FloatArray) -> FloatArray:
        f = self._dynamics(x)
        n = np.linalg.norm(f, axis=1, keepdims=True)
        direction = np.divide(f, n, out=np.zeros_like(f), where=n > 0)
        return self.speed.apply(direction, x, self.goal)

    def batch_value(self, x: FloatArray) -> FloatArray:
        return np.sum((x - self.goal) ** 2, axis=1)

    # -- persistence ---------------------------------------------------------------------------
    def state(self) -> tuple[dict[str, FloatArray], dict[str, Any]]:
        from lyapunov_policy._version import __version__

        tensors = {
            "goal": self.goal,
            "priors": self.priors,
            "means": self.means,
            "covariances": self.covariances,
            "A": self._A,
        }
        config = {
            "state_version": STATE_VERSION,
            "library_version": __version__,
            "components": self.n_components,
            "goal": self.goal.tolist(),
            "speed": self.speed.to_config(),
            "settings": self.settings,
        }
        return tensors, config

    @classmethod
    def from_state(cls, tensors: dict[str, FloatArray], config: dict[str, Any]) -> Policy:
        version = config.get("state_version")
        if version != STATE_VERSION:
            raise ModelFileError(
                f"SEDS model state version {version!r} is not supported (expected {STATE_VERSION})"
            )
        policy = cls(
            tensors["goal"],
            tensors["priors"],
            tensors["means"],
            tensors["covariances"],
            tensors["A"],
            SpeedProfile.from_config(config["speed"]),
            config.get("settings", {}),
        )
        if policy.n_components != int(config["components"]):
            raise ModelFileError(
                f"SEDS model: config says {config['components']} components, arrays hold "
                f"{policy.n_components}"
            )
        return policy


def stability_eigenvalues(A: ArrayLike) -> FloatArray:
    """Eigenvalues (K, d) of A_k + A_kᵀ for A (K, d, d); all < 0 means SEDS-stable."""
    a = np.asarray(A, dtype=np.float64)
    return np.asarray(np.linalg.eigvalsh(a + np.swapaxes(a, 1, 2)), dtype=np.float64)


# ---------------------------------------------------------------------------------------------
# model selection
# ---------------------------------------------------------------------------------------------
def select_components(
    data: ArrayLike, max_components: int, seed: int = 0, threads: int = 1
) -> tuple[int, list[float]]:
    """K in 1..max_components with the smallest BIC of a full-covariance GMM on ``data`` (N, D).

    Returns (K, [BIC for K = 1, 2, ...]). ``max_components`` is capped at N. ``threads`` limits
    the BLAS threads (small problems: more threads mostly spin on a shared machine).
    """
    from sklearn.mixture import GaussianMixture
    from threadpoolctl import threadpool_limits

    x = np.asarray(data, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 1:
        raise TrainingError(f"select_components: expected data of shape (N, D), got {x.shape}")
    k_max = min(int(max_components), x.shape[0])
    if k_max < 1:
        raise TrainingError(f"select_components: max_components must be >= 1, got {max_components}")
    bics = []
    with threadpool_limits(limits=max(1, threads)):
        for k in range(1, k_max + 1):
            gmm = GaussianMixture(k, covariance_type="full", random_state=seed, reg_covar=1e-6)
            gmm.fit(x)
            bics.append(float(gmm.bic(x)))
    return int(np.argmin(bics)) + 1, bics


# ---------------------------------------------------------------------------------------------
# fitting
# ---------------------------------------------------------------------------------------------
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
    cfg = _check_settings(build_settings(SEDSSettings, settings, **overrides))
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


def _fit(
    demos: Demonstrations,
    components: int | None,
    cfg: SEDSSettings,
    seed: int,
    progress: bool,
) -> TrainResult:
    rng = np.random.default_rng(seed)

    x_goal = np.asarray(demos.goal, dtype=np.float64)
    pos, vel = np.asarray(demos.positions), np.asarray(demos.velocities)
    _check_data(demos, pos, vel, x_goal, cfg)
    n_points, d = pos.shape

    e = pos - x_goal  # (N, d)
    s_x = float(np.sqrt(np.mean(np.sum(e * e, axis=1))))
    s_v = float(np.sqrt(np.mean(np.sum(vel * vel, axis=1))))
    if s_x <= 0:
        raise TrainingError("SEDS: every demonstrated position is at the goal; nothing to fit")
    if s_v <= 0:
        raise TrainingError("SEDS: every demonstrated velocity is zero; nothing to fit")
    xi, eta = e / s_x, vel / s_v  # normalised, (N, d) each

    scene = None
    if demos.scene:
        from lyapunov_policy.scene.scene import parse_scene

        scene = parse_scene(demos.scene, "<demonstrations scene>")
        if scene.dimension != d:
            raise DatasetError(
                f"SEDS: the demonstrations are {d}-D but their scene {scene.name!r} is "
                f"{scene.dimension}-D"
            )

    # -- K --------------------------------------------------------------------------------------
    bics: list[float] = []
    if components is not None:
        k, source = int(components), "argument"
    elif scene is not None and scene.seds_components is not None:
        k, source = int(scene.seds_components), "scene"
    else:
        sub = _subsample(n_points, cfg.bic_points, rng)
        k, bics = select_components(
            np.hstack([xi[sub], eta[sub]]), min(cfg.max_components, n_points), seed, cfg.threads
        )
        source = "bic"
    if k < 1:
        raise TrainingError(f"SEDS: the number of components must be >= 1, got {k}")
    if k > n_points:
        raise TrainingError(
            f"SEDS: {k} components but only {n_points} demonstrated points; "
            "choose components <= the number of points"
        )

    # -- initialisation and optimisation, best of ``restarts`` -------------------------------
    fit_idx = _subsample(n_points, cfg.fit_points, rng)
    init_idx = _subsample(n_points, cfg.init_points, rng)
    xi_fit, eta_fit = xi[fit_idx], eta[fit_idx]
    objective = _Objective(xi_fit, eta_fit, k, d, cfg)
    best: tuple[float, float, FloatArray, Any, list[dict[str, float]]] | None = None
    restart_mse: list[float] = []
    for r in range(cfg.restarts):
        theta0 = _initial_theta(xi[init_idx], eta[init_idx], xi_fit, eta_fit, k, cfg, seed, r)
        mse_init = objective.mse(theta0)
        history: list[dict[str, float]] = []
        label = f"SEDS L-BFGS {r + 1}/{cfg.restarts}" if cfg.restarts > 1 else "SEDS L-BFGS"
        res = _minimise(objective, theta0, cfg, history, progress, label)
        theta, mse = res.x, objective.mse(res.x)
        if not np.isfinite(mse):
            raise TrainingError("SEDS: the objective became non-finite during the optimisation")
        if mse > mse_init:  # L-BFGS never accepts an increase; guard against a bad run anyway
            theta, mse = theta0, mse_init
        restart_mse.append(float(mse))
        if best is None or mse < best[0]:
            best = (mse, mse_init, theta, res, history)
    assert best is not None  # restarts >= 1 is checked by the settings
    mse, mse_init, theta, res, history = best

    priors, means_n, covs_n, A_n = _unpack_np(theta, k, d, cfg)
    A_phys = (s_v / s_x) * A_n
    means = x_goal + s_x * means_n
    covs = s_x**2 * covs_n
    eig = stability_eigenvalues(A_phys)
    n_unstable = int(np.sum(np.max(eig, axis=1) >= 0))
    if n_unstable:
        raise TrainingError(
            f"SEDS: {n_unstable} fitted A_k violate A_k + A_kᵀ ≺ 0 (largest eigenvalue "
            f"{float(eig.max()):.3g}); this should be impossible by construction"
        )

    speed = _default_speed(pos, vel, x_goal, scene, cfg)
    policy = SEDSPolicy(x_goal, priors, means, covs, A_phys, speed, settings_dict(cfg))

    # physical MSE over every demonstrated point (not only the optimised subsample)
    v_hat = policy.dynamics(pos)
    mse_all_phys = float(np.mean(np.sum((v_hat - vel) ** 2, axis=1)))
    status = "budget" if res.status == 1 else "converged"
    info: dict[str, Any] = {
        "components": k,
        "components_source": source,
        "bic": bics,
        "objective": "mse",
        "mse_normalised": float(mse),  # J on the optimised points (velocity scale s_v = 1)
        "mse_initial_normalised": float(mse_init),  # of the restart that won
        "restart_mse_normalised": restart_mse,
        "mse": mse_all_phys,  # mean ‖f(x_n) − v_n‖² over all demonstrated points, (m/s)²
        "relative_mse": mse_all_phys / s_v**2,  # the same, divided by the mean ‖v_n‖²
        "position_scale": s_x,
        "velocity_scale": s_v,
        "points": n_points,
        "fit_points": len(fit_idx),
        "iterations": int(res.nit),
        "evaluations": int(res.nfev),
        "optimizer_message": str(res.message),
        "max_stability_eigenvalue": float(eig.max()),
        "seed": seed,
    }
    return TrainResult(
        policy=policy,
        status=status,
        history=history,
        violations={"stability": n_unstable},
        info=info,
    )


def _default_speed(
    pos: FloatArray, vel: FloatArray, goal: FloatArray, scene: Any, cfg: SEDSSettings
) -> SpeedProfile:
    """The speed handling of the Lyapunov policy: the scene's profile when there is a scene,
    else a top speed at the 90th percentile of the non-zero demonstrated speeds and a taper over
    5% of the demonstrations' extent (largest side of the data ∪ goal box), no per-axis limit;
    ``max_speed`` / ``taper_radius`` override either."""
    if scene is not None:
        base = SpeedProfile.for_scene(scene.velocity_limit, scene.scale)
    else:
        speeds = np.linalg.norm(vel, axis=1)
        speeds = speeds[speeds > 0]
        top = float(np.percentile(speeds, 90)) if speeds.size else 1.0
        lo = np.minimum(pos.min(axis=0), goal)
        hi = np.maximum(pos.max(axis=0), goal)
        base = SpeedProfile(top, 0.05 * float(np.max(hi - lo)), None)
    return SpeedProfile(
        cfg.max_speed if cfg.max_speed is not None else base.max_speed,
        cfg.taper_radius if cfg.taper_radius is not None else base.taper_radius,
        base.velocity_limit,
    )


def _check_data(
    demos: Demonstrations, pos: FloatArray, vel: FloatArray, goal: FloatArray, cfg: SEDSSettings
) -> None:
    for name, arr in (("positions", pos), ("velocities", vel), ("goal", goal)):
        if not np.all(np.isfinite(arr)):
            raise DatasetError(f"SEDS: the demonstration {name} contain NaN or infinite values")
    ends = pos[demos.offsets + demos.lengths - 1]  # (K_traj, d)
    gap = np.linalg.norm(ends - goal, axis=1)
    extent = float(np.max(np.linalg.norm(pos - goal, axis=1)))
    tol = cfg.goal_tolerance * extent
    if np.any(gap > tol):
        j = int(np.argmax(gap))
        raise DatasetError(
            f"SEDS: trajectory {j} ends {gap[j]:.4g} from the goal {goal.tolist()} (tolerance "
            f"{tol:.4g} = goal_tolerance {cfg.goal_tolerance} × data extent {extent:.4g}); "
            "SEDS needs every demonstration to end at the one goal x*"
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
    h = _responsibilities_np(xi_fit, priors, means, covs + cfg.covariance_floor * np.eye(d))
    A = _least_squares_A(xi_fit, eta_fit, h)
    return _pack(priors, means, covs, A, cfg)


def _subsample(n: int, cap: int, rng: np.random.Generator) -> NDArray[np.int64]:
    """Sorted indices of min(n, cap) points drawn without replacement (all when n <= cap)."""
    if n <= cap:
        return np.arange(n, dtype=np.int64)
    return np.sort(rng.choice(n, size=cap, replace=False)).astype(np.int64)


def _responsibilities_np(
    x: FloatArray, priors: FloatArray, means: FloatArray, covs: FloatArray
) -> FloatArray:
    """(N, K) GMM responsibilities, log-sum-exp stable."""
    chol = np.linalg.cholesky(covs)
    inv = np.linalg.inv(chol)
    z = np.einsum("kij,nkj->nki", inv, x[:, None, :] - means[None])
    logp = np.log(priors) - np.sum(np.log(np.diagonal(chol, axis1=1, axis2=2)), axis=1)
    logp = logp[None] - 0.5 * np.sum(z * z, axis=2)
    logp -= logp.max(axis=1, keepdims=True)
    p = np.exp(logp)
    return p / p.sum(axis=1, keepdims=True)


def _least_squares_A(xi: FloatArray, eta: FloatArray, h: FloatArray) -> FloatArray:
    """A_k (K, d, d) minimising Σ_n ‖η_n − Σ_k h_nk A_k ξ_n‖² (small ridge), unconstrained."""
    n, d = xi.shape
    k = h.shape[1]
    phi = (h[:, :, None] * xi[:, None, :]).reshape(n, k * d)  # (N, K d)
    gram = phi.T @ phi
    ridge = 1e-8 * (np.trace(gram) / (k * d) + 1.0)
    w = np.linalg.solve(gram + ridge * np.eye(k * d), phi.T @ eta)  # (K d, d)
    return np.transpose(w.reshape(k, d, d), (0, 2, 1)).copy()  # A_k[i, j] = w[k d + j, i]


# -- parametrisation ---------------------------------------------------------------------------
def _sizes(k: int, d: int) -> tuple[int, int, int, int, int]:
    tri = d * (d + 1) // 2
    skew = d * (d - 1) // 2
    return k, k * d, k * tri, k * tri, k * skew  # logits, means, C, L, S


def _pack(
    priors: FloatArray, means: FloatArray, covs: FloatArray, A: FloatArray, cfg: SEDSSettings
) -> FloatArray:
    """θ from (projected) initial parameters: the inverse of :func:`_unpack_np`."""
    d = means.shape[1]
    eps, delta = cfg.covariance_floor, cfg.stability_margin
    eye = np.eye(d)
    rows, cols = np.tril_indices(d)
    urows, ucols = np.triu_indices(d, 1)
    # Σ_k − εI, eigenvalues clipped to stay positive, so that Σ_k = C Cᵀ + εI
    lam, vec = np.linalg.eigh(covs)
    lam = np.maximum(lam - eps, 1e-3 * eps)
    c = np.linalg.cholesky(np.einsum("kij,kj,klj->kil", vec, lam, vec))
    # symmetric part of A_k clipped to ≼ −2δ so that −(sym + δI) = L Lᵀ is positive definite
    sym = 0.5 * (A + np.swapaxes(A, 1, 2))
    skew = 0.5 * (A - np.swapaxes(A, 1, 2))
    mu, vec = np.linalg.eigh(sym)
    mu = np.minimum(mu, -2.0 * delta)
    sym = np.einsum("kij,kj,klj->kil", vec, mu, vec)
    ell = np.linalg.cholesky(-sym - delta * eye)
    return np.concatenate(
        [
            np.log(priors),
            means.ravel(),
            c[:, rows, cols].ravel(),
            ell[:, rows, cols].ravel(),
            skew[:, urows, ucols].ravel(),
        ]
    )


def _unpack_torch(theta: Any, k: int, d: int, cfg: SEDSSettings) -> tuple[Any, Any, Any, Any]:
    """(log π (K,), μ (K, d), Σ (K, d, d), A (K, d, d)) from θ, as torch tensors (normalised)."""
    import torch

    sizes = _sizes(k, d)
    logits, means, c_flat, l_flat, s_flat = torch.split(theta, list(sizes))
    rows, cols = torch.tril_indices(d, d)
    urows, ucols = torch.triu_indices(d, d, 1)
    eye = torch.eye(d, dtype=theta.dtype)
    c = theta.new_zeros(k, d, d)
    c[:, rows, cols] = c_flat.reshape(k, -1)
    ell = theta.new_zeros(k, d, d)
    ell[:, rows, cols] = l_flat.reshape(k, -1)
    s = theta.new_zeros(k, d, d)
    s[:, urows, ucols] = s_flat.reshape(k, -1)
    cov = c @ c.transpose(1, 2) + cfg.covariance_floor * eye
    A = -(ell @ ell.transpose(1, 2) + cfg.stability_margin * eye) + (s - s.transpose(1, 2))
    return torch.log_softmax(logits, 0), means.reshape(k, d), cov, A


def _unpack_np(
    theta: FloatArray, k: int, d: int, cfg: SEDSSettings
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """(π, μ, Σ, A) in normalised units as NumPy arrays."""
    import torch

    with torch.no_grad():
        log_pi, mu, cov, A = _unpack_torch(torch.from_numpy(theta), k, d, cfg)
    return (
        torch.exp(log_pi).numpy().copy(),
        mu.numpy().copy(),
        cov.numpy().copy(),
        A.numpy().copy(),
    )


class _Objective:
    """J(θ) = mean_n ‖Σ_k h_k(ξ_n) A_k ξ_n − η_n‖² and its gradient (torch float64)."""

    def __init__(self, xi: FloatArray, eta: FloatArray, k: int, d: int, cfg: SEDSSettings):
        import torch

        self.xi = torch.from_numpy(np.ascontiguousarray(xi.T))  # (d, N)
        self.eta = torch.from_numpy(np.ascontiguousarray(eta.T))  # (d, N)
        self.k, self.d, self.cfg = k, d, cfg
        self.last_x: FloatArray | None = None
        self.last_f = np.inf

    def _loss(self, theta: Any) -> Any:
        import torch

        log_pi, mu, cov, A = _unpack_torch(theta, self.k, self.d, self.cfg)
        chol = torch.linalg.cholesky(cov)  # (K, d, d)
        eye = torch.eye(self.d, dtype=chol.dtype).expand_as(chol)
        # invert the small factors, then one batched matmul: far cheaper than a triangular
        # solve against all N points
        chol_inv = torch.linalg.solve_triangular(chol, eye, upper=False)  # (K, d, d)
        z = chol_inv @ self.xi[None] - (chol_inv @ mu[:, :, None])  # (K, d, N)
        log_det_half = torch.log(torch.diagonal(chol, dim1=1, dim2=2)).sum(1)  # (K,)
        log_p = (log_pi - log_det_half)[:, None] - 0.5 * (z * z).sum(1)  # (K, N)
        # floor the log-responsibilities at e^-200 of the largest: without it the exponentials
        # of far-away components are subnormal floats, which slow CPU arithmetic 10-100x; the
        # change to h is below 1e-86
        log_p = log_p - log_p.max(0, keepdim=True).values.detach()
        h = torch.softmax(torch.clamp(log_p, min=-200.0), dim=0)  # (K, N)
        pred = (h[:, None, :] * (A @ self.xi[None])).sum(0)  # (d, N)
        return ((pred - self.eta) ** 2).sum(0).mean()

    def value_and_grad(self, theta_np: FloatArray) -> tuple[float, FloatArray]:
        import torch

        theta = torch.tensor(theta_np, dtype=torch.float64, requires_grad=True)
        loss = self._loss(theta)
        (grad,) = torch.autograd.grad(loss, theta)
        f = float(loss.detach())
        self.last_x, self.last_f = theta_np.copy(), f
        if not np.isfinite(f):
            return f, np.zeros_like(theta_np)
        return f, grad.numpy().copy()

    def mse(self, theta_np: FloatArray) -> float:
        import torch

        with torch.no_grad():
            return float(self._loss(torch.from_numpy(np.asarray(theta_np, dtype=np.float64))))


def _minimise(
    objective: _Objective,
    theta0: FloatArray,
    cfg: SEDSSettings,
    history: list[dict[str, float]],
    progress: bool,
    label: str,
) -> Any:
    from scipy.optimize import minimize
    from tqdm.auto import tqdm

    bar = tqdm(
        total=cfg.max_iterations, desc=label, disable=None if progress else True, leave=False
    )

    def callback(xk: FloatArray) -> None:
        if objective.last_x is not None and np.array_equal(xk, objective.last_x):
            f = objective.last_f
        else:
            f = objective.mse(xk)
        history.append({"iteration": float(len(history) + 1), "mse": f})
        bar.update(1)
        bar.set_postfix(mse=f"{f:.3e}")

    try:
        res = minimize(
            objective.value_and_grad,
            theta0,
            jac=True,
            method="L-BFGS-B",
            callback=callback,
            options={
                "maxiter": cfg.max_iterations,
                "maxfun": 4 * cfg.max_iterations,
                "ftol": cfg.tolerance,
                "gtol": cfg.gradient_tolerance,
                "maxcor": 20,
            },
        )
    finally:
        bar.close()
    return res
