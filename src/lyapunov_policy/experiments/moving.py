"""The moving-obstacle experiment: a policy trained on a scene's static part, run among its
moving obstacles (``reproduce hallway_moving``).

:func:`reproduce_moving` trains (through :func:`~lyapunov_policy.experiments.reproduce.
reproduce` on :func:`static_part`, the scene without its moving obstacles) or takes a model,
then rolls the modulated policy out from the same dense grid of starts (free at t = 0) in the
static scene, in the moving scene as written, and in copies of it whose obstacles move at given
shares of the robot's speed limit (:func:`with_speed`): convergence, collisions (judged at
every step against the obstacles' poses then), minimum clearance and time to the goal
(``docs/modulation.md#moving-obstacles``). ``metrics_moving.json`` holds the numbers,
``report_moving.md`` the table, ``moving.gif`` an animation of some runs.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lyapunov_policy.avoidance.modulation import ModulatedPolicy
from lyapunov_policy.errors import SceneError, SettingsError
from lyapunov_policy.evaluation.dense import dense_free_starts
from lyapunov_policy.evaluation.rollout import Rollouts, rollout
from lyapunov_policy.files import jsonable, write_text
from lyapunov_policy.policy import Policy, load_policy
from lyapunov_policy.scene.motion import ConstantTwist, PathMotion
from lyapunov_policy.scene.parse import tomllib
from lyapunov_policy.scene.scene import Scene, load_scene
from lyapunov_policy.settings import Settings, settings_dict

#: Obstacle speeds of the sweep, as shares of the robot's speed limit (its smallest axis limit).
SPEED_SHARES = (0.25, 0.5, 0.75, 1.0, 1.5)


@dataclass(frozen=True)
class MovingSettings(Settings):
    """Settings of :func:`reproduce_moving` (keyword overrides; unknown keys raise)."""

    dense_starts: int = 2000  # at least this many dense starts, free at t = 0
    speeds: tuple[float, ...] = SPEED_SHARES  # obstacle speeds / the robot's speed limit
    # ModulationSettings overrides; without "influence" it is 10% of the scene (as reproduce)
    modulation: dict[str, Any] = field(default_factory=dict)
    animate: bool = True  # write moving.gif (a few runs of the scene as written)

    def validate(self) -> None:
        self.require(self.dense_starts >= 1, f"dense_starts must be >= 1, got {self.dense_starts}")
        self.require(
            all(isinstance(s, int | float) and 0 < s < math.inf for s in self.speeds),
            f"speeds must be positive finite shares of the speed limit, got {self.speeds}",
        )


def _data(scene: Scene) -> dict[str, Any]:
    if not scene.source:
        raise SceneError(f"scene {scene.name!r} has no TOML source to derive variants from")
    return tomllib.loads(scene.source)


def static_part(scene: Scene) -> Scene:
    """``scene`` without its moving obstacles (what the policy is trained on)."""
    data = _data(scene)
    data["obstacles"] = [o for o in data.get("obstacles", []) if "motion" not in o]
    if not data["obstacles"]:
        del data["obstacles"]
    return Scene.from_dict(data, where=f"{scene.path} (static part)")


def obstacle_speed(scene: Scene) -> float:
    """The fastest material point of any moving obstacle over all time, m/s."""
    out = 0.0
    for o in scene.obstacles:
        if o.motion is not None:
            radius = float(np.max(np.linalg.norm(o.hull.world_vertices - o.pivot, axis=1)))
            out = max(out, o.motion.max_speed(radius))
    return out


def with_speed(scene: Scene, speed: float) -> Scene:
    """``scene`` with every moving obstacle's motion scaled in time so that the fastest
    material point moves at ``speed`` (m/s) (paths keep their poses, their times shrink)."""
    current = obstacle_speed(scene)
    if current <= 0.0:
        raise SceneError(f"scene {scene.name!r} has no moving obstacle to speed up")
    factor = speed / current
    data = _data(scene)
    for raw, o in zip(data.get("obstacles", []), scene.obstacles, strict=True):
        m = o.motion
        if isinstance(m, PathMotion):
            desc = m.describe()
            for pose in desc["path"]:
                pose["time"] /= factor
            raw["motion"] = desc
        elif isinstance(m, ConstantTwist):
            raw["motion"] = {
                "velocity": (m.velocity * factor).tolist(),
                "angular_velocity": (m.angular_velocity * factor).tolist()
                if scene.dimension == 3
                else float(m.angular_velocity[0] * factor),
            }
    return Scene.from_dict(data, where=f"{scene.path} (obstacles at {speed:.4g} m/s)")


def run_summary(ro: Rollouts) -> dict[str, Any]:
    """Convergence, collisions, minimum clearance and time to the goal of one set of runs."""
    t = ro.reached_time[ro.reached]
    return {
        "runs": len(ro),
        "reached": int(ro.reached.sum()),
        "convergence": float(ro.reached.mean()),
        "collided": int(ro.collided().sum()),
        "stuck": int(ro.stuck.sum()),
        "left_limits": int(ro.position_violation.sum()),
        "min_clearance_m": float(ro.closest.min(initial=np.inf)),
        "median_time_s": float(np.median(t)) if t.size else None,
        "p95_time_s": float(np.percentile(t, 95)) if t.size else None,
        "wall_time_s": float(ro.info.get("wall_time", math.nan)),
    }


def compare(policy: Policy, scene: Scene, settings: MovingSettings | None = None) -> dict[str, Any]:
    """The modulated ``policy`` from the same dense starts (free at t = 0) in the static part
    of ``scene``, in ``scene`` and at each speed share of ``settings.speeds``."""
    s = settings or MovingSettings()
    modulation = {"influence": 0.1 * scene.scale, **s.modulation}
    nominal = policy.nominal
    starts = dense_free_starts(scene.at(0.0), s.dense_starts)
    limit = float(np.min(scene.velocity_limit))
    variants: list[tuple[str, Scene, float]] = [("static", static_part(scene), 0.0)]
    variants.append(("as written", scene, obstacle_speed(scene)))
    variants += [
        (f"{share:g}x limit", with_speed(scene, share * limit), share * limit) for share in s.speeds
    ]
    rows = []
    for label, sc, speed in variants:
        modulated = ModulatedPolicy(nominal, sc, **modulation)
        ro = rollout(modulated, sc, starts, record=False, track_value=False)
        rows.append(
            {
                "scene": label,
                "obstacle_speed_m_s": speed,
                "speed_share": speed / limit,
                **run_summary(ro),
            }
        )
    return {
        "scene": scene.name,
        "starts": len(starts),
        "speed_limit_m_s": limit,
        "modulation": settings_dict(ModulatedPolicy(nominal, scene, **modulation).settings),
        "kernel_path": ModulatedPolicy(nominal, scene, **modulation).kernel_path,
        "rows": rows,
    }


def render_moving_report(metrics: dict[str, Any]) -> str:
    """The markdown table of :func:`compare`'s numbers."""
    lines = [
        f"# Moving obstacles: {metrics['scene']}",
        "",
        f"{metrics['starts']} dense starts (free at t = 0), the robot's speed limit "
        f"{metrics['speed_limit_m_s']:g} m/s; the clearance kernel follows the obstacles by "
        f"`{metrics['kernel_path']}`.",
        "",
        "| scene | obstacle speed (m/s) | share of the limit | reached | convergence | collided "
        "| left limits | min clearance (m) | median time (s) | p95 time (s) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in metrics["rows"]:
        med = "–" if r["median_time_s"] is None else f"{r['median_time_s']:.2f}"
        p95 = "–" if r["p95_time_s"] is None else f"{r['p95_time_s']:.2f}"
        lines.append(
            f"| {r['scene']} | {r['obstacle_speed_m_s']:.3g} | {r['speed_share']:.2f} | "
            f"{r['reached']}/{r['runs']} | {100 * r['convergence']:.2f}% | {r['collided']} | "
            f"{r['left_limits']} | {r['min_clearance_m']:.4f} | {med} | {p95} |"
        )
    return "\n".join(lines) + "\n"


def reproduce_moving(
    scene: Scene | str,
    outdir: str | Path,
    model: str | Path | None = None,
    force: bool = False,
    progress: bool = True,
    settings: MovingSettings | None = None,
    **reproduce_overrides: Any,
) -> dict[str, Any]:
    """The experiment for a scene with moving obstacles, into ``outdir``: the Lyapunov policy
    from ``model`` or trained by :func:`~lyapunov_policy.experiments.reproduce.reproduce` on the
    static part (into ``outdir/static``, with ``reproduce_overrides``; its repaired policy where
    the repair stage made one), then :func:`compare`.
    Returns the metrics (also in ``metrics_moving.json``)."""
    from lyapunov_policy.experiments.reproduce import reproduce
    from lyapunov_policy.experiments.stages import say

    s = settings or MovingSettings()
    sc = load_scene(scene) if isinstance(scene, str) else scene
    if not sc.moving:
        raise SceneError(f"scene {sc.name!r} has no moving obstacle; use reproduce")
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if model is None:
        static = static_part(sc)
        say(
            f"training on the static part of {sc.name!r} ({len(static.obstacles)} obstacles)",
            progress,
        )
        overrides = {"methods": ("lyapunov",), **reproduce_overrides}
        if "lyapunov" not in overrides["methods"]:
            raise SettingsError(
                f"reproduce of a scene with moving obstacles runs the Lyapunov policy; methods "
                f"{tuple(overrides['methods'])} lack it"
            )
        reproduce(static, out / "static", force=force, progress=progress, **overrides)
        # the policy reproduce evaluated: the repaired one where its repair stage made one
        # (experiments.repair.REPAIRED_FILE), else the trained one
        repaired = out / "static" / "lyapunov_repaired.lp"
        model = repaired if repaired.is_file() else out / "static" / "lyapunov.lp"
    policy = load_policy(model)
    say(f"rolling out among the moving obstacles of {sc.name!r}", progress)
    metrics = compare(policy, sc, s)
    metrics["model"] = str(model)
    metrics["wall_time_s"] = time.perf_counter() - t0
    files = [out / "metrics_moving.json", out / "report_moving.md"]
    write_text(files[0], json.dumps(jsonable(metrics), indent=2) + "\n")
    write_text(files[1], render_moving_report(metrics))
    if s.animate:
        files.append(_animation(policy, sc, out / "moving.gif", s))
    metrics["files"] = [str(f) for f in files]
    for r in metrics["rows"]:
        say(
            f"  {r['scene']}: {r['reached']}/{r['runs']} reached, {r['collided']} collided, "
            f"min clearance {r['min_clearance_m']:.4f} m",
            progress,
        )
    return metrics


def _animation(policy: Policy, scene: Scene, path: Path, s: MovingSettings) -> Path:
    """A GIF of a few runs among the moving obstacles."""
    from lyapunov_policy.plotting.animation import animate_rollouts

    modulation = {"influence": 0.1 * scene.scale, **s.modulation}
    starts = dense_free_starts(scene.at(0.0), 12)
    modulated = ModulatedPolicy(policy.nominal, scene, **modulation)
    ro = rollout(modulated, scene, starts, track_value=False)
    return animate_rollouts(scene, ro, path, frames=120, max_rollouts=24)


__all__ = [
    "SPEED_SHARES",
    "MovingSettings",
    "compare",
    "obstacle_speed",
    "render_moving_report",
    "reproduce_moving",
    "run_summary",
    "static_part",
    "with_speed",
]
