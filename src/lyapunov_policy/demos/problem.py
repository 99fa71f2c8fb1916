"""What one trajectory optimization takes and gives: its settings, its result, its statuses.

A leaf of the planner's modules (the planner, the entry points in
:mod:`lyapunov_policy.demos.trajopt` and the collection all import it), so that they import
each other without a cycle.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal, get_args

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.demos.verify import Verification
from lyapunov_policy.settings import Settings, build_settings

FloatArray = NDArray[np.float64]

Formulation = Literal["segment", "via_points"]
FORMULATIONS: tuple[str, ...] = get_args(Formulation)
MuStrategy = Literal["adaptive", "monotone"]  # IPOPT's mu_strategy
MuOracle = Literal["probing", "quality-function", "loqo"]  # IPOPT's mu_oracle
#: IPOPT return statuses that count as a solution (still subject to verification).
IPOPT_SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
#: Status of a start that the occupancy-grid search cannot connect to the goal (IPOPT not run).
NO_PATH = "No_Path_On_Grid"


@dataclass(frozen=True)
class TrajOptSettings(Settings):
    """Trajectory optimization settings (``plan_demonstration(..., settings=...)``)."""

    via_points: int | None = None  # N (N+1 positions); None: scene.demonstrations.via_points
    formulation: Formulation = "segment"  # whole-path clearance; "via_points": at via points
    duration: float | None = None  # T = N·dt in s; None: scene's, else from the longest path
    duration_margin: float = 1.25  # T = margin · (longest grid path) / (N · min v_max)
    clearance_margin: float = 1e-5  # optimizer keeps d_safe + this, m (absorbs IPOPT's tol)
    max_iter: int = 300  # IPOPT iteration limit
    tol: float = 1e-6  # IPOPT convergence tolerance
    constr_viol_tol: float = 1e-7  # IPOPT absolute constraint violation tolerance
    graph_step: float | None = None  # occupancy grid cell, m; None: scale/150 (2D), scale/40 (3D)
    verify_samples: int = 8  # coal sub-samples per segment (between its end points)
    mu_strategy: MuStrategy = "adaptive"  # IPOPT barrier update ("adaptive": ~half the iterations)
    mu_oracle: MuOracle = "probing"  # adaptive mu oracle ("probing": ~15 % faster than the default)

    def validate(self) -> None:
        self.require(
            self.via_points is None or self.via_points >= 2,
            f"via_points must be >= 2, got {self.via_points}",
        )
        self.positive("duration_margin", "max_iter", "tol", "constr_viol_tol", "verify_samples")
        self.positive("duration", "graph_step", allow_none=True)
        self.positive("clearance_margin", allow_zero=True)


def trajopt_settings(base: TrajOptSettings | None = None, **overrides: Any) -> TrajOptSettings:
    """:class:`TrajOptSettings` with keyword overrides (``None`` keeps the value; unknown keys
    and bad values raise :class:`~lyapunov_policy.errors.SettingsError`)."""
    return build_settings(TrajOptSettings, base, **overrides)


@dataclass(frozen=True, eq=False)
class TrajOptResult:
    """One trajectory optimization. ``success`` = IPOPT succeeded *and* verification passed."""

    start: FloatArray  # (d,) m
    positions: FloatArray  # (N+1, d) m, x[0] = start, x[N] = goal
    velocities: FloatArray  # (N+1, d) m/s, v[n] = (x[n+1] − x[n])/dt, last row 0 (at the goal)
    dt: float  # s
    status: str  # IPOPT's return status (or NO_PATH when the grid search found no path)
    solver_success: bool  # IPOPT's own verdict
    iterations: int  # IPOPT iterations
    solve_time: float  # s, wall time of IPOPT
    total_time: float  # s, wall time of the whole plan: initial guess + IPOPT + verification
    verification: Verification
    formulation: str = "segment"
    cpu_time: float = 0.0  # s, CPU time of this process for the whole plan
    info: dict[str, Any] = field(default_factory=dict)  # objective, path_length (m)

    @property
    def success(self) -> bool:
        return self.solver_success and self.verification.ok

    @property
    def reason(self) -> str:
        """Why the result is a failure ("" on success)."""
        if not self.solver_success:
            return f"solver: {self.status}"
        return "" if self.verification.ok else f"verification: {self.verification.message}"


__all__ = [
    "FORMULATIONS",
    "IPOPT_SUCCESS",
    "NO_PATH",
    "Formulation",
    "TrajOptResult",
    "TrajOptSettings",
    "trajopt_settings",
]
