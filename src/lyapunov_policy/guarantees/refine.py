"""Counterexample-guided refinement: demonstrations as the teacher (issue 10, item 2).

:func:`refine` runs the learner/falsifier loop of Neural Lyapunov Control (Chang et al. 2019)
with trajectory optimization in the role of the teacher:

1. :func:`~lyapunov_policy.guarantees.falsify.falsify` the current policy;
2. cluster the counterexample locations (grid snapping at ``cluster_step``, one representative
   per occupied cell — the member nearest the cell's mean — then at most ``max_starts`` of them,
   spread by farthest-point sampling from the worst); skip those that are not valid starts
   (outside the limits or inside d_safe of an obstacle);
3. plan a demonstration from each (:func:`~lyapunov_policy.demos.trajopt.plan_demonstration`, at the
   dataset's dt so the new trajectories share its time step) and keep the verified ones;
4. retrain from the current weights (:func:`~lyapunov_policy.learning.lyapunov.fit_lyapunov` with
   ``resume_from`` and ``epochs`` epochs) on the old plus the new demonstrations;

until the falsifier finds nothing (``"clean"``), no new demonstration could be added
(``"no_new_demonstrations"``) or a budget (``rounds``, ``time_budget``) is spent (``"budget"``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.demos.trajopt import StartError, TrajOptSettings, plan_demonstration
from lyapunov_policy.errors import RefineError
from lyapunov_policy.guarantees.falsify import (
    KINDS,
    Falsification,
    FalsifySettings,
    falsify,
    falsify_settings,
)
from lyapunov_policy.learning.lyapunov import LyapunovPolicy, fit_lyapunov
from lyapunov_policy.scene.scene import Scene
from lyapunov_policy.settings import build_settings, settings_dict

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RefineSettings:
    """Settings of :func:`refine` (keyword overrides, unknown keys raise)."""

    rounds: int = 5  # maximum falsify → plan → retrain rounds
    time_budget: float | None = None  # s of wall time (between steps, and caps each retraining)
    max_starts: int = 20  # new trajectory optimizations per round (after clustering)
    cluster_step: float | None = None  # m, grid of the clustering; None: the demo grid step / 2
    epochs: int = 300  # retraining epochs per round (from the current weights)
    kinds: tuple[str, ...] = KINDS  # counterexample kinds that seed new demonstrations
    seed: int = 0  # training seed of every round


def refine_settings(base: RefineSettings | None = None, **overrides: Any) -> RefineSettings:
    """Build and check :class:`RefineSettings`."""
    s = build_settings(RefineSettings, base, **overrides)
    object.__setattr__(s, "kinds", tuple(str(k) for k in s.kinds))
    unknown = sorted(set(s.kinds) - set(KINDS))
    checks = [
        (s.rounds >= 0, f"rounds must be >= 0, got {s.rounds}"),
        (s.time_budget is None or s.time_budget > 0, "time_budget must be > 0 s or None"),
        (s.max_starts >= 1, f"max_starts must be >= 1, got {s.max_starts}"),
        (s.cluster_step is None or s.cluster_step > 0, "cluster_step must be > 0 m or None"),
        (s.epochs >= 1, f"epochs must be >= 1, got {s.epochs}"),
        (not unknown and len(s.kinds) > 0, f"kinds must be some of {KINDS}, got {s.kinds}"),
    ]
    for ok, msg in checks:
        if not ok:
            raise RefineError(f"RefineSettings: {msg}")
    return s


@dataclass(eq=False)
class RefineResult:
    """What :func:`refine` returns: the last policy and dataset and one row per round.

    Each row of ``rounds``: ``round``, ``counterexamples`` (per kind), ``total``, ``starts``
    (clustered starts tried), ``planned`` (verified demonstrations added), ``failed``,
    ``train_status``, ``time`` (s since the start). ``final`` is the falsification of the
    returned policy.
    """

    policy: LyapunovPolicy
    demos: Demonstrations
    status: str  # "clean", "no_new_demonstrations" or "budget"
    rounds: list[dict[str, Any]]
    final: Falsification
    wall_time: float  # s
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def demonstrations_added(self) -> int:
        return int(sum(r["planned"] for r in self.rounds))

    def summary(self) -> dict[str, Any]:
        return {
            "status": self.status,
            "rounds": self.rounds,
            "final_counterexamples": self.final.counts(),
            "demonstrations_added": self.demonstrations_added,
            "demonstrations": self.demos.n_trajectories,
            "wall_time": self.wall_time,
            "settings": self.settings,
        }


def cluster_starts(
    points: FloatArray, priority: FloatArray, step: float, limit: int
) -> NDArray[np.intp]:
    """Indices of at most ``limit`` representatives of ``points`` (N, d).

    Points are snapped to a grid of side ``step`` (m); per occupied cell the member nearest
    the cell's mean represents it. If more than ``limit`` cells remain, farthest-point
    sampling picks them, starting from the representative of highest ``priority`` (N,).
    Deterministic.
    """
    if len(points) == 0:
        return np.zeros(0, dtype=np.intp)
    keys = np.floor(points / step).astype(np.int64)
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    reps = []
    for c in range(int(inverse.max()) + 1):
        members = np.flatnonzero(inverse == c)
        mean = points[members].mean(axis=0)
        reps.append(members[np.argmin(np.linalg.norm(points[members] - mean, axis=1))])
    rep = np.array(reps, dtype=np.intp)
    if len(rep) <= limit:
        return np.sort(rep)
    chosen = [int(np.argmax(priority[rep]))]
    dist = np.linalg.norm(points[rep] - points[rep[chosen[0]]], axis=1)
    while len(chosen) < limit:
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(points[rep] - points[rep[nxt]], axis=1))
    return np.sort(rep[chosen])


def refine(
    policy: LyapunovPolicy,
    scene: Scene,
    demos: Demonstrations,
    settings: RefineSettings | None = None,
    falsify_with: FalsifySettings | dict[str, Any] | None = None,
    trajopt: TrajOptSettings | None = None,
    progress: bool = False,
    **overrides: Any,
) -> RefineResult:
    """Refine ``policy`` on ``scene`` by counterexample-guided demonstrations (module docstring).

    ``demos`` are the demonstrations ``policy`` was trained on (the new ones are appended;
    their goal must be the policy's). ``falsify_with``: :class:`FalsifySettings` (or a dict of
    overrides) for every falsification; ``trajopt``: settings of the new trajectory
    optimizations. ``settings``/``overrides``: :class:`RefineSettings`.
    """
    t0 = time.perf_counter()
    if not isinstance(policy, LyapunovPolicy):
        raise RefineError(f"refine retrains a Lyapunov network policy, got {policy.kind!r}")
    if policy.dimension != scene.dimension or demos.dimension != scene.dimension:
        raise RefineError(
            f"dimensions differ: policy {policy.dimension}D, demonstrations "
            f"{demos.dimension}D, scene {scene.name!r} {scene.dimension}D"
        )
    if not np.allclose(demos.goal, scene.goal, rtol=0, atol=1e-9 * scene.scale):
        raise RefineError(
            f"the demonstrations' goal {demos.goal.tolist()} is not the goal of scene "
            f"{scene.name!r} {scene.goal.tolist()}"
        )
    s = refine_settings(settings, **overrides)
    fs = (
        falsify_settings(**falsify_with)
        if isinstance(falsify_with, dict)
        else falsify_settings(falsify_with)
    )
    step = s.cluster_step or scene.demonstrations.grid_step / 2
    trajectories: list[tuple[ArrayLike, ArrayLike]] = [
        (p.copy(), v.copy()) for p, v in demos.trajectories()
    ]
    metadata = dict(demos.metadata)
    rows: list[dict[str, Any]] = []
    current = policy
    status = "budget"

    def out_of_time() -> bool:
        return s.time_budget is not None and time.perf_counter() - t0 >= s.time_budget

    found = falsify(current, scene, fs)
    for k in range(s.rounds):
        if not found.found:
            status = "clean"
            break
        if out_of_time():
            break
        mask = np.isin(found.kinds, s.kinds)
        pts = found.points[mask]
        free = scene.is_free(pts) if len(pts) else np.zeros(0, dtype=bool)
        pts = pts[free]
        priority = -np.linalg.norm(pts - scene.goal, axis=1)  # start from the nearest
        pick = cluster_starts(pts, priority, step, s.max_starts)
        planned = failed = 0
        for x0 in pts[pick]:
            try:
                res = plan_demonstration(scene, x0, trajopt, dt=demos.dt)
            except StartError:
                failed += 1
                continue
            if res.success:
                trajectories.append((res.positions, res.velocities))
                planned += 1
            else:
                failed += 1
            if out_of_time():
                break
        row: dict[str, Any] = {
            "round": k + 1,
            "counterexamples": found.counts(),
            "total": len(found),
            "starts": len(pick),
            "planned": planned,
            "failed": failed,
        }
        if planned == 0:
            row.update(train_status="skipped", time=time.perf_counter() - t0)
            rows.append(row)
            status = "no_new_demonstrations"
            break
        metadata["refinement_demonstrations"] = len(trajectories) - demos.n_trajectories
        demos = Demonstrations.from_trajectories(
            trajectories, demos.goal, demos.dt, demos.scene, metadata
        )
        budget: dict[str, Any] = {}
        if s.time_budget is not None:
            # A round's retraining may not run past the refinement's own budget (the
            # resumed model's settings could carry a longer one, or none).
            budget["time_budget"] = max(s.time_budget - (time.perf_counter() - t0), 1.0)
        trained = fit_lyapunov(
            demos,
            resume_from=current,
            epochs=s.epochs,
            seed=s.seed,
            progress=progress,
            **budget,
        )
        assert isinstance(trained.policy, LyapunovPolicy)
        current = trained.policy
        found = falsify(current, scene, fs)
        row.update(
            train_status=trained.status,
            after=found.counts(),
            time=time.perf_counter() - t0,
        )
        rows.append(row)
    else:
        status = "clean" if not found.found else "budget"
    if status == "budget" and not found.found:
        status = "clean"
    return RefineResult(
        policy=current,
        demos=demos,
        status=status,
        rounds=rows,
        final=found,
        wall_time=time.perf_counter() - t0,
        settings=settings_dict(s) | {"falsify": settings_dict(fs), "cluster_step": step},
    )


__all__ = ["RefineError", "RefineResult", "RefineSettings", "cluster_starts", "refine"]
