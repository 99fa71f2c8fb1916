"""``reproduce_arm(scene, outdir)``: the paper's Experiments 2-3 (Meca500 shelf task) end to end.

Stages (each timed, each printed as it runs):

1. demonstrations — joint-space trajectory optimization of the arm from every start of the
   scene's grid that the arm reaches (:func:`~lyapunov_policy.arm.trajopt.collect_arm`); the
   payload's task-space positions and velocities are the demonstrations, the joint trajectories
   travel with them in ``demos.npz`` (reused when it exists and was made for the same scene
   text and start count);
2. split into training and validation trajectories (seeded, by whole trajectories);
3. the Lyapunov policy and SEDS trained on the training trajectories in task space (reused
   when ``state.json`` says they were trained on the same data with the same settings);
4. task-space evaluation of both, with and without obstacle avoidance of the payload
   (:func:`~lyapunov_policy.evaluation.evaluate.evaluate`: convergence, clearance, Lyapunov
   conditions,
   unit-vector MSE);
5. simulation (MuJoCo by default): each policy drives the arm through damped least-squares IK
   (:func:`~lyapunov_policy.arm.sim.track_batch`) from every grid start and from ``random_starts``
   random reachable starts above the shelf; the simulator's own collision detection reports
   contacts of the payload *and of every link* with the shelf, the table and the base; the
   perturbation test pushes the payload by ``perturbation`` m mid-rollout;
6. figures (3D rollouts of both methods with and without avoidance, V normalised along
   demonstrations and rollouts, the unit-vector MSE box plot over this scene and any
   ``mse_from`` scenes, a rendered frame and an animation), ``metrics.json`` and ``report.md``.

``force=True`` redoes every stage. Every file is written atomically.
"""

from __future__ import annotations

import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy._version import __version__
from lyapunov_policy.arm.robot import RobotModel, meca500
from lyapunov_policy.demos.dataset import Demonstrations, load_demonstrations
from lyapunov_policy.errors import LyapunovPolicyError, SceneError
from lyapunov_policy.evaluation.evaluate import EvaluateSettings, Evaluation
from lyapunov_policy.experiments.reproduce import (
    LYAPUNOV_DEFAULTS,
    METHODS,
    ReproduceResult,
    ReproduceSettings,
    _load_state,
    _say,
    evaluate_methods,
    mse_and_value_figures,
    train_methods,
    write_results,
)
from lyapunov_policy.files import atomic_path
from lyapunov_policy.policy import Policy
from lyapunov_policy.scene.scene import Scene, load_scene

FloatArray = NDArray[np.float64]

#: Task-space evaluation defaults for the arm scenes: the dense 3D grid is subsampled (3D
#: modulated rollouts of ~11k starts would dominate the run; 2000 give the rates to ±1%).
ARM_EVALUATION_DEFAULTS: dict[str, Any] = {"max_grid_starts": 2000}
#: Lyapunov training defaults for the arm scenes (under ``lyapunov`` overrides, over
#: reproduce's LYAPUNOV_DEFAULTS): the guide condition, as for LASA. Without it the shelf's V
#: had a spurious minimum just outside the workspace, above the back of the shelf, that held
#: 77 of the 2000 dense task-space starts (3.8%); with it none (median unit-vector MSE 1.8e-4
#: -> 1.9e-3, SEDS 5.7e-3; BENCHMARKS.md).
ARM_LYAPUNOV_DEFAULTS: dict[str, Any] = {"guide_points": 256}


