"""Model selection for SEDS: the number of Gaussian components K by BIC."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.errors import TrainingError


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
