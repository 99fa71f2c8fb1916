"""The SEDS parametrisation θ (stable by construction), the MSE objective J(θ) and its
L-BFGS minimiser (see the package docstring for the parametrisation)."""

from __future__ import annotations

from typing import Any

import numpy as np

from lyapunov_policy.learning.seds.settings import SEDSSettings
from lyapunov_policy.policy import FloatArray


# -- parametrisation ---------------------------------------------------------------------------
def _sizes(k: int, d: int) -> tuple[int, int, int, int, int]:
    tri = d * (d + 1) // 2
    skew = d * (d - 1) // 2
    return k, k * d, k * tri, k * tri, k * skew  # logits, means, C, L, S


def pack(
    priors: FloatArray, means: FloatArray, covs: FloatArray, A: FloatArray, cfg: SEDSSettings
) -> FloatArray:
    """θ from (projected) initial parameters: the inverse of :func:`unpack`."""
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


def unpack_torch(theta: Any, k: int, d: int, cfg: SEDSSettings) -> tuple[Any, Any, Any, Any]:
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


def unpack(
    theta: FloatArray, k: int, d: int, cfg: SEDSSettings
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """(π, μ, Σ, A) in normalised units as NumPy arrays."""
    import torch

    with torch.no_grad():
        log_pi, mu, cov, A = unpack_torch(torch.from_numpy(theta), k, d, cfg)
    return (
        torch.exp(log_pi).numpy().copy(),
        mu.numpy().copy(),
        cov.numpy().copy(),
        A.numpy().copy(),
    )


class Objective:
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

        log_pi, mu, cov, A = unpack_torch(theta, self.k, self.d, self.cfg)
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


def minimise(
    objective: Objective,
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
