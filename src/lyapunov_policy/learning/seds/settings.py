"""Settings of the SEDS fit (:func:`~.fit.fit_seds`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from lyapunov_policy.settings import Settings, build_settings


@dataclass(frozen=True)
class SEDSSettings(Settings):
    """Tunables of :func:`~.fit.fit_seds` (keyword overrides go through ``build_settings``)."""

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

    def validate(self) -> None:
        self.require(
            self.max_components >= 1, f"max_components must be >= 1, got {self.max_components}"
        )
        self.require(
            min(self.bic_points, self.init_points, self.fit_points) >= 1,
            "the *_points caps must be >= 1",
        )
        self.require(
            self.restarts >= 1 and self.gmm_restarts >= 1, "restarts and gmm_restarts must be >= 1"
        )
        self.require(
            self.max_iterations >= 1, f"max_iterations must be >= 1, got {self.max_iterations}"
        )
        self.require(
            self.tolerance >= 0 and self.gradient_tolerance >= 0, "tolerances must be >= 0"
        )
        self.require(self.threads >= 1, f"threads must be >= 1, got {self.threads}")
        self.require(
            self.covariance_floor > 0, f"covariance_floor must be > 0, got {self.covariance_floor}"
        )
        self.require(
            self.stability_margin > 0, f"stability_margin must be > 0, got {self.stability_margin}"
        )
        self.require(self.goal_tolerance >= 0, "goal_tolerance must be >= 0 (inf: no check)")
        self.require(self.max_speed is None or self.max_speed > 0, "max_speed must be > 0 or None")
        self.require(
            self.taper_radius is None or self.taper_radius > 0, "taper_radius must be > 0 or None"
        )


def seds_settings(base: SEDSSettings | None = None, **overrides: Any) -> SEDSSettings:
    """:class:`SEDSSettings` (or a copy of ``base``) with ``overrides``; ``None`` keeps a value,
    a bad or unknown setting raises :class:`~lyapunov_policy.errors.SettingsError`."""
    return build_settings(SEDSSettings, base, **overrides)
