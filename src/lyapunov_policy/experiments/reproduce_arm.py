"""``reproduce_arm(scene, outdir)``: the paper's Experiments 2-3 (the shelf task) end to end, with
the Meca500 or the arm a scene names (``[robot] urdf``, e.g. the Panda of ``panda-shelf``).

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
   (:func:`~lyapunov_policy.arm.sim.track_batch`) from every grid start (with ``demos``: only
   the starts planned for the demonstrations) and from ``random_starts`` random reachable starts
   above the shelf; the simulator's own collision detection reports
   contacts of the payload *and of every link* with the shelf, the table and the base; the
   perturbation test pushes the payload by ``perturbation`` m mid-rollout;
6. figures (3D rollouts of both methods with and without avoidance, V normalised along
   demonstrations and rollouts, the unit-vector MSE box plot over this scene and any
   ``mse_from`` scenes, a rendered frame and an animation), ``metrics.json`` and ``report.md``.

``demos=N`` shrinks the whole run, not only the collection: N grid starts are planned, the
simulation starts from those N (not from every grid start) and the task-space evaluation's dense
grid is subsampled to at most ``10 N`` starts (unless ``evaluation`` sets ``max_grid_starts``),
so ``reproduce shelf --demos 60 --random-starts 10`` is a quick look of minutes.

``force=True`` redoes every stage. Every file is written atomically, and ``state.json``
records each stage as it finishes, as in :func:`~.reproduce.reproduce`.
"""

from __future__ import annotations

import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy._version import __version__
from lyapunov_policy.arm.from_scene import robot_from_scene
from lyapunov_policy.arm.robot import RobotModel
from lyapunov_policy.demos.dataset import Demonstrations, load_demonstrations
from lyapunov_policy.errors import LyapunovPolicyError, SceneError
from lyapunov_policy.evaluation.evaluate import EvaluateSettings, Evaluation
from lyapunov_policy.experiments.arm_report import render_arm_report
from lyapunov_policy.experiments.arm_simulation import animate, animation_start, simulate
from lyapunov_policy.experiments.figures import mse_and_value_figures
from lyapunov_policy.experiments.guarantees import arm_guarantees_stage
from lyapunov_policy.experiments.stages import (
    LYAPUNOV_DEFAULTS,
    ArmReproduceSettings,
    ReproduceResult,
    ReproduceSettings,
    check_methods,
    demos_fingerprint,
    evaluate_methods,
    load_state,
    save_state,
    say,
    state_recorder,
    train_methods,
    write_results,
)
from lyapunov_policy.policy import Policy
from lyapunov_policy.scene.scene import Scene, load_scene
from lyapunov_policy.settings import build_settings

FloatArray = NDArray[np.float64]

#: Task-space evaluation defaults for the arm scenes: the dense 3D grid is subsampled (3D
#: modulated rollouts of ~11k starts would dominate the run; 2000 give the rates to ±1%).
ARM_EVALUATION_DEFAULTS: dict[str, Any] = {"max_grid_starts": 2000}
#: With ``demos=N``, the task-space evaluation uses at most this many dense starts per
#: planned demonstration (a quick look stays quick; ``evaluation`` overrides it).
EVALUATION_STARTS_PER_DEMO = 10
#: Lyapunov training defaults for the arm scenes (under ``lyapunov`` overrides, over
#: reproduce's LYAPUNOV_DEFAULTS): the guide condition, as for LASA. Without it the shelf's V
#: had a spurious minimum just outside the workspace, above the back of the shelf, that held
#: 77 of the 2000 dense task-space starts (3.8%); with it none (median unit-vector MSE 1.8e-4
#: -> 1.9e-3, SEDS 5.7e-3; BENCHMARKS.md).
ARM_LYAPUNOV_DEFAULTS: dict[str, Any] = {"guide_points": 256}


