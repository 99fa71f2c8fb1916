"""``TrainResult``: what every learner returns (a leaf module, so learners and the dispatcher
share it without importing each other)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from lyapunov_policy.policy import Policy


@dataclass
class TrainResult:
    """What a learner returns.

    ``status`` is ``"converged"`` (constraints hold on every training pair and the objective
    converged), ``"budget"`` (the budget ran out with the constraints satisfied) or
    ``"violated"`` (the budget ran out with constraints still violated: the function is not a
    valid Lyapunov function on the data and the caller must say so loudly).
    """

    policy: Policy
    status: str
    history: list[dict[str, float]] = field(default_factory=list)  # one row per epoch / round
    violations: dict[str, int] = field(default_factory=dict)  # constraint name -> count
    wall_time: float = 0.0  # s
    info: dict[str, Any] = field(default_factory=dict)
