"""The SEDS policy: a fitted mixture of stable linear systems, and its stability test."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.errors import ModelFileError
from lyapunov_policy.limits import MAX_SEDS_COMPONENTS
from lyapunov_policy.numerics import unit_rows
from lyapunov_policy.policy import (
    FloatArray,
    Policy,
    SpeedProfile,
    config_array,
    config_goal,
    config_number,
)

STATE_VERSION = 1  # layout of the arrays / config in a saved SEDS policy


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
        asym = np.abs(self.covariances - np.swapaxes(self.covariances, 1, 2))
        if np.any(asym > 1e-9 * np.max(np.abs(self.covariances), axis=(1, 2), keepdims=True)):
            raise ValueError("SEDSPolicy: a covariance is not symmetric")
        worst = float(np.max(stability_eigenvalues(self._A)))
        if worst >= 0:
            raise ValueError(
                f"SEDSPolicy: A_k + A_kᵀ is not negative definite (largest eigenvalue {worst:.3g})"
            )
        try:
            self._chol_inv, self._log_weight = gmm_factors(self.priors, self.covariances)
        except np.linalg.LinAlgError:
            raise ValueError("SEDSPolicy: a covariance is not positive definite") from None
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
        return gmm_responsibilities(arr, self.means, self._chol_inv, self._log_weight)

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
        return self.speed.apply(unit_rows(self._dynamics(x)), x, self.goal)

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
        """The policy of a model file's arrays and config: shapes against the config's
        component count, finiteness, priors, symmetric positive-definite covariances and
        negative-definite A_k + A_kᵀ (:class:`ModelFileError` naming the field)."""
        version = config.get("state_version")
        if version != STATE_VERSION:
            raise ModelFileError(
                f"SEDS model state version {version!r} is not supported (expected {STATE_VERSION})"
            )
        k = config_number(config, "components", "", 1, maximum=MAX_SEDS_COMPONENTS, integer=True)
        goal = config_goal(tensors)
        d = goal.size
        why = f"{k} components in {d}D"
        arrays = {
            name: config_array(tensors, name, shape, why)
            for name, shape in (
                ("priors", (k,)),
                ("means", (k, d)),
                ("covariances", (k, d, d)),
                ("A", (k, d, d)),
            )
        }
        speed = SpeedProfile.from_config(config.get("speed"), d)
        settings = config.get("settings", {})
        if not isinstance(settings, dict):
            raise ModelFileError("config field 'settings' must be a table")
        try:
            return cls(goal, **arrays, speed=speed, settings=settings)
        except ValueError as exc:
            raise ModelFileError(f"the SEDS model is invalid: {exc}") from None


def stability_eigenvalues(A: ArrayLike) -> FloatArray:
    """Eigenvalues (K, d) of A_k + A_kᵀ for A (K, d, d); all < 0 means SEDS-stable."""
    a = np.asarray(A, dtype=np.float64)
    return np.asarray(np.linalg.eigvalsh(a + np.swapaxes(a, 1, 2)), dtype=np.float64)


def gmm_factors(priors: FloatArray, covariances: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(L_k⁻¹ (K, d, d), log π_k − ½ log det Σ_k (K,)) of a Gaussian mixture, for
    :func:`gmm_responsibilities`; a covariance that is not positive definite raises
    :class:`numpy.linalg.LinAlgError`.

    The (2π)^(d/2) factor cancels in h_k; a prior that underflowed to 0 gives −inf: that
    component never takes part.
    """
    chol = np.linalg.cholesky(covariances)  # (K, d, d)
    eye = np.broadcast_to(np.eye(chol.shape[-1]), chol.shape)
    chol_inv = np.linalg.solve(chol, eye)  # (K, d, d) L_k⁻¹
    diag = np.diagonal(chol, axis1=1, axis2=2)  # (K, d)
    with np.errstate(divide="ignore"):
        log_prior = np.log(priors)
    return chol_inv, log_prior - np.sum(np.log(diag), axis=1)


def gmm_responsibilities(
    x: FloatArray, means: FloatArray, chol_inv: FloatArray, log_weight: FloatArray
) -> FloatArray:
    """h_k(x) (B, K) at x (B, d) of the mixture of ``means`` (K, d) and :func:`gmm_factors`;
    rows sum to 1 (log-sum-exp, no underflow). The one implementation: the policy and the
    SEDS initialisation both use it."""
    diff = x[:, None, :] - means[None, :, :]  # (B, K, d)
    z = np.einsum("kij,bkj->bki", chol_inv, diff)  # (B, K, d)
    log_p = log_weight[None, :] - 0.5 * np.sum(z * z, axis=2)  # (B, K)
    log_p -= np.max(log_p, axis=1, keepdims=True)
    p = np.exp(log_p)
    return p / np.sum(p, axis=1, keepdims=True)
