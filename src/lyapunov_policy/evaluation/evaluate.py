"""``evaluate(policy, scene, demos)``: the paper's evaluation criteria, computed one way.

For one policy on one scene (with or without obstacle avoidance) it measures

* **convergence** — the fraction of rollouts that end within the scene's tolerance of the goal,
  from (a) every validation-demonstration start and (b) a dense grid of valid starts, and how
  many got stuck (not at the goal at the end of the rollout);
* **collisions** — the fraction of rollouts whose minimum signed distance to any obstacle went
  below 0 (and below d_safe), with the worst value;
* **Lyapunov conditions** — the fraction of (a) validation demonstration pairs and (b) dense-grid
  points (and one rollout step from each) where V > 0 and V(x[n+1]) ≤ (1 − ε) V(x[n]) hold, with
  where they fail. These are properties of V and of the *nominal* policy, so they are the same
  with and without avoidance (the modulation changes the velocity, not V);
* **prediction error** — the unit-vector MSE ‖π(x)/‖π(x)‖ − v/‖v‖‖² at the validation
  demonstration points (the whole distribution is kept, for the box plot).

Every command (``evaluate``, ``reproduce``) goes through :func:`evaluate`.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.avoidance.modulation import ModulatedPolicy
from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.errors import DatasetError
from lyapunov_policy.evaluation import metrics
from lyapunov_policy.evaluation.rollout import Rollouts, rollout
from lyapunov_policy.policy import Policy, check_scene
from lyapunov_policy.scene.scene import Scene
from lyapunov_policy.settings import Settings, build_settings

FloatArray = NDArray[np.float64]

#: How many failure locations are listed per check (the counts are always complete).
MAX_LISTED = 20


@dataclass(frozen=True)
class EvaluateSettings(Settings):
    """Settings of :func:`evaluate` (keyword overrides; bad or unknown keys raise
    :class:`~lyapunov_policy.errors.SettingsError`)."""

    epsilon: float | None = None  # ε of the decrease check; None: the policy's training ε, else 0
    dense_step: float | None = None  # m, dense start grid; None: the scene's dense grid
    max_grid_starts: int | None = None  # subsample the dense grid to at most this many (seeded)
    dt: float | None = None  # s, rollout step; None: scene.evaluation.dt
    steps: int | None = None  # rollout steps; None: scene.evaluation.steps
    tolerance: float | None = None  # m, goal tolerance; None: scene.evaluation.tolerance
    seed: int = 0  # for the dense-grid subsample

    def validate(self) -> None:
        # 0 stays accepted for the grid and rollout fields: it means "the default" (``s.dt or ...``)
        names = ("epsilon", "dense_step", "dt", "steps", "tolerance")
        self.positive(*names, allow_none=True, allow_zero=True)
        self.positive("max_grid_starts", allow_none=True)


@dataclass
class Evaluation:
    """What :func:`evaluate` measured. ``as_dict()`` is what goes into ``metrics.json``."""

    method: str
    avoid: bool
    convergence: dict[str, Any]
    collisions: dict[str, Any]
    lyapunov: dict[str, Any]
    prediction: dict[str, Any]
    wall_time: float  # s
    unit_mse: FloatArray = field(repr=False)  # (P,) per validation point
    rollouts: dict[str, Rollouts] = field(repr=False, default_factory=dict)

    def failures(self) -> dict[str, int]:
        """Counts over every rollout (validation starts and grid): runs, runs that did not
        reach the goal, runs that collided (signed distance < 0). The ``evaluate`` command
        exits 1 when either count is non-zero."""
        conv, coll = self.convergence.values(), self.collisions.values()
        return {
            "runs": sum(int(c["runs"]) for c in conv),
            "not_reached": sum(int(c["runs"]) - int(c["reached"]) for c in conv),
            "collided": sum(int(c["count_below_0"]) for c in coll),
        }

    def as_dict(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "avoid": self.avoid,
            "convergence": self.convergence,
            "collisions": self.collisions,
            "lyapunov": self.lyapunov,
            "prediction": self.prediction,
            "wall_time_s": self.wall_time,
        }


def policy_epsilon(policy: Policy) -> float:
    """The decrease rate ε the policy was trained for (0 when it has none)."""
    settings = getattr(policy.nominal, "settings", None)
    eps = getattr(settings, "epsilon", None)
    return float(eps) if eps is not None else 0.0


def _locations(x: FloatArray, mask: NDArray[np.bool_]) -> list[list[float]]:
    return [[round(float(v), 6) for v in row] for row in x[mask][:MAX_LISTED]]


def _rollout_summary(ro: Rollouts, scene: Scene) -> tuple[dict[str, Any], dict[str, Any]]:
    n = len(ro)
    closest = ro.closest
    stuck = ro.stuck
    conv = {
        "runs": n,
        "reached": int(ro.reached.sum()),
        "fraction": float(ro.reached.mean()) if n else float("nan"),
        "stuck": int(stuck.sum()),
        "stuck_starts": _locations(ro.starts, stuck),
        "position_limit_violations": int(ro.position_violation.sum()),
        "velocity_limit_violations": int(ro.velocity_violation.sum()),
        "median_time_s": float(np.nanmedian(ro.reached_time)) if ro.reached.any() else None,
    }
    below0 = closest < 0.0
    below_safe = closest < scene.safety_distance
    finite = np.isfinite(closest)
    coll = {
        "runs": n,
        "fraction_below_0": float(below0.mean()) if n else float("nan"),
        "count_below_0": int(below0.sum()),
        "fraction_below_d_safe": float(below_safe.mean()) if n else float("nan"),
        "worst_distance": float(closest[finite].min()) if finite.any() else None,
        "collided_starts": _locations(ro.starts, below0),
    }
    return conv, coll


def lyapunov_conditions(
    policy: Policy,
    scene: Scene,
    demos: Demonstrations,
    grid: FloatArray,
    epsilon: float,
    dt: float,
    tolerance: float,
) -> dict[str, Any]:
    """V > 0 and V(x') ≤ (1 − ε) V(x) on demonstration pairs and on grid points (x' one rollout
    step of the nominal policy from x). Points within ``tolerance`` of the goal are skipped for
    the positivity check there (V(x_g) = 0 by construction)."""
    nominal = policy.nominal
    goal = nominal.goal
    x0, x1, _ = demos.pairs()
    v0, v1 = nominal.value(x0), nominal.value(x1)
    away = np.linalg.norm(x0 - goal, axis=1) > 1e-12
    pos_ok = (v0 > 0) | ~away
    dec_ok = v1 <= (1.0 - epsilon) * v0
    demo_part = {
        "pairs": len(x0),
        "positive_fraction": float(pos_ok.mean()),
        "decrease_fraction": float(dec_ok.mean()),
        "both_fraction": float((pos_ok & dec_ok).mean()),
        "positive_failures": _locations(x0, ~pos_ok),
        "decrease_failures": _locations(x0, ~dec_ok),
    }
    far = np.linalg.norm(grid - goal, axis=1) > tolerance
    g = grid[far]
    vg = nominal.value(g)
    step = g + dt * nominal(g)
    vs = nominal.value(step)
    g_pos = vg > 0
    g_dec = vs <= (1.0 - epsilon) * vg
    grad_part = {
        "points": len(g),
        "positive_fraction": float(g_pos.mean()) if len(g) else float("nan"),
        "decrease_fraction": float(g_dec.mean()) if len(g) else float("nan"),
        "both_fraction": float((g_pos & g_dec).mean()) if len(g) else float("nan"),
        "positive_failures": _locations(g, ~g_pos),
        "decrease_failures": _locations(g, ~g_dec),
    }
    return {"epsilon": epsilon, "rollout_dt": dt, "validation_pairs": demo_part, "grid": grad_part}


def prediction_error(policy: Policy, demos: Demonstrations) -> tuple[dict[str, Any], FloatArray]:
    """Unit-vector MSE of the nominal policy at demonstration points with non-zero velocity."""
    nominal = policy.nominal
    moving = np.linalg.norm(demos.velocities, axis=1) > 1e-12
    x, v = demos.positions[moving], demos.velocities[moving]
    per = np.asarray(metrics.unit_vector_mse(nominal(x), v, per_sample=True))
    per = per[np.isfinite(per)]
    if per.size == 0:
        return {"points": 0, "mean": None, "median": None}, per
    q1, med, q3 = np.percentile(per, [25, 50, 75])
    return {
        "points": int(per.size),
        "mean": float(per.mean()),
        "median": float(med),
        "q1": float(q1),
        "q3": float(q3),
        "max": float(per.max()),
    }, per


def _check_demos(demos: Demonstrations, scene: Scene, allow_goal_mismatch: bool) -> None:
    """:class:`DatasetError` unless the demonstrations are of the scene's dimension (and goal)."""
    if demos.dimension != scene.dimension:
        raise DatasetError(
            f"the demonstrations are {demos.dimension}D but scene {scene.name!r} is "
            f"{scene.dimension}D"
        )
    tol = 1e-6 * max(float(scene.scale), 1e-9)
    if not allow_goal_mismatch and not np.allclose(demos.goal, scene.goal, rtol=0.0, atol=tol):
        raise DatasetError(
            f"the demonstrations' goal {np.round(demos.goal, 6).tolist()} differs from the goal "
            f"{np.round(scene.goal, 6).tolist()} of scene {scene.name!r}; pass --scene-mismatch "
            "ok (allow_scene_mismatch=True) to evaluate anyway"
        )


