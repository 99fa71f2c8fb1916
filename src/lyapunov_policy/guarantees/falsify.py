"""The falsifier: search the free workspace for counterexamples to stability (issue 10, item 1).

:func:`falsify` looks for points where the learned policy breaks one of its promises, each
returned with its *kind* and *location*:

* ``"nonpositive"`` — V(x) ≤ 0 away from the goal (the positivity of eq. 13);
* ``"critical"`` — ‖∂V/∂u‖ ≈ 0 (u = (x − x_g)/s): a critical point of V (a spurious minimum or a
  saddle), where the gradient policy has no direction;
* ``"no_decrease"`` — V(x + dt·π(x)) > (1 − ε)V(x) at the rollout step dt (the decrease of
  eq. 13 for the Euler step the rollouts take);
* ``"stuck"``, ``"left_limits"``, ``"collided"`` — rollouts with obstacle avoidance on
  (:class:`~lyapunov_policy.avoidance.modulation.ModulatedPolicy`) from the grid that did not
  reach the goal, left the workspace limits or came closer than 0 to an obstacle. The location
  is the start; ``final`` holds where the run ended.

The search is a dense grid over the free workspace (``scene.is_free``) plus projected gradient
steps from the worst grid points on three objectives — V/‖u‖ (down), the relative decrease
margin V(x')/V(x) − (1 − ε) (up) and ‖∂V/∂u‖ (down) — with central finite-difference gradients
of the objectives, normalised steps, and projection onto the free workspace (a step that leaves
it is halved). Everything is deterministic for a given ``seed`` (it only jitters the starts of
the adversarial search and draws the rollout subsample). :see docs/guarantees.md#falsifier
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.avoidance.modulation import ModulatedPolicy
from lyapunov_policy.errors import FalsifyError
from lyapunov_policy.evaluation.rollout import rollout
from lyapunov_policy.files import jsonable, write_text
from lyapunov_policy.numerics import FloatArray, unit_rows
from lyapunov_policy.policy import Policy
from lyapunov_policy.scene.scene import Scene
from lyapunov_policy.settings import Settings, build_settings, settings_dict

#: A counterexample kind (:data:`KINDS`).
CounterexampleKind = Literal[
    "nonpositive", "critical", "no_decrease", "stuck", "left_limits", "collided"
]
#: Counterexample kinds, in report order.
KINDS: tuple[CounterexampleKind, ...] = get_args(CounterexampleKind)


@dataclass(frozen=True)
class FalsifySettings(Settings):
    """Settings of :func:`falsify` (keyword overrides, unknown keys raise)."""

    grid_step: float | None = None  # m; None: the scene's dense start grid step
    goal_radius: float | None = None  # m, points this close to the goal are skipped; None: tol
    critical_tolerance: float = 1e-2  # ‖∂V/∂u‖ below this is a critical point (‖∂‖u‖/∂u‖ = 1)
    # which critical points count: "any" (minima, saddles, maxima) or "minimum" (only local
    # minima of V: the finite-difference Hessian there is positive definite). A saddle is where
    # the flows round the two sides of an obstacle part; only a minimum traps a rollout
    critical: Literal["any", "minimum"] = "any"
    dt: float | None = None  # s, the Euler step of the decrease check; None: scene dt
    epsilon: float | None = None  # required relative decrease per step; None: the model's ε
    adversarial_starts: int = 32  # worst grid points refined per objective (0: no search)
    adversarial_steps: int = 60  # projected gradient steps per start
    step_fraction: float = 0.5  # first step length as a fraction of grid_step (then decays)
    rollouts: bool = True  # roll out ModulatedPolicy from the grid
    max_rollouts: int | None = 2000  # grid starts rolled out (evenly subsampled); None: all
    rollout_steps: int | None = None  # None: scene.evaluation.steps
    dedup: float | None = None  # m, counterexamples closer than this merge; None: grid_step/2
    seed: int = 0  # jitter of the adversarial starts and the rollout subsample
    # the kinds searched for: a pointwise objective not named is neither checked nor searched,
    # and no rollout is run unless a rollout kind (stuck, left_limits, collided) is named
    kinds: tuple[CounterexampleKind, ...] = KINDS

    def validate(self) -> None:
        self.positive("grid_step", "dt", allow_none=True)
        self.positive("goal_radius", "dedup", allow_none=True, allow_zero=True)
        self.positive("critical_tolerance", allow_zero=True)
        self.require(
            self.epsilon is None or 0 <= self.epsilon < 1,
            f"epsilon must be in [0, 1) or None, got {self.epsilon}",
        )
        for name in ("adversarial_starts", "adversarial_steps"):
            v = getattr(self, name)
            self.require(v >= 0, f"{name} must be >= 0, got {v}")
        self.require(
            0 < self.step_fraction <= 10,
            f"step_fraction must be in (0, 10], got {self.step_fraction}",
        )
        for name in ("max_rollouts", "rollout_steps"):
            v = getattr(self, name)
            self.require(v is None or v >= 1, f"{name} must be >= 1 or None, got {v}")
        self.require(len(self.kinds) > 0, f"kinds must be some of {KINDS}, got {self.kinds}")


def falsify_settings(base: FalsifySettings | None = None, **overrides: Any) -> FalsifySettings:
    """Build and check :class:`FalsifySettings` (a bad value raises ``SettingsError``).

    ``kinds`` may hold any ``str`` (NumPy strings too)."""
    if overrides.get("kinds") is not None:
        overrides["kinds"] = tuple(str(k) for k in overrides["kinds"])
    return build_settings(FalsifySettings, base, **overrides)


@dataclass(eq=False)
class Falsification:
    """Counterexamples found by :func:`falsify`.

    ``points`` (N, d) m are the locations (the start, for rollout kinds), ``kinds`` (N,) one of
    :data:`KINDS`, ``values`` (N,) V there, ``margins`` (N,) how badly the condition fails
    (nonpositive: V/‖u‖; critical: ‖∂V/∂u‖; no_decrease: V(x')/V(x) − (1 − ε); rollout kinds:
    the distance from the goal at the end, or the closest signed distance for ``collided``),
    ``sources`` (N,) "grid", "adversarial" or "rollout", ``final`` (N, d) where a rollout
    ended (the point itself for the other kinds).
    """

    points: FloatArray
    kinds: NDArray[np.str_]
    values: FloatArray
    margins: FloatArray
    sources: NDArray[np.str_]
    final: FloatArray
    n_grid: int  # free grid points checked
    n_rollouts: int  # rollouts run
    elapsed: float  # s
    settings: dict[str, Any] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.points)

    @property
    def found(self) -> bool:
        """True when at least one counterexample was found."""
        return len(self.points) > 0

    def counts(self) -> dict[str, int]:
        """Counterexamples per kind (every kind of :data:`KINDS`, zeros included)."""
        return {k: int(np.sum(self.kinds == k)) for k in KINDS}

    def of_kind(self, *kinds: str) -> FloatArray:
        """Locations (n, d) of the counterexamples of the given kinds (all without arguments)."""
        unknown = sorted(set(kinds) - set(KINDS))
        if unknown:
            raise FalsifyError(f"unknown counterexample kind(s) {unknown} (known: {KINDS})")
        if not kinds:
            return self.points.copy()
        return self.points[np.isin(self.kinds, kinds)]

    def summary(self) -> dict[str, Any]:
        return {
            "counts": self.counts(),
            "total": len(self),
            "grid_points": self.n_grid,
            "rollouts": self.n_rollouts,
            "elapsed": self.elapsed,
            "settings": self.settings,
            "info": self.info,
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the summary and every counterexample as JSON, atomically."""
        data = self.summary()
        data["counterexamples"] = [
            {
                "kind": str(k),
                "location": p.tolist(),
                "value": float(v),
                "margin": float(m),
                "source": str(src),
                "final": f.tolist(),
            }
            for k, p, v, m, src, f in zip(
                self.kinds,
                self.points,
                self.values,
                self.margins,
                self.sources,
                self.final,
                strict=True,
            )
        ]
        return write_text(path, json.dumps(jsonable(data), indent=1))


def _gradient_fn(policy: Policy) -> Callable[[FloatArray], tuple[FloatArray, FloatArray]]:
    """x (B, d) -> (V (B,), ∇V (B, d)), analytic where the policy offers it."""
    vg = getattr(policy, "value_and_gradient", None)
    if vg is not None:

        def analytic(x: FloatArray) -> tuple[FloatArray, FloatArray]:
            v, g = vg(x)
            return np.asarray(v, dtype=np.float64), np.asarray(g, dtype=np.float64)

        return analytic

    def numeric(x: FloatArray) -> tuple[FloatArray, FloatArray]:
        v = np.asarray(policy.batch_value(x), dtype=np.float64)
        return v, _fd_gradient(lambda z: np.asarray(policy.batch_value(z)), x, 1e-6)

    return numeric


def _fd_gradient(f: Callable[[FloatArray], FloatArray], x: FloatArray, h: float) -> FloatArray:
    """Central finite-difference gradient (B, d) of a batched scalar function at x (B, d)."""
    b, d = x.shape
    shifts = np.concatenate([np.eye(d) * h, -np.eye(d) * h])  # (2d, d)
    vals = f((x[:, None, :] + shifts[None]).reshape(-1, d)).reshape(b, 2 * d)
    return (vals[:, :d] - vals[:, d:]) / (2 * h)


class _Checks:
    """The three pointwise objectives of the falsifier for one policy and scene."""

    def __init__(self, nominal: Policy, scale: float, dt: float, eps: float) -> None:
        self.policy = nominal
        self.scale = scale
        self.dt = dt
        self.eps = eps
        self.vg = _gradient_fn(nominal)
        self.goal = np.asarray(nominal.goal, dtype=np.float64)

    def positivity(self, x: FloatArray) -> FloatArray:
        """V/‖u‖ (B,): ≤ 0 is a counterexample."""
        r = np.linalg.norm(x - self.goal, axis=1) / self.scale
        return np.asarray(self.policy.batch_value(x)) / np.maximum(r, 1e-300)

    def gradient_norm(self, x: FloatArray) -> FloatArray:
        """‖∂V/∂u‖ = s‖∇V‖ (B,)."""
        _, g = self.vg(x)
        return np.linalg.norm(g, axis=1) * self.scale

    def is_minimum(self, x: FloatArray) -> NDArray[np.bool_]:
        """(B,) True where the Hessian of V at x (B, d), by central differences of ∇V at
        1e-4·scale, is positive definite (a local minimum, not a saddle or a maximum)."""
        if len(x) == 0:
            return np.zeros(0, dtype=bool)
        b, d = x.shape
        h = 1e-4 * self.scale
        shifts = np.concatenate([np.eye(d) * h, -np.eye(d) * h])  # (2d, d)
        _, g = self.vg((x[:, None, :] + shifts[None]).reshape(-1, d))
        g = g.reshape(b, 2 * d, d)
        hess = (g[:, :d] - g[:, d:]) / (2 * h)  # (B, d, d), row i: ∂∇V/∂x_i
        return np.asarray(np.linalg.eigvalsh(0.5 * (hess + hess.transpose(0, 2, 1)))[:, 0] > 0)

    def decrease(self, x: FloatArray) -> FloatArray:
        """V(x + dt π(x))/V(x) − (1 − ε) (B,): > 0 is a counterexample (NaN where V ≤ 0: that
        point is a "nonpositive" counterexample instead)."""
        v = np.asarray(self.policy.batch_value(x))
        v1 = np.asarray(self.policy.batch_value(x + self.dt * self.policy.batch_velocity(x)))
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.where(v > 0, v1 / v - (1.0 - self.eps), np.nan)
        return np.asarray(out)


def _project(
    scene: Scene, x_old: FloatArray, x_new: FloatArray, goal_radius: float
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Clip to the limits; keep the old point where the new one is not free or at the goal."""
    x_new = np.clip(x_new, scene.lower, scene.upper)
    ok = scene.is_free(x_new) & (np.linalg.norm(x_new - scene.goal, axis=1) > goal_radius)
    return np.where(ok[:, None], x_new, x_old), ok


def _descend(
    scene: Scene,
    f: Callable[[FloatArray], FloatArray],
    x0: FloatArray,
    steps: int,
    step: float,
    goal_radius: float,
) -> FloatArray:
    """Projected normalised-gradient descent on f from x0 (B, d); returns the final points."""
    x = x0.copy()
    h = np.full(len(x), step)
    fd_h = 1e-3 * step
    fx = f(x)
    for _ in range(steps):
        g = _fd_gradient(f, x, fd_h)
        direction = unit_rows(-g)
        cand, ok = _project(scene, x, x + h[:, None] * direction, goal_radius)
        fc = f(cand)
        better = ok & (fc < fx)
        x = np.where(better[:, None], cand, x)
        fx = np.where(better, fc, fx)
        h = np.where(better, h * 1.2, h * 0.5)
    return x


def falsify(
    policy: Policy,
    scene: Scene,
    settings: FalsifySettings | None = None,
    **overrides: Any,
) -> Falsification:
    """Search ``scene``'s free workspace for counterexamples of ``policy`` (module docstring).

    ``policy``: a policy with a Lyapunov function (a :class:`LyapunovPolicy`, SEDS, …); a
    :class:`ModulatedPolicy` is checked through its nominal policy for the pointwise kinds and
    rolled out as given; any other policy is wrapped in ``ModulatedPolicy(policy, scene)`` for
    the rollouts. ``settings``/``overrides``: :class:`FalsifySettings`. Raises
    :class:`FalsifyError` for a dimension mismatch or a scene without a free grid point, and
    :class:`~lyapunov_policy.errors.SettingsError` for a bad setting.
    """
    t0 = time.perf_counter()
    if policy.dimension != scene.dimension:
        raise FalsifyError(
            f"the policy is {policy.dimension}D but scene {scene.name!r} is {scene.dimension}D"
        )
    s = falsify_settings(settings, **overrides)
    nominal = policy.nominal
    dt = float(scene.evaluation.dt if s.dt is None else s.dt)
    eps_default = getattr(getattr(nominal, "settings", None), "epsilon", 0.0)
    eps = float(eps_default if s.epsilon is None else s.epsilon)
    goal_radius = float(scene.evaluation.tolerance if s.goal_radius is None else s.goal_radius)
    step = s.grid_step or scene.evaluation.dense_grid_step or scene.demonstrations.grid_step / 3
    checks = _Checks(nominal, float(getattr(nominal, "scale", scene.scale)), dt, eps)
    rng = np.random.default_rng(s.seed)  # the adversarial starts first, then the rollouts

    grid = _free_grid(scene, step, goal_radius)
    found = _point_search(checks, scene, grid, s, rng, step, goal_radius)
    n_roll = 0
    if s.rollouts and set(s.kinds) & set(_ROLLOUT_KINDS):
        modulated = (
            policy if isinstance(policy, ModulatedPolicy) else ModulatedPolicy(policy, scene)
        )
        rows, n_roll = _rollout_search(modulated, scene, grid, s, rng, dt)
        found += rows
    radius = s.grid_step / 2 if s.dedup is None and s.grid_step else s.dedup
    result = _merge(found, step / 2 if radius is None else radius, scene.dimension, s.kinds)
    points = result["points"]
    return Falsification(
        **result,
        values=np.asarray(nominal.batch_value(points)) if len(points) else np.zeros(0),
        n_grid=len(grid),
        n_rollouts=n_roll,
        elapsed=time.perf_counter() - t0,
        settings=settings_dict(s) | {"dt": dt, "epsilon": eps, "grid_step": step},
        info={"scene": scene.name, "policy": policy.kind},
    )


#: One batch of counterexamples: (kind, points (n, d), margins (n,), source, final (n, d)).
_Found = tuple[str, FloatArray, FloatArray, str, FloatArray]
#: The kinds found by rollouts (never deduplicated: each start is its own counterexample).
_ROLLOUT_KINDS = ("stuck", "left_limits", "collided")


def _free_grid(scene: Scene, step: float, goal_radius: float) -> FloatArray:
    """The points (N, d) of ``scene.grid(step)`` that are free and outside the goal ball."""
    grid = scene.grid(step)
    keep = scene.is_free(grid) & (np.linalg.norm(grid - scene.goal, axis=1) > goal_radius)
    grid = grid[keep]
    if len(grid) == 0:
        raise FalsifyError(f"scene {scene.name!r} has no free grid point at step {step} m")
    return grid


def _point_search(
    checks: _Checks,
    scene: Scene,
    grid: FloatArray,
    s: FalsifySettings,
    rng: np.random.Generator,
    step: float,
    goal_radius: float,
) -> list[_Found]:
    """The pointwise kinds: every grid point, then the adversarial descent from the
    ``adversarial_starts`` worst grid points of each objective (minimised; "bad" below 0 or
    the critical tolerance)."""
    objectives: list[tuple[str, Callable[[FloatArray], FloatArray], Callable[[Any], Any]]] = [
        ("nonpositive", checks.positivity, lambda m: m <= 0),
        ("critical", checks.gradient_norm, lambda m: m < s.critical_tolerance),
        ("no_decrease", lambda x: -checks.decrease(x), lambda m: m < 0),
    ]
    found: list[_Found] = []
    for kind, f, bad in objectives:
        if kind not in s.kinds:
            continue
        m = f(grid)
        hit = _hits(checks, s, kind, grid, bad(m))
        found.append((kind, grid[hit], m[hit], "grid", grid[hit]))
        if s.adversarial_starts and s.adversarial_steps:
            worst = np.argsort(m, kind="stable")[: s.adversarial_starts]
            x0 = grid[worst] + rng.uniform(-0.25, 0.25, (len(worst), scene.dimension)) * step
            x0, _ = _project(scene, grid[worst], x0, goal_radius)
            x = _descend(scene, f, x0, s.adversarial_steps, s.step_fraction * step, goal_radius)
            mx = f(x)
            hit = _hits(checks, s, kind, x, bad(mx))
            found.append((kind, x[hit], mx[hit], "adversarial", x[hit]))
    return found


def _hits(
    checks: _Checks, s: FalsifySettings, kind: str, x: FloatArray, bad: NDArray[np.bool_]
) -> NDArray[np.bool_]:
    """``bad`` (B,), less the critical points that are not minima when ``s.critical`` asks
    for minima only."""
    if kind != "critical" or s.critical == "any" or not bad.any():
        return bad
    keep = bad.copy()
    keep[bad] = checks.is_minimum(x[bad])
    return keep


def _rollout_search(
    modulated: Policy,
    scene: Scene,
    grid: FloatArray,
    s: FalsifySettings,
    rng: np.random.Generator,
    dt: float,
) -> tuple[list[_Found], int]:
    """The rollout kinds from (an evenly drawn subsample of) the grid; and the rollouts run.
    Margins: the distance from the goal at the end, the closest distance for "collided"."""
    starts = grid
    if s.max_rollouts is not None and len(grid) > s.max_rollouts:
        pick = np.sort(rng.choice(len(grid), s.max_rollouts, replace=False))
        starts = grid[pick]
    ro = rollout(modulated, scene, starts, dt=dt, steps=s.rollout_steps, record=False)
    far = np.linalg.norm(ro.final_positions - scene.goal, axis=1)
    found: list[_Found] = []
    for kind, mask, margin in (
        ("stuck", ro.stuck, far),
        ("left_limits", ro.position_violation, far),
        ("collided", ro.collided(), ro.closest),
    ):
        found.append((kind, starts[mask], margin[mask], "rollout", ro.final_positions[mask]))
    return found, len(starts)


def _merge(
    found: list[_Found], radius: float, d: int, wanted: tuple[str, ...] = KINDS
) -> dict[str, Any]:
    """The fields points, kinds, margins, sources and final of a :class:`Falsification`: the
    batches of each kind of ``wanted`` in :data:`KINDS` order, pointwise kinds deduplicated at
    ``radius``."""
    sign = {"no_decrease": -1.0}  # its objective was minimised as −margin
    pts, kinds, margins, sources, finals = [], [], [], [], []
    for kind in (k for k in KINDS if k in wanted):
        rows = [r for r in found if r[0] == kind and len(r[1])]
        if not rows:
            continue
        p = np.concatenate([r[1] for r in rows])
        mm = np.concatenate([r[2] for r in rows]) * sign.get(kind, 1.0)
        src = np.concatenate([np.full(len(r[1]), r[3]) for r in rows])
        fin = np.concatenate([r[4] for r in rows])
        if kind not in _ROLLOUT_KINDS:
            sel = _dedup(p, radius)
            p, mm, src, fin = p[sel], mm[sel], src[sel], fin[sel]
        pts.append(p)
        kinds.append(np.full(len(p), kind))
        margins.append(mm)
        sources.append(src)
        finals.append(fin)
    return {
        "points": np.concatenate(pts) if pts else np.zeros((0, d)),
        "kinds": np.concatenate(kinds).astype(np.str_) if kinds else np.zeros(0, dtype=np.str_),
        "margins": np.concatenate(margins) if margins else np.zeros(0),
        "sources": np.concatenate(sources).astype(np.str_) if sources else np.zeros(0, np.str_),
        "final": np.concatenate(finals) if finals else np.zeros((0, d)),
    }


def _dedup(points: FloatArray, radius: float) -> NDArray[np.intp]:
    """Indices (sorted) of the first of ``points`` (N, d) in each cell of a grid of side
    ``radius`` (m): one counterexample per cell."""
    if radius <= 0 or len(points) <= 1:
        return np.arange(len(points))
    keys = np.floor(points / radius).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(first)


__all__ = ["KINDS", "Falsification", "FalsifyError", "FalsifySettings", "falsify"]