@dataclass(frozen=True)
class ArmReproduceSettings:
    """Settings of :func:`reproduce_arm` (keyword overrides; unknown keys raise)."""

    demos: int | None = None  # at most this many grid starts are planned (evenly spread); None: all
    validation_fraction: float = 0.2  # share of trajectories held out for validation
    seed: int = 0  # split, training, random starts and evaluation seed
    workers: int | None = None  # trajectory-optimization processes; None: all CPUs
    device: str = "cpu"  # torch device for the Lyapunov network ("cpu" or "cuda")
    methods: tuple[str, ...] = METHODS  # which learners to run
    lyapunov: dict[str, Any] = field(default_factory=dict)  # fit_lyapunov overrides
    seds: dict[str, Any] = field(default_factory=dict)  # fit_seds overrides
    collect: dict[str, Any] = field(default_factory=dict)  # ArmTrajOptSettings overrides
    evaluation: dict[str, Any] = field(default_factory=dict)  # EvaluateSettings overrides
    # ModulationSettings overrides; without "influence" the modulation fades out over 10% of
    # the scene size, as in reproduce()
    modulation: dict[str, Any] = field(default_factory=dict)
    backend: str = "mujoco"  # simulator: "mujoco" or "pybullet"
    sim_grid: bool = True  # simulate from every grid start (else only the random ones)
    random_starts: int = 200  # random reachable starts above the shelf for the simulation
    perturbation: float = 0.05  # m, size of the mid-rollout push of the perturbation test
    perturb_runs: int = 20  # runs of the perturbation test (random starts)
    perturb_step: int = 30  # control step at which the payload is pushed
    animation: bool = True  # render a frame and a GIF (needs a headless GL context)
    frames: int = 40  # frames of the animation
    mse_from: tuple[str, ...] = ()  # other reproduce outdirs (or unit_mse.npz) for the box plot


def random_shelf_starts(
    scene: Scene, robot: RobotModel, n: int, seed: int = 0, max_tries: int = 50
) -> FloatArray:
    """``n`` uniformly random starts (n, 3) above every obstacle of the arm scene, inside the
    limits, free, reachable by IK with the payload held and every link d_safe clear (the
    conditions of the grid starts, :func:`~lyapunov_policy.arm.trajopt.reachable_starts`)."""
    from lyapunov_policy.arm.robot import IKSettings, solve_ik
    from lyapunov_policy.arm.sim import robot_clearance
    from lyapunov_policy.arm.trajopt import top_height

    rng = np.random.default_rng(seed)
    lo = scene.lower.copy()
    lo[2] = max(lo[2], top_height(scene))
    hi = scene.upper
    if np.any(lo >= hi):
        raise SceneError(f"scene {scene.name!r}: no room above the obstacles for random starts")
    found: list[FloatArray] = []
    for _ in range(max_tries):
        if sum(len(f) for f in found) >= n:
            break
        x = lo + rng.random((4 * n, 3)) * (hi - lo)
        x = x[scene.is_free(x)]
        if len(x) == 0:
            continue
        res = solve_ik(robot, x, settings=IKSettings(free_yaw=False))
        x, q = x[res.success], res.q[res.success]
        if len(x):
            ok = robot_clearance(robot, scene, q).min(axis=(1, 2)) >= scene.safety_distance
            found.append(x[ok])
    xs = np.vstack(found) if found else np.zeros((0, 3))
    if len(xs) < n:
        raise SceneError(
            f"scene {scene.name!r}: found only {len(xs)} of {n} reachable random starts"
        )
    return xs[:n]


