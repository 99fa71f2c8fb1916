"""Demonstrations by trajectory optimization (the paper's Section III-A): the entry points.

:func:`plan_demonstration` optimizes one demonstration from a start to the scene's goal;
:func:`get_planner` keeps one :class:`~lyapunov_policy.demos.planner.Planner` per scene and
settings in this process. The pieces live in their own modules, and every name is re-exported
here:

* :mod:`~lyapunov_policy.demos.problem`: :class:`TrajOptSettings`, :class:`TrajOptResult`, the
  statuses (:data:`IPOPT_SUCCESS`, :data:`NO_PATH`) and :data:`FORMULATIONS`;
* :mod:`~lyapunov_policy.demos.guess`: the occupancy grid and Dijkstra search that give the
  initial guesses and the path lengths that choose ``dt``; :func:`resample`;
* :mod:`~lyapunov_policy.demos.planner`: the CasADi/IPOPT NLP (:class:`Planner`) and
  :func:`check_start`;
* :mod:`~lyapunov_policy.demos.verify`: :func:`verify_trajectory`, the independent coal check.

The formulation (squared-step objective, one separating hyperplane per segment and obstacle
for whole-path clearance, with its proof): :see docs/trajopt.md.
"""

from __future__ import annotations

import weakref
from typing import Any

from numpy.typing import ArrayLike

from lyapunov_policy.demos.guess import GridGraph, resample
from lyapunov_policy.demos.planner import Planner, check_start
from lyapunov_policy.demos.problem import (
    FORMULATIONS,
    IPOPT_SUCCESS,
    NO_PATH,
    FloatArray,
    Formulation,
    TrajOptResult,
    TrajOptSettings,
    trajopt_settings,
)
from lyapunov_policy.demos.verify import VERIFY_TOL, Verification, verify_trajectory
from lyapunov_policy.errors import StartError, TrajOptError
from lyapunov_policy.scene.scene import Scene

_PLANNERS: weakref.WeakKeyDictionary[Scene, dict[TrajOptSettings, Planner]] = (
    weakref.WeakKeyDictionary()
)


def get_planner(scene: Scene, settings: TrajOptSettings | None = None) -> Planner:
    """The :class:`Planner` for ``(scene, settings)``, built on first use in this process."""
    s = settings if settings is not None else trajopt_settings()
    per_scene = _PLANNERS.setdefault(scene, {})
    if s not in per_scene:
        per_scene[s] = Planner(scene, s)
    return per_scene[s]


def plan_demonstration(
    scene: Scene,
    start: ArrayLike,
    settings: TrajOptSettings | None = None,
    dt: float | None = None,
    **overrides: Any,
) -> TrajOptResult:
    """Optimize one demonstration from ``start`` (d,) to the scene's goal.

    ``settings`` (or keyword ``overrides`` of :class:`TrajOptSettings`) choose the formulation;
    ``dt`` (s) defaults to the step that lets the longest grid path of the scene's valid starts
    meet the velocity limits (so single plans match :func:`~lyapunov_policy.demos.collect.collect`).
    Raises :class:`StartError` for a start outside the limits or inside d_safe of an obstacle,
    :class:`TrajOptError` for a bad ``dt``, :class:`~lyapunov_policy.errors.SettingsError` for a
    bad setting; an infeasible problem returns a failed result with IPOPT's status.
    """
    s = trajopt_settings(settings, **overrides)
    return get_planner(scene, s).plan(start, dt)


__all__ = [
    "FORMULATIONS",
    "IPOPT_SUCCESS",
    "NO_PATH",
    "VERIFY_TOL",
    "FloatArray",
    "Formulation",
    "GridGraph",
    "Planner",
    "StartError",
    "TrajOptError",
    "TrajOptResult",
    "TrajOptSettings",
    "Verification",
    "check_start",
    "get_planner",
    "plan_demonstration",
    "resample",
    "trajopt_settings",
    "verify_trajectory",
]
