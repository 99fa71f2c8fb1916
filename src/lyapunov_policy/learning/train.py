"""``train(demos, method=...)``: one entry point for every learner.

The learners live with their models (:mod:`lyapunov_policy.learning.lyapunov`,
:mod:`lyapunov_policy.learning.seds`); :mod:`lyapunov_policy.learning.result` holds the
result type they share, this module the dispatcher.
"""

from __future__ import annotations

from typing import Any, Literal, get_args

from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.errors import TrainingError
from lyapunov_policy.learning.result import TrainResult

Method = Literal["lyapunov", "seds"]
METHODS: tuple[str, ...] = get_args(Method)


def train(demos: Demonstrations, method: Method = "lyapunov", **settings: Any) -> TrainResult:
    """Fit a policy of ``method`` (``lyapunov`` or ``seds``) to ``demos``.

    Keyword settings go to the learner
    (:func:`lyapunov_policy.learning.lyapunov.fit.fit_lyapunov`,
    :func:`lyapunov_policy.learning.seds.fit.fit_seds`); an unknown or bad one raises
    :class:`~lyapunov_policy.errors.SettingsError`, an unknown ``method``
    :class:`TrainingError`.
    """
    if method == "lyapunov":
        from lyapunov_policy.learning.lyapunov.fit import fit_lyapunov

        return fit_lyapunov(demos, **settings)
    if method == "seds":
        from lyapunov_policy.learning.seds.fit import fit_seds

        return fit_seds(demos, **settings)
    raise TrainingError(f"unknown method {method!r} (choose from {', '.join(METHODS)})")