def _demonstrations(
    scene: Scene,
    robot: RobotModel,
    grid: FloatArray,
    out: Path,
    s: ArmReproduceSettings,
    force: bool,
    progress: bool,
) -> tuple[Demonstrations, dict[str, Any]]:
    from lyapunov_policy.arm.collect import collect_arm
    from lyapunov_policy.arm.trajopt import save_arm_demonstrations
    from lyapunov_policy.demos.collect import select_starts

    path = out / "demos.npz"
    planned = select_starts(scene, grid, s.demos)
    if path.is_file() and not force:
        try:
            demos = load_demonstrations(path)
        except LyapunovPolicyError as exc:
            _say(f"{path} is unreadable ({exc}); collecting again", progress)
        else:
            meta = demos.metadata.get("collection", {})
            if demos.scene.strip() == scene.source.strip() and meta.get("starts") == len(planned):
                _say(f"reusing {path} ({demos.n_trajectories} demonstrations)", progress)
                return demos, {**meta, "reused": True}
            _say(f"{path} was made for another scene or start count; collecting again", progress)
    workers = s.workers
    if workers is None:
        import os

        workers = os.cpu_count() or 1
    _say(
        f"collecting {len(planned)} joint-space demonstrations for {scene.name!r} on "
        f"{workers} workers",
        progress,
    )
    col = collect_arm(scene, robot, planned, workers=workers, **s.collect)
    if col.demonstrations is None:
        raise LyapunovPolicyError(
            f"scene {scene.name!r}: none of the {len(planned)} arm trajectory optimizations "
            f"succeeded (first failure: {col.results[0].verification.message})"
        )
    fails = [r for r in col.results if not r.success]
    meta = {
        "starts": len(planned),
        "succeeded": col.n_success,
        "failed": len(fails),
        "failure_messages": sorted({r.verification.message or r.status for r in fails})[:10],
        "wall_time_s": col.wall_time,
        "workers": col.workers,
        "median_solve_s": float(np.median([r.solve_time for r in col.results])),
        "min_clearance_m": float(
            min(r.verification.min_distance for r in col.results if r.success)
        ),
    }
    demos = col.demonstrations
    demos.metadata["collection"] = meta
    save_arm_demonstrations(path, demos, col.joints)
    _say(
        f"  {col.n_success}/{len(planned)} verified demonstrations in {col.wall_time:.1f} s",
        progress,
    )
    return demos, {**meta, "reused": False}


def _sim_runs(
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
    from lyapunov_policy.arm.sim import simulator, track_batch
    from lyapunov_policy.avoidance.modulation import ModulatedPolicy

    sim = simulator(robot, scene, s.backend)
    record: dict[str, Any] = {"backend": s.backend}
    rng = np.random.default_rng(s.seed + 1)
    idx = rng.choice(len(random), min(s.perturb_runs, len(random)), replace=False)
    angles = rng.random(len(idx)) * 2 * np.pi  # horizontal push directions
    pushes = s.perturbation * np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], 1)
    for method, policy in policies.items():
        modulated = ModulatedPolicy(policy, scene, **modulation)
        runs: dict[str, Any] = {}
        sets = [("random", random)] + ([("grid", grid)] if s.sim_grid else [])
        for label, starts in sets:
            t = time.perf_counter()
            res = track_batch(sim, modulated, starts)
            runs[f"avoid_{label}"] = _track_record(res, starts)
            _say(
                f"  sim {method}+avoid from {len(starts)} {label} starts: "
                f"{int(res.reached.sum())} reached, {int(res.collided.sum())} with contacts "
                f"({time.perf_counter() - t:.1f} s)",
                progress,
            )
        res = track_batch(sim, policy, random)
        runs["no_avoid_random"] = _track_record(res, random)
        _say(
            f"  sim {method} (no avoidance) from {len(random)} random starts: "
            f"{int(res.reached.sum())} reached, {int(res.collided.sum())} with contacts",
            progress,
        )
        res = track_batch(
            sim,
            modulated,
            random[idx],
            perturb_step=s.perturb_step,
            perturbations=pushes,
            free_pushes=True,
        )
        applied = res.pushes if res.pushes is not None else np.full((len(idx), 3), np.nan)
        runs["perturbed"] = _track_record(res, random[idx]) | {
            "push_m": s.perturbation,
            "push_step": s.perturb_step,
            "pushed_runs": int(np.isfinite(applied[:, 0]).sum()),
            "pushes_applied_m": [
                row.tolist() if np.isfinite(row).all() else None for row in applied
            ],
        }
        _say(
            f"  sim {method}+avoid pushed {100 * s.perturbation:.0f} cm at step "
            f"{s.perturb_step}: {int(res.reached.sum())}/{len(idx)} recovered, "
            f"{int(res.collided.sum())} with contacts",
            progress,
        )
        record[method] = runs
    record["perturbed_starts"] = random[idx].tolist()
    record["pushes_m"] = pushes.tolist()
    return record, sim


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


