"""The arm among moving obstacles: the shelf policy run while a box moves through the shelf's
free space (``reproduce shelf_moving``).

:func:`reproduce_arm_moving` trains the Lyapunov policy through
:func:`~lyapunov_policy.experiments.reproduce_arm.reproduce_arm` on the scene's static part
(:func:`~lyapunov_policy.experiments.moving.static_part`) or takes a model, then drives the
simulated arm (MuJoCo, the moving obstacles as mocap bodies) from the same random reachable
starts (free at t = 0) in the static scene, in the scene as written and in copies whose
obstacles move at shares of the robot's task-space speed limit
(:func:`~lyapunov_policy.experiments.moving.with_speed`): the payload's modulation and the
link guard both work relative to the obstacles' motion
(:func:`~lyapunov_policy.arm.sim.track_batch_moving`), and the simulator's contacts of every
link and the payload judge every step against the poses then. Reported per row: reached,
runs with contacts (by part and obstacle), the smallest clearance of any link or the payload
(coal, at the poses then), the time to the goal. ``metrics_arm_moving.json`` holds the
numbers, ``report_arm_moving.md`` the table.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.arm.clearance import RobotClearance
from lyapunov_policy.arm.robot import RobotModel
from lyapunov_policy.avoidance.modulation import ModulatedPolicy
from lyapunov_policy.errors import SceneError, SettingsError
from lyapunov_policy.experiments.moving import obstacle_speed, static_part, with_speed
from lyapunov_policy.experiments.stages import say
from lyapunov_policy.files import jsonable, write_text
from lyapunov_policy.policy import Policy, load_policy
from lyapunov_policy.scene.geometry import signed_distance
from lyapunov_policy.scene.scene import Scene, load_scene
from lyapunov_policy.settings import Settings

FloatArray = NDArray[np.float64]

#: Obstacle speeds of the sweep, as shares of the robot's speed limit (its smallest axis limit).
ARM_SPEED_SHARES = (0.25, 0.5, 1.0, 1.5)
#: The TrackSettings overrides of :class:`ArmMovingSettings` (see its ``track``).
MOVING_TRACK: dict[str, Any] = {"guard_distance": 0.004}
#: Clearances are computed exactly (coal) below this, m; a row whose every pair stays farther
#: reports this bound ("≥").
CLEARANCE_CUTOFF = 0.05


@dataclass(frozen=True)
class ArmMovingSettings(Settings):
    """Settings of :func:`compare_arm` / :func:`reproduce_arm_moving` (unknown keys raise)."""

    random_starts: int = 100  # random reachable starts above the shelf, free at t = 0
    speeds: tuple[float, ...] = ARM_SPEED_SHARES  # obstacle speeds / the robot's speed limit
    seed: int = 0  # of the random starts
    # ModulationSettings overrides; without "influence" it is 10% of the scene (as reproduce)
    modulation: dict[str, Any] = field(default_factory=dict)
    backend: Literal["mujoco"] = "mujoco"  # the simulator (moving obstacles: MuJoCo only)
    as_written: bool = True  # a row for the scene's motions as written
    # TrackSettings overrides. Among moving obstacles the link guard keeps 4 mm, not the
    # tracker's 2 mm: the linearised damper misses up to ~0.05 mm a step against a moving box,
    # and with 2 mm one of 100 runs (seed 1) touched it by 0.03 mm at half the speed limit
    # (docs/shelf.md#a-moving-box-reproduce-shelf_moving).
    track: dict[str, Any] = field(default_factory=lambda: dict(MOVING_TRACK))

    def validate(self) -> None:
        self.require(
            self.random_starts >= 1, f"random_starts must be >= 1, got {self.random_starts}"
        )
        self.require(
            all(isinstance(s, int | float) and 0 < s < math.inf for s in self.speeds),
            f"speeds must be positive finite shares of the speed limit, got {self.speeds}",
        )
        self.require(self.backend == "mujoco", f"backend must be mujoco, got {self.backend!r}")


def variants(scene: Scene, s: ArmMovingSettings) -> list[tuple[str, Scene, float]]:
    """(label, scene, fastest obstacle point m/s) of every row: the static part, the scene as
    written (``s.as_written``), and each speed share of the robot's speed limit."""
    limit = float(np.min(scene.velocity_limit))
    rows: list[tuple[str, Scene, float]] = [("static", static_part(scene), 0.0)]
    if s.as_written:
        rows.append(("as written", scene, obstacle_speed(scene)))
    rows += [
        (f"{share:g}x limit", with_speed(scene, share * limit), share * limit) for share in s.speeds
    ]
    return rows


