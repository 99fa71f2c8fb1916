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

until the falsifier finds no counterexample of the ``kinds`` that seed demonstrations
(``"clean"``), no new demonstration could be added (``"no_new_demonstrations"``) or a budget
(``rounds``, ``time_budget``) is spent (``"budget"``).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.avoidance.modulation import ModulatedPolicy
from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.demos.trajopt import StartError, TrajOptSettings, plan_demonstration
from lyapunov_policy.errors import RefineError
from lyapunov_policy.guarantees.falsify import (
    KINDS,
    CounterexampleKind,
    Falsification,
    FalsifySettings,
    falsify,
    falsify_settings,
)
from lyapunov_policy.learning.lyapunov import LyapunovPolicy, fit_lyapunov
from lyapunov_policy.numerics import unit_rows
from lyapunov_policy.scene.scene import Scene
from lyapunov_policy.settings import Settings, build_settings, settings_dict

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RefineSettings(Settings):
    """Settings of :func:`refine` (keyword overrides, unknown keys raise)."""

    rounds: int = 5  # maximum falsify → plan → retrain rounds
    time_budget: float | None = None  # s of wall time (between steps, and caps each retraining)
    max_starts: int = 20  # new trajectory optimizations per round (after clustering)
    cluster_step: float | None = None  # m, grid of the clustering; None: the demo grid step / 2
    epochs: int = 300  # retraining epochs per round (from the current weights)
    kinds: tuple[CounterexampleKind, ...] = KINDS  # kinds that seed new demonstrations
    # also plan from where the stuck runs ended (the trap itself, backed off against the
    # nominal flow until it is a valid start), not only from their starts
    from_ends: bool = False
    # return the policy (and dataset) of the round with the fewest counterexamples of kinds
    # (the input policy when no round improved on it; ties: the later round), not the last
    keep_best: bool = False
    seed: int = 0  # training seed of every round

    def validate(self) -> None:
        self.require(self.rounds >= 0, f"rounds must be >= 0, got {self.rounds}")
        self.positive("time_budget", "cluster_step", allow_none=True)
        self.require(self.max_starts >= 1, f"max_starts must be >= 1, got {self.max_starts}")
        self.require(self.epochs >= 1, f"epochs must be >= 1, got {self.epochs}")
        self.require(len(self.kinds) > 0, f"kinds must be some of {KINDS}, got {self.kinds}")


def refine_settings(base: RefineSettings | None = None, **overrides: Any) -> RefineSettings:
    """Build and check :class:`RefineSettings` (a bad value raises ``SettingsError``).

    ``kinds`` may hold any ``str`` (NumPy strings too)."""
    if overrides.get("kinds") is not None:
        overrides["kinds"] = tuple(str(k) for k in overrides["kinds"])
    return build_settings(RefineSettings, base, **overrides)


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
    kept_round: int | None = None  # the round whose policy is returned (0: the input policy)

    @property
    def demonstrations_added(self) -> int:
        """Demonstrations added to the returned dataset."""
        return int(sum(r["planned"] for r in self.rounds[: self.kept_round]))

    def summary(self) -> dict[str, Any]:
        return {
            "status": self.status,
            "rounds": self.rounds,
            "final_counterexamples": self.final.counts(),
            "demonstrations_added": self.demonstrations_added,
            "demonstrations": self.demos.n_trajectories,
            "kept_round": self.kept_round,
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
    modulation: Mapping[str, Any] | None = None,
    first: Falsification | None = None,
    **overrides: Any,
) -> RefineResult:
    """Refine ``policy`` on ``scene`` by counterexample-guided demonstrations (module docstring).

    ``demos`` are the demonstrations ``policy`` was trained on (the new ones are appended;
    their goal must be the policy's). ``falsify_with``: :class:`FalsifySettings` (or a dict of
    overrides) for every falsification; ``modulation``: the
    :class:`~lyapunov_policy.avoidance.settings.ModulationSettings` overrides of the
    falsifier's rollouts (None: the falsifier's default ``ModulatedPolicy(policy, scene)``);
    ``first``: the falsification of ``policy`` with those settings when the caller already
    has it (it replaces the first search); ``trajopt``: settings of the new trajectory
    optimizations. ``settings``/``overrides``: :class:`RefineSettings`. Raises
    :class:`RefineError` for a policy, scene and demonstrations that do not fit together, and
    :class:`~lyapunov_policy.errors.SettingsError` for a bad setting.
    """
    t0 = time.perf_counter()
    _check_inputs(policy, scene, demos)
    s = refine_settings(settings, **overrides)
    fs = (
        falsify_settings(**falsify_with)
        if isinstance(falsify_with, dict)
        else falsify_settings(falsify_with)
    )
    loop = _Loop(scene, demos, s, trajopt, progress, t0)

    def search(p: LyapunovPolicy) -> Falsification:
        target = p if modulation is None else ModulatedPolicy(p, scene, **dict(modulation))
        return falsify(target, scene, fs)

    current = policy
    found = search(current) if first is None else first
    best = (len(found.of_kind(*s.kinds)), 0, current, loop.demos, found)  # (count, round, …)
    stalled = False  # a round could not plan any new demonstration
    for k in range(s.rounds):
        if not len(found.of_kind(*s.kinds)) or loop.out_of_time():
            break
        row = _plan_round(loop, found, k + 1, current)
        if row["planned"] == 0:
            row.update(train_status="skipped", time=loop.elapsed())
            loop.rows.append(row)
            stalled = True
            break
        current, train_status = _retrain(loop, current)
        found = search(current)
        row.update(train_status=train_status, after=found.counts(), time=loop.elapsed())
        loop.rows.append(row)
        if len(found.of_kind(*s.kinds)) <= best[0]:
            best = (len(found.of_kind(*s.kinds)), k + 1, current, loop.demos, found)
    kept = len(loop.rows) if not s.keep_best else best[1]
    if s.keep_best:
        _, _, current, kept_demos, found = best
    else:
        kept_demos = loop.demos
    left = len(found.of_kind(*s.kinds))
    status = "no_new_demonstrations" if stalled else "budget" if left else "clean"
    return RefineResult(
        policy=current,
        demos=kept_demos,
        status=status,
        rounds=loop.rows,
        final=found,
        wall_time=loop.elapsed(),
        settings=settings_dict(s) | {"falsify": settings_dict(fs), "cluster_step": loop.step},
        kept_round=kept,
    )