def _animation(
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

    from lyapunov_policy.arm.sim import SimulationError, render_rollout, track
    from lyapunov_policy.avoidance.modulation import ModulatedPolicy

    res = track(
        sim,
        ModulatedPolicy(policy, scene, **modulation),
        start,
        perturb_step=s.perturb_step,
        perturbation=tuple(float(v) for v in push),
    )
    try:
        frames = render_rollout(sim, res, out / "animation.gif", frames=s.frames)
    except SimulationError as exc:
        return [], str(exc)
    with atomic_path(out / "frame.png", suffix=".png") as tmp:
        Image.fromarray(frames[len(frames) // 2]).save(tmp, format="PNG")
    return [out / "frame.png", out / "animation.gif"], ""


def reproduce_arm(
    scene: Scene | str = "shelf",
    outdir: str | Path = "shelf_out",
    force: bool = False,
    progress: bool = True,
    robot: RobotModel | None = None,
    settings: ArmReproduceSettings | None = None,
    **overrides: Any,
) -> ReproduceResult:
    """Run the whole arm experiment for ``scene`` (default the built-in ``shelf``) with
    ``robot`` (default :func:`~lyapunov_policy.arm.robot.meca500`) and write it to ``outdir``."""
    from lyapunov_policy.arm.trajopt import reachable_starts
    from lyapunov_policy.settings import build_settings

    t_all = time.perf_counter()
    s = build_settings(ArmReproduceSettings, settings, **overrides)
    for m in s.methods:
        if m not in METHODS:
            raise LyapunovPolicyError(f"unknown method {m!r} (choose from {', '.join(METHODS)})")
    if not s.methods:
        raise LyapunovPolicyError("methods is empty: name at least one of lyapunov, seds")
    sc = load_scene(scene) if isinstance(scene, str) else scene
    if sc.dimension != 3:
        raise SceneError(f"reproduce_arm needs a 3D arm scene; {sc.name!r} is {sc.dimension}D")
    rb = meca500() if robot is None else robot
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    times: dict[str, float] = {}
    state = {} if force else _load_state(out)

    t = time.perf_counter()
    grid = reachable_starts(sc, rb)[0]
    if len(grid) == 0:
        raise SceneError(f"scene {sc.name!r}: no grid start is reachable by {rb.name!r}")
    demos, collection = _demonstrations(sc, rb, grid, out, s, force, progress)
    times["demonstrations_s"] = time.perf_counter() - t
    train_demos, val_demos = demos.split(s.validation_fraction, seed=s.seed)
    _say(
        f"{demos.n_trajectories} demonstrations: {train_demos.n_trajectories} for training, "
        f"{val_demos.n_trajectories} for validation",
        progress,
    )

    lyapunov = {**ARM_LYAPUNOV_DEFAULTS, **s.lyapunov}
    rs = ReproduceSettings(
        seed=s.seed, device=s.device, methods=s.methods, lyapunov=lyapunov, seds=s.seds
    )
    policies, models = train_methods(demos, train_demos, out, rs, state, force, progress, times)

    ev_settings = EvaluateSettings(**{"seed": s.seed, **ARM_EVALUATION_DEFAULTS, **s.evaluation})
    modulation = {"influence": 0.1 * sc.scale, **s.modulation}
    _say("evaluating in task space (the payload alone)", progress)
    evaluations = evaluate_methods(
        sc, policies, val_demos, ev_settings, modulation, times, progress
    )

    t = time.perf_counter()
    random = random_shelf_starts(sc, rb, s.random_starts, seed=s.seed)
    _say(
        f"simulating ({s.backend}): {len(grid) if s.sim_grid else 0} grid and {len(random)} "
        "random starts",
        progress,
    )
    sim_record, sim = _sim_runs(sc, rb, policies, grid, random, modulation, s, progress)
    times["simulation_s"] = time.perf_counter() - t

    t = time.perf_counter()
    files = [out / "demos.npz", *(out / f"{m}.lp" for m in policies)]
    files += _figures(sc, val_demos, policies, evaluations, out, s)
    render_note = "off"
    if s.animation:
        lead = "lyapunov" if "lyapunov" in policies else next(iter(policies))
        applied = sim_record[lead]["perturbed"]["pushes_applied_m"]
        first = next((k for k, a in enumerate(applied) if a is not None), None)
        if first is None:  # no run could be pushed: animate an unpushed run
            start, push = random[0], np.zeros(3)
        else:
            start, push = sim_record["perturbed_starts"][first], np.asarray(applied[first])
        anim, why = _animation(sim, policies[lead], sc, np.asarray(start), push, out, s, modulation)
        files += anim
        render_note = why or "frame.png, animation.gif"
        if why:
            _say(f"WARNING: no rendering: {why}", True)
    sim.close()
    times["figures_s"] = time.perf_counter() - t
    times["total_s"] = time.perf_counter() - t_all

    metrics: dict[str, Any] = {
        "scene": sc.name,
        "robot": rb.name,
        "library_version": __version__,
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "machine": f"{platform.machine()}, Python {platform.python_version()}",
        "demonstrations": {
            "grid_starts": len(grid),
            "trajectories": demos.n_trajectories,
            "training": train_demos.n_trajectories,
            "validation": val_demos.n_trajectories,
            "collection": collection,
        },
        "models": models,
        "results": {label: ev.as_dict() for label, ev in evaluations.items()},
        "simulation": sim_record,
        "rendering": render_note,
        "wall_times_s": times,
        "settings": {
            "validation_fraction": s.validation_fraction,
            "seed": s.seed,
            "device": s.device,
            "lyapunov": {**LYAPUNOV_DEFAULTS, **lyapunov},
            "seds": s.seds,
            "collect": s.collect,
            "evaluation": ev_settings.__dict__,
            "modulation": modulation,
            "backend": s.backend,
            "random_starts": s.random_starts,
            "perturbation_m": s.perturbation,
            "perturb_runs": s.perturb_runs,
            "perturb_step": s.perturb_step,
        },
    }
    return write_results(out, sc, metrics, evaluations, files, render_arm_report, progress)


def _figures(
    scene: Scene,
    val_demos: Demonstrations,
    policies: dict[str, Policy],
    evaluations: dict[str, Evaluation],
    out: Path,
    s: ArmReproduceSettings,
) -> list[Path]:
    from lyapunov_policy.plotting.scene import save_figure
    from lyapunov_policy.plotting.scene3d import plot_paths_3d

    files: list[Path] = []
    panels: dict[str, list[FloatArray]] = {}
    for method in policies:
        for label, name in ((method, "without avoidance"), (f"{method}+avoid", "with avoidance")):
            ro = evaluations[label].rollouts["validation"]
            paths = []
            if ro.positions is not None:
                for b in range(len(ro)):
                    end = ro.reached_step[b] if ro.reached_step[b] >= 0 else ro.steps
                    paths.append(ro.positions[b, : end + 1])
            panels[f"{method} {name}"] = paths
    fig, _ = plot_paths_3d(scene, panels, title=f"{scene.name}: rollouts from validation starts")
    save_figure(fig, str(out / "rollouts_3d.png"))
    files.append(out / "rollouts_3d.png")

    demo_paths = [val_demos.trajectory(k)[0] for k in range(val_demos.n_trajectories)]
    fig, _ = plot_paths_3d(scene, {"validation demonstrations": demo_paths})
    save_figure(fig, str(out / "demos_3d.png"))
    files.append(out / "demos_3d.png")

    return files + mse_and_value_figures(scene, val_demos, policies, evaluations, out, s.mse_from)


def _pct(x: float) -> str:
    return f"{100 * x:.1f}%"


def render_arm_report(scene: Scene, metrics: dict[str, Any], files: list[str]) -> str:
    """``report.md`` of :func:`reproduce_arm` from its ``metrics``."""
    d = metrics["demonstrations"]
    col = d["collection"]
    sim = metrics["simulation"]
    times = metrics["wall_times_s"]
    lines = [
        f"# {scene.name}: Meca500 experiment ({metrics['robot']})",
        "",
        f"{metrics['date']} · lyapunov-policy {metrics['library_version']} · {metrics['machine']}"
        f" · total {times['total_s'] / 60:.1f} min",
        "",
        "## Demonstrations",
        "",
        f"{col['succeeded']}/{col['starts']} joint-space trajectory optimizations verified "
        f"(grid of {d['grid_starts']} reachable starts), collected in "
        f"{col['wall_time_s']:.0f} s on {col['workers']} workers"
        + (" (reused)" if col.get("reused") else "")
        + f"; {d['training']} for training, {d['validation']} for validation. Smallest "
        f"verified clearance of any link or the payload: {1000 * col['min_clearance_m']:.1f} mm.",
        "",
        "## Models",
        "",
        "| method | status | training time |",
        "|---|---|---|",
    ]
    for m, rec in metrics["models"].items():
        lines.append(
            f"| {m} | {rec['status']} | {rec['wall_time_s']:.1f} s"
            + (" (reused)" if rec.get("reused") else "")
            + " |"
        )
    lines += [
        "",
        "## Task space (payload only, library signed distances)",
        "",
        "| variant | validation reached | grid reached | grid collided (sd < 0) | "
        "Lyapunov conditions (val. pairs) | median unit MSE |",
        "|---|---|---|---|---|---|",
    ]
    for label, r in metrics["results"].items():
        cg, cv = r["convergence"]["grid"], r["convergence"]["validation_starts"]
        coll = r["collisions"]["grid"]
        lines.append(
            f"| {label} | {_pct(cv['fraction'])} of {cv['runs']} | "
            f"{_pct(cg['fraction'])} of {cg['runs']} | "
            f"{_pct(coll['fraction_below_0'])} | "
            f"{_pct(r['lyapunov']['validation_pairs']['both_fraction'])} | "
            f"{r['prediction']['median']:.3g} |"
        )
    lines += [
        "",
        f"## Simulation ({sim['backend']}, contacts of the payload and every link)",
        "",
        "| method | starts | runs | reached | runs with contacts | contacts by part | "
        "runs the link guard acted in | max yaw (°) | max tracking error (mm) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for m in metrics["models"]:
        for key, name in (
            ("avoid_grid", "grid, avoidance"),
            ("avoid_random", "random, avoidance"),
            ("no_avoid_random", "random, no avoidance"),
            ("perturbed", "random, avoidance, pushed"),
        ):
            r = sim[m].get(key)
            if r is None:
                continue
            parts = ", ".join(f"{k}: {v}" for k, v in sorted(r["contacts_by_part"].items()))
            lines.append(
                f"| {m} | {name} | {r['runs']} | {r['reached']} ({_pct(r['reached_fraction'])}) | "
                f"{r['collided']} | {parts or '–'} | {r.get('runs_guarded', '–')} | "
                f"{r.get('max_yaw_deg', 0.0):.1f} | {1e3 * r['max_tracking_error_m']:.2f} |"
            )
    s = metrics["settings"]
    lines += [
        "",
        f"Pushes: {100 * s['perturbation_m']:.0f} cm, horizontal, random direction (turned "
        f"in 45° steps where it would shove the payload into an obstacle or out of the limits), "
        f"at step {s['perturb_step']} ({s['perturb_runs']} runs). Rendering: "
        f"{metrics['rendering']}.",
        "",
        "## Wall times",
        "",
        "| stage | s |",
        "|---|---|",
        *(f"| {k.removesuffix('_s')} | {v:.1f} |" for k, v in times.items()),
        "",
        "## Files",
        "",
        *(f"- `{f}`" for f in files),
        "",
    ]
    return "\n".join(lines)


__all__ = [
    "ARM_EVALUATION_DEFAULTS",
    "ARM_LYAPUNOV_DEFAULTS",
    "ArmReproduceSettings",
    "random_shelf_starts",
    "render_arm_report",
    "reproduce_arm",
]
