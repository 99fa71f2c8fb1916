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

The modules: :mod:`.settings` (:class:`SEDSSettings`), :mod:`.policy` (:class:`SEDSPolicy`,
the mixture's responsibilities), :mod:`.selection` (K by BIC), :mod:`.objective` (θ, J and
L-BFGS) and :mod:`.fit` (:func:`fit_seds`).
"""

from lyapunov_policy.learning.seds.fit import fit_seds
from lyapunov_policy.learning.seds.policy import STATE_VERSION, SEDSPolicy, stability_eigenvalues
from lyapunov_policy.learning.seds.selection import select_components
from lyapunov_policy.learning.seds.settings import SEDSSettings, seds_settings

__all__ = [
    "STATE_VERSION",
    "SEDSPolicy",
    "SEDSSettings",
    "fit_seds",
    "seds_settings",
    "select_components",
    "stability_eigenvalues",
]