def reproduce_arm(
    scene: Scene | str = "shelf",
    outdir: str | Path = "shelf_out",
    force: bool = False,
    progress: bool = True,
    robot: RobotModel | None = None,
    settings: ArmReproduceSettings | None = None,
    guarantees: bool = False,
    **overrides: Any,
) -> ReproduceResult:
    """Run the whole arm experiment for ``scene`` (default the built-in ``shelf``) with
    ``robot`` (default :func:`~lyapunov_policy.arm.from_scene.robot_from_scene`: the scene's
    ``[robot] urdf`` arm, else the Meca500) and write it to ``outdir``.

    ``overrides`` are :class:`ArmReproduceSettings` fields (a bad one raises
    :class:`~lyapunov_policy.errors.SettingsError`); a scene that is not 3D, or where the
    robot reaches no grid start, raises :class:`~lyapunov_policy.errors.SceneError`.
    ``guarantees``: refine and certify the trained Lyapunov policy, evaluate the refined one
    (:func:`~lyapunov_policy.experiments.guarantees.run_arm_guarantees`).
    """
    t_all = time.perf_counter()
    s, lyapunov, ev_settings, sc, rb = _setup(scene, robot, settings, overrides)
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    times: dict[str, float] = {}
    state = {} if force else load_state(out)
    state.update(finished=[], evaluations={})  # this run's stages

    t = time.perf_counter()
    grid, planned, demos, collection = _collection_stage(sc, rb, out, s, force, progress)
    times["demonstrations_s"] = time.perf_counter() - t
    state["demos"] = demos_fingerprint(demos)
    save_state(out, state, "demonstrations")
    train_demos, val_demos = demos.split(s.validation_fraction, seed=s.seed)
    say(
        f"{demos.n_trajectories} demonstrations: {train_demos.n_trajectories} for training, "
        f"{val_demos.n_trajectories} for validation",
        progress,
    )

    rs = ReproduceSettings(
        seed=s.seed, device=s.device, methods=s.methods, lyapunov=lyapunov, seds=s.seds
    )
    policies, models = train_methods(demos, train_demos, out, rs, state, force, progress, times)
    g, g_files = arm_guarantees_stage(guarantees, sc, policies, train_demos, out, progress, s.seed)

    modulation = {"influence": 0.1 * sc.scale, **s.modulation}
    say("evaluating in task space (the payload alone)", progress)
    evaluations = evaluate_methods(
        sc, policies, val_demos, ev_settings, modulation, times, progress,
        state_recorder(out, state),
    )  # fmt: skip

    t = time.perf_counter()
    random, sim_record, sim = _simulation(sc, rb, policies, planned, modulation, s, progress)
    times["simulation_s"] = time.perf_counter() - t

    t = time.perf_counter()
    files = [out / "demos.npz", *(out / f"{m}.lp" for m in policies), *g_files]
    files += _figures(sc, val_demos, policies, evaluations, out, s)
    anim, render_note = _render(sim, sim_record, random, policies, sc, out, s, modulation)
    files += anim
    sim.close()
    times["figures_s"] = time.perf_counter() - t
    times["total_s"] = time.perf_counter() - t_all

    metrics = _metrics(sc, rb, grid, (demos, train_demos, val_demos), collection, models)
    metrics["demonstrations"]["planned_starts"] = len(planned)
    metrics |= {
        "results": {label: ev.as_dict() for label, ev in evaluations.items()},
        "simulation": sim_record,
        "rendering": render_note,
        "wall_times_s": times,
        "settings": _settings_record(s, lyapunov, ev_settings, modulation),
    }
    metrics |= {"guarantees": g} if g is not None else {}
    return write_results(out, sc, metrics, evaluations, files, render_arm_report, progress)


def _collection_stage(
    sc: Scene,
    rb: RobotModel,
    out: Path,
    s: ArmReproduceSettings,
    force: bool,
    progress: bool,
) -> tuple[FloatArray, FloatArray, Demonstrations, dict[str, Any]]:
    """The reachable start grid, the starts planned from, and their demonstrations (reused
    from ``out`` when they match): ``(grid, planned, demos, collection record)``."""
    from lyapunov_policy.arm.trajopt import reachable_starts
    from lyapunov_policy.demos.collect import select_starts

    grid = reachable_starts(sc, rb)[0]
    if len(grid) == 0:
        raise SceneError(f"scene {sc.name!r}: no grid start is reachable by {rb.name!r}")
    planned = select_starts(sc, grid, s.demos)  # (N, 3): every grid start unless demos=N
    demos, collection = _demonstrations(sc, rb, planned, out, s, force, progress)
    return grid, planned, demos, collection


def _setup(
    scene: Scene | str,
    robot: RobotModel | None,
    settings: ArmReproduceSettings | None,
    overrides: dict[str, Any],
) -> tuple[ArmReproduceSettings, dict[str, Any], EvaluateSettings, Scene, RobotModel]:
    """The checked settings (all before any work), the scene and the robot of a run."""
    s = build_settings(ArmReproduceSettings, settings, **overrides)
    lyapunov = {**ARM_LYAPUNOV_DEFAULTS, **s.lyapunov}
    check_methods({**LYAPUNOV_DEFAULTS, **lyapunov}, s.seds)
    ev_settings = EvaluateSettings(**{"seed": s.seed, **_evaluation_defaults(s), **s.evaluation})
    sc = load_scene(scene) if isinstance(scene, str) else scene
    if sc.dimension != 3:
        raise SceneError(f"reproduce_arm needs a 3D arm scene; {sc.name!r} is {sc.dimension}D")
    return s, lyapunov, ev_settings, sc, robot_from_scene(sc) if robot is None else robot


def _evaluation_defaults(s: ArmReproduceSettings) -> dict[str, Any]:
    """:data:`ARM_EVALUATION_DEFAULTS`, the dense grid cut to
    :data:`EVALUATION_STARTS_PER_DEMO` starts per demonstration when ``s.demos`` is set."""
    if s.demos is None:
        return dict(ARM_EVALUATION_DEFAULTS)
    most = min(ARM_EVALUATION_DEFAULTS["max_grid_starts"], EVALUATION_STARTS_PER_DEMO * s.demos)
    return {**ARM_EVALUATION_DEFAULTS, "max_grid_starts": most}


