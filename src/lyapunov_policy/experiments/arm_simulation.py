"""Simulated rollouts of :func:`~lyapunov_policy.experiments.reproduce_arm.reproduce_arm`.

:func:`simulate` drives the arm with every policy through damped least-squares IK, with and
without avoidance, and runs the perturbation test; :func:`animate` renders a frame and a GIF.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.arm.robot import RobotModel
from lyapunov_policy.avoidance.modulation import ModulatedPolicy
from lyapunov_policy.errors import SimulationError
from lyapunov_policy.experiments.stages import ArmReproduceSettings, say
from lyapunov_policy.files import atomic_path
from lyapunov_policy.policy import Policy
from lyapunov_policy.scene.scene import Scene

FloatArray = NDArray[np.float64]


def simulate(
    scene: Scene,
    robot: RobotModel,
    policies: dict[str, Policy],
    grid: FloatArray,
    random: FloatArray,
    modulation: dict[str, Any],
    s: ArmReproduceSettings,
    progress: bool,
) -> tuple[dict[str, Any], Any]:
    """Simulated rollouts: every method with avoidance from the grid and random starts, without
    avoidance from the random starts, and the perturbation test. Returns (records, the
    simulator, for rendering)."""
    from lyapunov_policy.arm.sim import simulator

    sim = simulator(robot, scene, s.backend)
    record: dict[str, Any] = {"backend": s.backend}
    rng = np.random.default_rng(s.seed + 1)
    idx = rng.choice(len(random), min(s.perturb_runs, len(random)), replace=False)
    angles = rng.random(len(idx)) * 2 * np.pi  # horizontal push directions
    pushes = s.perturbation * np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], 1)
    for method, policy in policies.items():
        modulated = ModulatedPolicy(policy, scene, **modulation)
        sets = [("random", random)] + ([("grid", grid)] if s.sim_grid else [])
        runs = _unpushed_runs(sim, method, policy, modulated, sets, progress)
        runs["perturbed"] = _pushed_runs(sim, method, modulated, random[idx], pushes, s, progress)
        record[method] = runs
    record["perturbed_starts"] = random[idx].tolist()
    record["pushes_m"] = pushes.tolist()
    return record, sim


def _unpushed_runs(
    sim: Any,
    method: str,
    policy: Policy,
    modulated: Policy,
    sets: list[tuple[str, FloatArray]],
    progress: bool,
) -> dict[str, Any]:
    """``avoid_<label>`` for each start set and ``no_avoid_random`` (the first set)."""
    from lyapunov_policy.arm.sim import track_batch

    runs: dict[str, Any] = {}
    for label, starts in sets:
        t = time.perf_counter()
        res = track_batch(sim, modulated, starts)
        runs[f"avoid_{label}"] = _track_record(res, starts)
        say(
            f"  sim {method}+avoid from {len(starts)} {label} starts: "
            f"{int(res.reached.sum())} reached, {int(res.collided.sum())} with contacts "
            f"({time.perf_counter() - t:.1f} s)",
            progress,
        )
    random = sets[0][1]
    res = track_batch(sim, policy, random)
    runs["no_avoid_random"] = _track_record(res, random)
    say(
        f"  sim {method} (no avoidance) from {len(random)} random starts: "
        f"{int(res.reached.sum())} reached, {int(res.collided.sum())} with contacts",
        progress,
    )
    return runs


def _pushed_runs(
    sim: Any,
    method: str,
    modulated: Policy,
    starts: FloatArray,
    pushes: FloatArray,
    s: ArmReproduceSettings,
    progress: bool,
) -> dict[str, Any]:
    """The perturbation test: ``modulated`` from ``starts``, pushed by ``pushes`` (n, 3) m."""
    from lyapunov_policy.arm.sim import track_batch

    res = track_batch(
        sim,
        modulated,
        starts,
        perturb_step=s.perturb_step,
        perturbations=pushes,
        free_pushes=True,
    )
    applied = res.pushes if res.pushes is not None else np.full((len(starts), 3), np.nan)
    say(
        f"  sim {method}+avoid pushed {100 * s.perturbation:.0f} cm at step "
        f"{s.perturb_step}: {int(res.reached.sum())}/{len(starts)} recovered, "
        f"{int(res.collided.sum())} with contacts",
        progress,
    )
    return _track_record(res, starts) | {
        "push_m": s.perturbation,
        "push_step": s.perturb_step,
        "pushed_runs": int(np.isfinite(applied[:, 0]).sum()),
        "pushes_applied_m": [row.tolist() if np.isfinite(row).all() else None for row in applied],
    }


def _track_record(res: Any, starts: FloatArray) -> dict[str, Any]:
    summary = res.summary()
    failed = np.flatnonzero(~res.reached | res.collided)
    return summary | {
        "reached_fraction": float(res.reached.mean()) if len(res) else 0.0,
        "failures": [
            {
                "start": starts[i].tolist(),
                "reached": bool(res.reached[i]),
                "final": res.payload[res.steps[i], i].tolist(),
                "contacts": sorted(
                    {(c.robot_part, c.obstacle) for c in res.contacts[i] if c.distance <= 0}
                ),
            }
            for i in failed[:20]
        ],
    }


def animation_start(
    sim_record: dict[str, Any], lead: str, random: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """(start (3,), push (3,)) of the animated run: the first pushed run of method ``lead``,
    else an unpushed run from the first random start."""
    applied = sim_record[lead]["perturbed"]["pushes_applied_m"]
    first = next((k for k, a in enumerate(applied) if a is not None), None)
    if first is None:  # no run could be pushed: animate an unpushed run
        return random[0], np.zeros(3)
    return np.asarray(sim_record["perturbed_starts"][first]), np.asarray(applied[first])


def animate(
    sim: Any,
    policy: Policy,
    scene: Scene,
    start: FloatArray,
    push: FloatArray,
    out: Path,
    s: ArmReproduceSettings,
    modulation: dict[str, Any],
) -> tuple[list[Path], str]:
    """A rendered frame (PNG) and a GIF of the Lyapunov policy with avoidance, pushed mid-way;
    returns (files, "" or why rendering was skipped)."""
    from PIL import Image

    from lyapunov_policy.arm.sim import render_rollout, track

    res = track(
        sim,
        ModulatedPolicy(policy, scene, **modulation),
        start,
        perturb_step=s.perturb_step,
        perturbation=tuple(float(v) for v in push),
    )
    try:
        frames = render_rollout(
            sim, res, [out / "animation.gif", out / "animation.mp4"], frames=s.frames
        )
    except SimulationError as exc:
        return [], str(exc)
    with atomic_path(out / "frame.png", suffix=".png") as tmp:
        Image.fromarray(frames[len(frames) // 2]).save(tmp, format="PNG")
    return [out / "frame.png", out / "animation.gif", out / "animation.mp4"], ""


__all__ = ["animate", "animation_start", "simulate"]