def compare_arm(
    policy: Policy,
    scene: Scene,
    robot: RobotModel,
    settings: ArmMovingSettings | None = None,
    progress: bool = False,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """The modulated ``policy`` driving ``robot`` from the same random starts (free at t = 0)
    in every row of :func:`variants`; returns the metrics (``rows``: one dict per variant).
    ``on_row`` gets the metrics so far after each row (a long run keeps what it has)."""
    from lyapunov_policy.arm.sim import simulator, track_batch_moving
    from lyapunov_policy.experiments.reproduce_arm import random_shelf_starts

    s = settings or ArmMovingSettings()
    if not scene.moving:
        raise SceneError(f"scene {scene.name!r} has no moving obstacle; use reproduce")
    modulation = {"influence": 0.1 * scene.scale, **s.modulation}
    starts = random_shelf_starts(scene.at(0.0), robot, s.random_starts, seed=s.seed)
    limit = float(np.min(scene.velocity_limit))
    rows: list[dict[str, Any]] = []
    metrics = {
        "scene": scene.name,
        "robot": robot.name,
        "starts": len(starts),
        "speed_limit_m_s": limit,
        "dt_s": float(scene.evaluation.dt),
        "steps": int(scene.evaluation.steps),
        "modulation": modulation,
        "track": dict(s.track),
        "rows": rows,
    }
    for label, sc, speed in variants(scene, s):
        sim = simulator(robot, sc, s.backend)
        try:
            res = track_batch_moving(
                sim,
                ModulatedPolicy(policy.nominal, sc, **modulation),
                starts,
                record=True,
                **s.track,
            )
        finally:
            sim.close()
        row: dict[str, Any] = {
            "scene": label,
            "obstacle_speed_m_s": speed,
            "speed_share": speed / limit,
        }
        row |= run_summary(res, robot, sc)
        rows.append(row)
        say(
            f"  {label}: {row['reached']}/{row['runs']} reached, {row['collided']} with contacts "
            f"{row['contacts']}, min clearance {1000 * row['min_clearance_m']:.2f} mm "
            f"({row['wall_time_s']:.0f} s)",
            progress,
        )
        if on_row is not None:
            on_row(metrics)
    return metrics


def run_summary(res: Any, robot: RobotModel, scene: Scene) -> dict[str, Any]:
    """Reached, contacts (runs with a touching contact, by part and by ``part/obstacle``),
    the smallest clearance and the time to the goal of one
    :class:`~lyapunov_policy.arm.tracker.BatchTrackResult` (``record=True``)."""
    t = res.steps[res.reached] * res.dt
    pairs: dict[str, int] = {}
    for cs in res.contacts:
        for key in {f"{c.robot_part}/{c.obstacle}" for c in cs if c.distance <= 0.0}:
            pairs[key] = pairs.get(key, 0) + 1
    clearance, where = min_clearance(robot, scene, res.joints, res.steps, res.dt)
    return {
        "runs": len(res),
        "reached": int(res.reached.sum()),
        "collided": int(res.collided.sum()),
        "contacts": pairs,
        "contacts_by_part": res.contact_counts(),
        "min_clearance_m": clearance,
        "min_clearance_pair": where,
        "median_time_s": float(np.median(t)) if t.size else None,
        "p95_time_s": float(np.percentile(t, 95)) if t.size else None,
        "runs_guarded": int(np.count_nonzero(res.guarded_steps)),
        "failures": [  # the first runs that touched or did not reach, for a closer look
            {
                "start": res.starts[b].tolist(),
                "reached": bool(res.reached[b]),
                "contacts": sorted({f"{c.robot_part}/{c.obstacle}" for c in cs if c.distance <= 0}),
                "first_contact_s": min(
                    (c.step * res.dt for c in cs if c.distance <= 0), default=None
                ),
            }
            for b, cs in enumerate(res.contacts)
            if not res.reached[b] or any(c.distance <= 0 for c in cs)
        ][:10],
        "max_tracking_error_m": float(res.max_tracking_error.max()),
        "wall_time_s": float(res.wall_time),
    }


def min_clearance(
    robot: RobotModel,
    scene: Scene,
    joints: FloatArray,
    steps: NDArray[np.int64],
    dt: float,
    start_time: float = 0.0,
) -> tuple[float, str]:
    """The smallest signed distance (m) of any counted (hull, obstacle) pair over the joint
    paths ``joints`` (T+1, B, n) (run b up to its step ``steps[b]``), every obstacle at its
    pose at step k's time start_time + k·dt, and the pair (``part/obstacle``); exact (coal)
    below :data:`CLEARANCE_CUTOFF`, that bound where nothing comes closer."""
    cl = RobotClearance(robot, scene.at(start_time) if scene.moving else scene)
    moving = [j for j, o in enumerate(scene.obstacles) if o.motion is not None]
    static_cols = np.array([o.motion is None for o in scene.obstacles])
    best, where = CLEARANCE_CUTOFF, ""
    for k in range(len(joints)):
        runs = np.flatnonzero(steps >= k)
        if runs.size == 0:
            break
        tf, verts, rot = cl.placements(joints[k, runs])
        lb = cl.lower_bounds(verts, rot)  # (b, K, J), moving columns at start_time: unused
        lb[:, :, ~static_cols] = np.inf
        near = np.nonzero(lb < best)
        if near[0].size:
            for (_b, h, j), c in zip(zip(*near, strict=True), cl.contacts(tf, near), strict=True):
                if c.distance < best:
                    best, where = c.distance, f"{cl.names[h]}/{scene.obstacles[j].name}"
        if moving:
            best, where = _moving_clearance(
                cl, scene, moving, tf, verts, start_time + k * dt, (best, where)
            )
    return float(best), where


def _moving_clearance(
    cl: RobotClearance,
    scene: Scene,
    moving: list[int],
    tf: FloatArray,
    verts: FloatArray,
    t: float,
    best: tuple[float, str],
) -> tuple[float, str]:
    """``best`` (distance m, pair) lowered by the moving obstacles at time t: coal for the
    (run, hull) pairs whose bounding boxes come within the best so far (world hull vertices
    ``verts`` (b, K, V, 3), transforms ``tf`` (b, n+1, 4, 4))."""
    dist, where = best
    st = scene.obstacle_states(t)
    lo, hi = verts.min(axis=2), verts.max(axis=2)  # (b, K, 3)
    for j in moving:
        o = scene.obstacles[j]
        hull = o.hull.at(st.translations[j], st.rotations[j])
        w = hull.world_vertices
        gap = np.linalg.norm(
            np.maximum(np.maximum(w.min(axis=0) - hi, lo - w.max(axis=0)), 0.0), axis=2
        )  # (b, K): a lower bound of each pair's distance
        counted = cl.counted[:, j]
        for b, h in zip(*np.nonzero((gap < dist) & counted[None]), strict=True):
            pose = tf[b, cl.frames[h]]
            c = signed_distance(cl.hulls[h].at(pose[:3, 3], pose[:3, :3]), hull)
            if c.distance < dist:
                dist, where = c.distance, f"{cl.names[h]}/{o.name}"
    return dist, where


def render_arm_moving_report(metrics: dict[str, Any]) -> str:
    """The markdown table of :func:`compare_arm`'s numbers."""
    lines = [
        f"# Moving obstacles, arm: {metrics['scene']} ({metrics['robot']})",
        "",
        f"{metrics['starts']} random reachable starts above the shelf (free at t = 0), the "
        f"robot's task-space speed limit {metrics['speed_limit_m_s']:g} m/s, "
        f"{metrics['steps']} steps of {metrics['dt_s']:g} s; MuJoCo contacts of every link "
        "and the payload; clearance by coal at the obstacles' poses then "
        f"(≥ {1000 * CLEARANCE_CUTOFF:g} mm: nothing closer); tracker settings "
        f"{metrics.get('track') or 'as default'}.",
        "",
        "| scene | obstacle speed (m/s) | share of the limit | reached | runs with contacts "
        "| contacts (part/obstacle: runs) | min clearance (mm) | closest pair | median time (s) "
        "| p95 time (s) | runs guarded | wall (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in metrics["rows"]:
        med = "–" if r["median_time_s"] is None else f"{r['median_time_s']:.2f}"
        p95 = "–" if r["p95_time_s"] is None else f"{r['p95_time_s']:.2f}"
        pairs = ", ".join(f"{k}: {v}" for k, v in sorted(r["contacts"].items())) or "–"
        lines.append(
            f"| {r['scene']} | {r['obstacle_speed_m_s']:.3g} | {r['speed_share']:.2f} | "
            f"{r['reached']}/{r['runs']} | {r['collided']} | {pairs} | "
            f"{1000 * r['min_clearance_m']:.2f} | {r['min_clearance_pair'] or '–'} | {med} | "
            f"{p95} | {r['runs_guarded']} | {r['wall_time_s']:.0f} |"
        )
    return "\n".join(lines) + "\n"


def reproduce_arm_moving(
    scene: Scene | str,
    outdir: str | Path,
    model: str | Path | None = None,
    force: bool = False,
    progress: bool = True,
    robot: RobotModel | None = None,
    settings: ArmMovingSettings | None = None,
    **reproduce_overrides: Any,
) -> dict[str, Any]:
    """The arm experiment of a 3D scene with moving obstacles, into ``outdir``: the Lyapunov
    policy from ``model`` or trained by :func:`~lyapunov_policy.experiments.reproduce_arm.
    reproduce_arm` on the static part (into ``outdir/static``, with ``reproduce_overrides``:
    e.g. ``demos``; its own simulation cut to a few random starts, no animation), then
    :func:`compare_arm`. Returns the metrics (also in ``metrics_arm_moving.json``)."""
    from lyapunov_policy.arm.from_scene import robot_from_scene
    from lyapunov_policy.experiments.reproduce_arm import reproduce_arm

    s = settings or ArmMovingSettings()
    sc = load_scene(scene) if isinstance(scene, str) else scene
    if not sc.moving or sc.dimension != 3:
        raise SceneError(f"scene {sc.name!r} is not a 3D scene with moving obstacles")
    rb = robot_from_scene(sc) if robot is None else robot
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if model is None:
        overrides = {
            "methods": ("lyapunov",),
            "random_starts": 4,
            "perturb_runs": 2,
            "sim_grid": False,
            "animation": False,
            **reproduce_overrides,
        }
        if "lyapunov" not in overrides["methods"]:
            raise SettingsError(
                f"reproduce of a scene with moving obstacles runs the Lyapunov policy; methods "
                f"{tuple(overrides['methods'])} lack it"
            )
        static = static_part(sc)
        say(
            f"training on the static part of {sc.name!r} ({len(static.obstacles)} obstacles)",
            progress,
        )
        reproduce_arm(static, out / "static", force=force, progress=progress, robot=rb, **overrides)
        model = out / "static" / "lyapunov.lp"
    policy = load_policy(model)
    say(f"simulating {rb.name} among the moving obstacles of {sc.name!r}", progress)
    files = [out / "metrics_arm_moving.json", out / "report_arm_moving.md"]

    def write(metrics: dict[str, Any]) -> None:
        metrics |= {
            "model": str(model),
            "wall_time_s": time.perf_counter() - t0,
            "load_average": list(os.getloadavg()),
            "date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
        }
        write_text(files[0], json.dumps(jsonable(metrics), indent=2) + "\n")
        write_text(files[1], render_arm_moving_report(metrics))

    metrics = compare_arm(policy, sc, rb, s, progress, on_row=write)
    metrics["files"] = [str(f) for f in files]
    return metrics


__all__ = [
    "ARM_SPEED_SHARES",
    "CLEARANCE_CUTOFF",
    "MOVING_TRACK",
    "ArmMovingSettings",
    "compare_arm",
    "min_clearance",
    "render_arm_moving_report",
    "reproduce_arm_moving",
    "run_summary",
    "variants",
]
