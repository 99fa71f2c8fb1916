"""``train(demos, method=...)``: one entry point for every learner.

The learners live with their models (:mod:`lyapunov_policy.lyapunov`,
:mod:`lyapunov_policy.seds`); this module holds the result type they share and the dispatcher.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .dataset import Demonstrations
from .errors import TrainingError
from .policy import Policy

METHODS = ("lyapunov", "seds")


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


def train(demos: Demonstrations, method: str = "lyapunov", **settings: Any) -> TrainResult:
    """Fit a policy of ``method`` (``lyapunov`` or ``seds``) to ``demos``.

    Keyword settings go to the learner (:func:`lyapunov_policy.lyapunov.fit_lyapunov`,
    :func:`lyapunov_policy.seds.fit_seds`); unknown keys raise.
    """
    if method == "lyapunov":
        from .lyapunov import fit_lyapunov

        return fit_lyapunov(demos, **settings)
    if method == "seds":
        from .seds import fit_seds

        return fit_seds(demos, **settings)
    raise TrainingError(f"unknown method {method!r} (choose from {', '.join(METHODS)})")