def random_shelf_starts(
    scene: Scene, robot: RobotModel, n: int, seed: int = 0, max_tries: int = 50
) -> FloatArray:
    """``n`` uniformly random starts (n, 3) above every obstacle of the arm scene, inside the
    limits, free, reachable by IK with the payload held and every link d_safe clear (the
    conditions of the grid starts, :func:`~lyapunov_policy.arm.trajopt.reachable_starts`)."""
    from lyapunov_policy.arm.clearance import robot_clearance
    from lyapunov_policy.arm.ik import IKSettings, solve_ik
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
    planned: FloatArray,
    out: Path,
    s: ArmReproduceSettings,
    force: bool,
    progress: bool,
) -> tuple[Demonstrations, dict[str, Any]]:
    """The demonstrations from the ``planned`` starts (N, 3), reused from ``OUTDIR/demos.npz``
    when it was made for the same scene and start count."""
    from lyapunov_policy.arm.collect import collect_arm
    from lyapunov_policy.arm.trajopt import save_arm_demonstrations

    path = out / "demos.npz"
    if path.is_file() and not force:
        try:
            demos = load_demonstrations(path)
        except LyapunovPolicyError as exc:
            say(f"{path} is unreadable ({exc}); collecting again", progress)
        else:
            meta = demos.metadata.get("collection", {})
            if demos.scene.strip() == scene.source.strip() and meta.get("starts") == len(planned):
                say(f"reusing {path} ({demos.n_trajectories} demonstrations)", progress)
                return demos, {**meta, "reused": True}
            say(f"{path} was made for another scene or start count; collecting again", progress)
    workers = s.workers
    if workers is None:
        import os

        workers = os.cpu_count() or 1
    say(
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
    say(
        f"  {col.n_success}/{len(planned)} verified demonstrations in {col.wall_time:.1f} s",
        progress,
    )
    return demos, {**meta, "reused": False}


def _simulation(
    scene: Scene,
    robot: RobotModel,
    policies: dict[str, Policy],
    grid: FloatArray,
    modulation: dict[str, Any],
    s: ArmReproduceSettings,
    progress: bool,
) -> tuple[FloatArray, dict[str, Any], Any]:
    """Random reachable starts and :func:`simulate` from them (and ``grid``: the planned grid
    starts); returns (the random starts, the simulation records, the simulator)."""
    random = random_shelf_starts(scene, robot, s.random_starts, seed=s.seed)
    say(
        f"simulating ({s.backend}): {len(grid) if s.sim_grid else 0} grid and {len(random)} "
        "random starts",
        progress,
    )
    sim_record, sim = simulate(scene, robot, policies, grid, random, modulation, s, progress)
    return random, sim_record, sim


def _render(
    sim: Any,
    sim_record: dict[str, Any],
    random: FloatArray,
    policies: dict[str, Policy],
    scene: Scene,
    out: Path,
    s: ArmReproduceSettings,
    modulation: dict[str, Any],
) -> tuple[list[Path], str]:
    """The frame and animation of the lead method (Lyapunov if run) when ``s.animation``;
    returns (files, the ``rendering`` note of the metrics)."""
    if not s.animation:
        return [], "off"
    lead = "lyapunov" if "lyapunov" in policies else next(iter(policies))
    start, push = animation_start(sim_record, lead, random)
    anim, why = animate(sim, policies[lead], scene, start, push, out, s, modulation)
    if why:
        say(f"WARNING: no rendering: {why}", True)
    return anim, why or "frame.png, animation.gif, animation.mp4"


def _metrics(
    scene: Scene,
    robot: RobotModel,
    grid: FloatArray,
    datasets: tuple[Demonstrations, Demonstrations, Demonstrations],
    collection: dict[str, Any],
    models: dict[str, Any],
) -> dict[str, Any]:
    """``metrics.json`` up to the models; ``datasets``: all, training, validation."""
    demos, train_demos, val_demos = datasets
    return {
        "scene": scene.name,
        "robot": robot.name,
        "joints": robot.n_joints,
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
    }


def _settings_record(
    s: ArmReproduceSettings,
    lyapunov: dict[str, Any],
    ev_settings: EvaluateSettings,
    modulation: dict[str, Any],
) -> dict[str, Any]:
    """``metrics["settings"]`` of an arm run."""
    return {
        "validation_fraction": s.validation_fraction,
        "seed": s.seed,
        "device": s.device,
        "lyapunov": {**LYAPUNOV_DEFAULTS, **lyapunov},
        "seds": s.seds,
        "collect": s.collect,
        "evaluation": ev_settings.to_dict(),
        "modulation": modulation,
        "backend": s.backend,
        "random_starts": s.random_starts,
        "perturbation_m": s.perturbation,
        "perturb_runs": s.perturb_runs,
        "perturb_step": s.perturb_step,
    }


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


__all__ = [
    "ARM_EVALUATION_DEFAULTS",
    "ARM_LYAPUNOV_DEFAULTS",
    "EVALUATION_STARTS_PER_DEMO",
    "ArmReproduceSettings",
    "random_shelf_starts",
    "render_arm_report",
    "reproduce_arm",
]
