"""``train(demos, method=...)``: one entry point for every learner.

The learners live with their models (:mod:`lyapunov_policy.learning.lyapunov`,
:mod:`lyapunov_policy.learning.seds`); this module holds the result type they share and the
dispatcher.
"""

from __future__ import annotations

from typing import Any

from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.errors import TrainingError
from lyapunov_policy.learning.result import TrainResult

METHODS = ("lyapunov", "seds")


def train(demos: Demonstrations, method: str = "lyapunov", **settings: Any) -> TrainResult:
    """Fit a policy of ``method`` (``lyapunov`` or ``seds``) to ``demos``.

    Keyword settings go to the learner (:func:`lyapunov_policy.learning.lyapunov.fit_lyapunov`,
    :func:`lyapunov_policy.learning.seds.fit_seds`); unknown keys raise.
    """
    if method == "lyapunov":
        from lyapunov_policy.learning.lyapunov import fit_lyapunov

        return fit_lyapunov(demos, **settings)
    if method == "seds":
        from lyapunov_policy.learning.seds import fit_seds

        return fit_seds(demos, **settings)
    raise TrainingError(f"unknown method {method!r} (choose from {', '.join(METHODS)})")
