"""Exact 2D ellipse obstacles: the shape (:class:`EllipseHull`) and its exact clearance terms.

An ellipse ``E = {c + A z : ‖z‖ <= 1}`` (``A = R(angle)·diag(a, b)``) has the support function
``h_E(u) = c·u + ‖Aᵀu‖``. A robot ``R`` (a polytope, or a rounded core ``R_c ⊕ B(r)``) that
translates meets E at x iff x lies in ``C = E ⊕ (−R)``, and the signed distance of the point x
to the convex set C is, outside and inside alike,

    sd(x) = max over unit u of  φ(u) = u·(x − c) − ‖Aᵀu‖ − max_i (p_i·u) − r,

with ``p_i = −R·r_i`` the negated, rotated robot core points; the maximiser is the outward unit
normal (from the obstacle to the robot). :class:`EllipseTerms` solves that 1D problem exactly
(docs/scenes.md#ellipses): φ is smooth between the *kink* directions (the edge normals of
``conv(p_i)``, evaluated exactly), and on each smooth piece it is ``φ_i(θ) = y_i·u − ‖Aᵀu‖ − r``
with one active point; dense angle samples give the seeds, a bracketed Newton iteration on
``φ_i'`` refines them to rounding. Every candidate is scored with the full φ, so each is a
valid lower bound and the best one is the signed distance.

``vertices`` is a fine circumscribed outline (the unit ball's 64-gon mapped by A: it contains
the ellipse), for the consumers that need a polytope (reference points, drawing of C-space,
the arm): conservative there, exact everywhere the kernels are used.

The code lives in three modules, every public name re-exported here:
:mod:`~lyapunov_policy.scene.ellipse_hull` (the shape :class:`EllipseHull`),
:mod:`~lyapunov_policy.scene.ellipse_kernel` (:class:`EllipseTerms`, batched NumPy and its
compiled per-point twin) and :mod:`~lyapunov_policy.scene.ellipse_columns` (the exact
kernel columns of every curved shape, :class:`EllipseColumns`).
"""

from lyapunov_policy.scene.ellipse_columns import (
    EllipseColumns,
    ellipse_terms,
    exact_terms,
    is_curved,
)
from lyapunov_policy.scene.ellipse_hull import MAX_ASPECT, EllipseHull, check_semi_axes, is_ellipse
from lyapunov_policy.scene.ellipse_kernel import GRID, ITERATIONS, EllipseTerms

__all__ = [
    "GRID",
    "ITERATIONS",
    "MAX_ASPECT",
    "EllipseColumns",
    "EllipseHull",
    "EllipseTerms",
    "check_semi_axes",
    "ellipse_terms",
    "exact_terms",
    "is_curved",
    "is_ellipse",
]