def _check_inputs(policy: LyapunovPolicy, scene: Scene, demos: Demonstrations) -> None:
    """Raise :class:`RefineError` unless policy, scene and demonstrations fit together."""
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


class _Loop:
    """The state of one refinement: the growing demonstrations, the report rows, the clock."""

    def __init__(
        self,
        scene: Scene,
        demos: Demonstrations,
        s: RefineSettings,
        trajopt: TrajOptSettings | None,
        progress: bool,
        t0: float,
    ) -> None:
        self.scene, self.s, self.trajopt, self.progress, self.t0 = scene, s, trajopt, progress, t0
        self.demos = demos  # the training demonstrations so far
        self.step = s.cluster_step or scene.demonstrations.grid_step / 2  # m, clustering grid
        self.trajectories: list[tuple[ArrayLike, ArrayLike]] = [
            (p.copy(), v.copy()) for p, v in demos.trajectories()
        ]
        self.metadata = dict(demos.metadata)
        self.rows: list[dict[str, Any]] = []

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def out_of_time(self) -> bool:
        return self.s.time_budget is not None and self.elapsed() >= self.s.time_budget


def backed_off_ends(scene: Scene, policy: LyapunovPolicy, ends: FloatArray) -> FloatArray:
    """Valid starts (n ≤ N, d) near the ends (N, d) of stuck runs: each end moved against the
    nominal flow −∇V/‖∇V‖ (which pushes a stuck run into the obstacle it rests on) in steps of
    d_safe/2, up to 20 steps, to the first point that is free (``scene.is_free``); ends with
    no such point are dropped."""
    if len(ends) == 0:
        return np.zeros((0, scene.dimension))
    away = -unit_rows(np.asarray(policy.batch_velocity(ends), dtype=np.float64))  # (N, d)
    k = np.arange(1, 21, dtype=np.float64)[None, :, None] * (0.5 * scene.safety_distance)
    cand = ends[:, None, :] + k * away[:, None, :]  # (N, 20, d)
    free = scene.is_free(cand.reshape(-1, scene.dimension)).reshape(len(ends), -1)
    keep = free.any(axis=1)
    first = np.argmax(free, axis=1)
    return cand[np.flatnonzero(keep), first[keep]]


def _plan_round(
    loop: _Loop, found: Falsification, number: int, policy: LyapunovPolicy
) -> dict[str, Any]:
    """Plan demonstrations from the clustered free counterexamples of the chosen kinds (and
    the backed-off ends of the stuck runs, with ``from_ends``) and append the verified ones
    (and, when any, rebuild ``loop.demos``); the round's report row."""
    scene, s, demos = loop.scene, loop.s, loop.demos
    pts = found.points[np.isin(found.kinds, s.kinds)]
    if s.from_ends and "stuck" in s.kinds:
        ends = backed_off_ends(scene, policy, found.final[found.kinds == "stuck"])
        pts = np.concatenate([pts, ends])
    free = scene.is_free(pts) if len(pts) else np.zeros(0, dtype=bool)
    pts = pts[free]
    priority = -np.linalg.norm(pts - scene.goal, axis=1)  # start from the nearest
    pick = cluster_starts(pts, priority, loop.step, s.max_starts)
    planned = failed = 0
    for x0 in pts[pick]:
        try:
            res = plan_demonstration(scene, x0, loop.trajopt, dt=demos.dt)
        except StartError:
            failed += 1
            continue
        if res.success:
            loop.trajectories.append((res.positions, res.velocities))
            planned += 1
        else:
            failed += 1
        if loop.out_of_time():
            break
    if planned:
        added = len(loop.trajectories) - demos.n_trajectories
        loop.metadata["refinement_demonstrations"] = added
        loop.demos = Demonstrations.from_trajectories(
            loop.trajectories, demos.goal, demos.dt, demos.scene, loop.metadata
        )
    return {
        "round": number,
        "counterexamples": found.counts(),
        "total": len(found),
        "starts": len(pick),
        "planned": planned,
        "failed": failed,
    }


def _retrain(loop: _Loop, current: LyapunovPolicy) -> tuple[LyapunovPolicy, str]:
    """Retrain from ``current`` on ``loop.demos`` for ``epochs`` epochs: the new policy and
    the training status."""
    s = loop.s
    budget: dict[str, Any] = {}
    if s.time_budget is not None:
        # A round's retraining may not run past the refinement's own budget (the resumed
        # model's settings could carry a longer one, or none).
        budget["time_budget"] = max(s.time_budget - loop.elapsed(), 1.0)
    trained = fit_lyapunov(
        loop.demos,
        resume_from=current,
        epochs=s.epochs,
        seed=s.seed,
        progress=loop.progress,
        **budget,
    )
    assert isinstance(trained.policy, LyapunovPolicy)
    return trained.policy, trained.status


__all__ = ["RefineError", "RefineResult", "RefineSettings", "cluster_starts", "refine"]
