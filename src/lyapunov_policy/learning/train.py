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
from lyapunov_policy.policy import scene_record

Method = Literal["lyapunov", "seds"]
METHODS: tuple[str, ...] = get_args(Method)


def train(demos: Demonstrations, method: Method = "lyapunov", **settings: Any) -> TrainResult:
    """Fit a policy of ``method`` (``lyapunov`` or ``seds``) to ``demos``.

    Keyword settings go to the learner
    (:func:`lyapunov_policy.learning.lyapunov.fit.fit_lyapunov`,
    :func:`lyapunov_policy.learning.seds.fit.fit_seds`); an unknown or bad one raises
    :class:`~lyapunov_policy.errors.SettingsError`, an unknown ``method``
    :class:`TrainingError`. When ``demos`` carry a scene, the policy remembers it
    (``policy.trained_on``, saved in the model file; see
    :func:`~lyapunov_policy.policy.check_scene`).
    """
    if method == "lyapunov":
        from lyapunov_policy.learning.lyapunov.fit import fit_lyapunov

        result = fit_lyapunov(demos, **settings)
    elif method == "seds":
        from lyapunov_policy.learning.seds.fit import fit_seds

        result = fit_seds(demos, **settings)
    else:
        raise TrainingError(f"unknown method {method!r} (choose from {', '.join(METHODS)})")
    if demos.scene.strip():
        from lyapunov_policy.scene.scene import parse_scene

        scene = parse_scene(demos.scene, where="<demonstrations scene>")
        result.policy.trained_on = scene_record(scene)
    return result