def evaluate(
    policy: Policy,
    scene: Scene,
    demos: Demonstrations,
    avoid: bool | None = None,
    settings: EvaluateSettings | None = None,
    modulation: Mapping[str, Any] | None = None,
    allow_scene_mismatch: bool = False,
    **overrides: Any,
) -> Evaluation:
    """Evaluate ``policy`` on ``scene`` against validation demonstrations ``demos``.

    The policy must belong to the scene (:func:`~lyapunov_policy.policy.check_scene`: the same
    dimension, and the same goal unless ``allow_scene_mismatch``), and so must the
    demonstrations (their dimension and goal; :class:`~lyapunov_policy.errors.DatasetError`).

    ``avoid``: wrap the policy in :class:`ModulatedPolicy` (True) with ``modulation`` settings
    (see :class:`~lyapunov_policy.avoidance.modulation.ModulationSettings`), use it as it is
    (False), or
    None: as given (a ModulatedPolicy counts as avoiding).

    A scene with moving obstacles is evaluated in time: the grid starts are those free at
    t = 0, and every rollout judges collisions at each step against the obstacles' poses then.
    """
    s = build_settings(EvaluateSettings, settings, **overrides)
    check_scene(policy, scene, allow_mismatch=allow_scene_mismatch)
    _check_demos(demos, scene, allow_scene_mismatch)
    t0 = time.perf_counter()
    if avoid is True and not isinstance(policy, ModulatedPolicy):
        policy = ModulatedPolicy(policy, scene, **dict(modulation or {}))
    elif avoid is False:
        policy = policy.nominal
    avoiding = isinstance(policy, ModulatedPolicy)
    dt = s.dt or scene.evaluation.dt
    steps = s.steps or scene.evaluation.steps
    tol = s.tolerance or scene.evaluation.tolerance
    at_start = scene.at(0.0)  # moving obstacles: grid starts free at t = 0
    grid = at_start.valid_starts(s.dense_step) if s.dense_step else at_start.dense_starts()
    if s.max_grid_starts is not None and len(grid) > s.max_grid_starts:
        rng = np.random.default_rng(s.seed)
        grid = grid[np.sort(rng.choice(len(grid), s.max_grid_starts, replace=False))]
    ro_val = rollout(policy, scene, demos.starts, dt=dt, steps=steps, tolerance=tol, record=True)
    ro_grid = rollout(policy, scene, grid, dt=dt, steps=steps, tolerance=tol, record=False)
    conv_v, coll_v = _rollout_summary(ro_val, scene)
    conv_g, coll_g = _rollout_summary(ro_grid, scene)
    eps = policy_epsilon(policy) if s.epsilon is None else s.epsilon
    lyap = lyapunov_conditions(policy, scene, demos, grid, eps, dt, tol)
    pred, per = prediction_error(policy, demos)
    return Evaluation(
        method=policy.nominal.kind,
        avoid=avoiding,
        convergence={"validation_starts": conv_v, "grid": conv_g},
        collisions={"validation_starts": coll_v, "grid": coll_g},
        lyapunov=lyap,
        prediction=pred,
        wall_time=time.perf_counter() - t0,
        unit_mse=per,
        rollouts={"validation": ro_val, "grid": ro_grid},
    )
