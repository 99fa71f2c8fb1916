"""``reproduce(scene, outdir)``: the paper's Experiment 1 end to end for one scene.

Stages (each timed, each printed as it runs):

1. demonstrations — collected by trajectory optimization, or reused from ``OUTDIR/demos.npz``
   when it exists and was made for the same scene text;
2. split into training and validation trajectories (seeded, by whole trajectories);
3. the Lyapunov policy and SEDS trained on the training trajectories (reused from
   ``lyapunov.lp`` / ``seds.lp`` when they exist and were trained on the same data with the same
   settings, as recorded in ``OUTDIR/state.json``);
3b. the repair (:mod:`.repair`, on unless ``repair_rounds=0``, skipped with ``guarantees``):
   the falsifier searches the trained Lyapunov policy for stuck runs and collisions with
   avoidance from the dense grid and for minima of V; when it finds any, refinement plans
   demonstrations there and retrains (bounded rounds and time), saved as
   ``lyapunov_repaired.lp`` and evaluated in place of ``lyapunov.lp``; reused from
   ``state.json`` when the trained model, the data and the settings are the same;
4. optionally (``guarantees=True``, issue 10) the Lyapunov policy refined by
   counterexample-guided demonstrations (:func:`refine.refine` on the training trajectories,
   saved as ``lyapunov_refined.lp``; ``lyapunov.lp`` stays as trained) and certified
   (:func:`certify.certify`: ``certificate.png``, ``certificate_summary.json``); the
   evaluation then evaluates the refined policy. This stage is always recomputed;
5. both evaluated with and without obstacle avoidance (:func:`evaluation.evaluate`);
6. figures, ``metrics.json`` and ``report.md``.

``force=True`` redoes every stage. Every file is written atomically, and ``state.json``
records each stage as it finishes (:mod:`.stages`): a killed run, started again with the same
arguments, reuses the demonstrations and every model it finished and continues the Lyapunov
training from its last checkpoint. Bad settings raise before any work.
"""

from __future__ import annotations

import platform
import time
from pathlib import Path
from typing import Any

from lyapunov_policy._version import __version__
from lyapunov_policy.demos.dataset import Demonstrations, load_demonstrations
from lyapunov_policy.errors import LyapunovPolicyError
from lyapunov_policy.evaluation.evaluate import EvaluateSettings, Evaluation
from lyapunov_policy.experiments.figures import (
    load_unit_mse,
    mse_and_value_figures,
    reproduce_figures,
    save_unit_mse,
)
from lyapunov_policy.experiments.guarantees import (
    CERTIFY_DEFAULTS,
    REFINE_DEFAULTS,
    REFINE_EXCLUDED_KINDS,
    run_guarantees,
)
from lyapunov_policy.experiments.repair import check_repair, repair_stage
from lyapunov_policy.experiments.report import render_report
from lyapunov_policy.experiments.stages import (
    LYAPUNOV_DEFAULTS,
    METHODS,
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
from lyapunov_policy.scene.scene import Scene, load_scene
from lyapunov_policy.settings import build_settings


def reproduce(
    scene: Scene | str,
    outdir: str | Path,
    force: bool = False,
    progress: bool = True,
    settings: ReproduceSettings | None = None,
    **overrides: Any,
) -> ReproduceResult:
    """Run the whole experiment for ``scene`` and write everything to ``outdir``.

    ``overrides`` are :class:`ReproduceSettings` fields; a bad one raises
    :class:`~lyapunov_policy.errors.SettingsError`.
    """
    s = build_settings(ReproduceSettings, settings, **overrides)
    check_methods({**LYAPUNOV_DEFAULTS, **s.lyapunov}, s.seds)
    check_repair(s)
    ev_settings = EvaluateSettings(**{"seed": s.seed, **s.evaluation})
    sc = load_scene(scene) if isinstance(scene, str) else scene
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    times: dict[str, float] = {}
    state = {} if force else load_state(out)
    state.update(finished=[], evaluations={})  # this run's stages

    t = time.perf_counter()
    demos, reused_demos = _demonstrations(sc, out, s, force, progress)
    times["demonstrations_s"] = time.perf_counter() - t
    state["demos"] = demos_fingerprint(demos)
    save_state(out, state, "demonstrations")
    train_demos, val_demos = demos.split(s.validation_fraction, seed=s.seed)
    say(
        f"{demos.n_trajectories} demonstrations: {train_demos.n_trajectories} for training, "
        f"{val_demos.n_trajectories} for validation",
        progress,
    )

    policies, models = train_methods(demos, train_demos, out, s, state, force, progress, times)

    modulation = {"influence": 0.1 * sc.scale, **s.modulation}
    repair, repair_files = repair_stage(
        sc, policies, train_demos, out, s, state, (force, progress), modulation, times
    )

    guarantees: dict[str, Any] | None = None
    guarantee_files: list[Path] = []
    if s.guarantees:
        policies["lyapunov"], guarantees, guarantee_files = run_guarantees(
            sc, policies["lyapunov"], train_demos, out, s, times, progress
        )

    evaluations = evaluate_methods(
        sc, policies, val_demos, ev_settings, modulation, times, progress,
        state_recorder(out, state),
    )  # fmt: skip

    t = time.perf_counter()
    files = reproduce_figures(sc, demos, val_demos, policies, evaluations, out, s, modulation)
    files += repair_files + guarantee_files
    times["figures_s"] = time.perf_counter() - t

    metrics = _metrics(
        sc, (demos, train_demos, val_demos), reused_demos, models, evaluations, times
    )
    metrics["settings"] = {
        "validation_fraction": s.validation_fraction,
        "seed": s.seed,
        "device": s.device,
        "lyapunov": {**LYAPUNOV_DEFAULTS, **s.lyapunov},
        "seds": s.seds,
        "evaluation": ev_settings.to_dict(),
        "modulation": modulation,
    }
    if repair is not None:
        metrics["repair"] = repair
        metrics["settings"]["repair_rounds"] = s.repair_rounds
        metrics["settings"]["repair"] = s.repair
    if guarantees is not None:
        metrics["guarantees"] = guarantees
        metrics["settings"]["guarantees"] = guarantees["settings"]
    return write_results(out, sc, metrics, evaluations, files, render_report, progress)


def _demonstrations(
    scene: Scene, outdir: Path, s: ReproduceSettings, force: bool, progress: bool
) -> tuple[Demonstrations, bool]:
    path = outdir / "demos.npz"
    if path.is_file() and not force:
        try:
            demos = load_demonstrations(path)
        except LyapunovPolicyError as exc:
            say(f"{path} is unreadable ({exc}); collecting again", progress)
        else:
            if demos.scene.strip() == scene.source.strip():
                say(f"reusing {path} ({demos.n_trajectories} demonstrations)", progress)
                return demos, True
            say(f"{path} was made for another scene; collecting again", progress)
    from lyapunov_policy.demos.collect import collect

    say(f"collecting demonstrations for {scene.name!r}", progress)
    demos = collect(scene, workers=s.workers, progress=progress, **s.collect)
    demos.save(path)
    return demos, False


def _metrics(
    scene: Scene,
    datasets: tuple[Demonstrations, Demonstrations, Demonstrations],
    reused_demos: bool,
    models: dict[str, Any],
    evaluations: dict[str, Evaluation],
    times: dict[str, float],
) -> dict[str, Any]:
    """``metrics.json`` of a run up to its ``settings``; ``datasets``: all, training, validation."""
    demos, train_demos, val_demos = datasets
    return {
        "scene": scene.name,
        "library_version": __version__,
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "machine": f"{platform.machine()}, Python {platform.python_version()}",
        "demonstrations": {
            "trajectories": demos.n_trajectories,
            "training": train_demos.n_trajectories,
            "validation": val_demos.n_trajectories,
            "reused": reused_demos,
            "failed_starts": len(demos.metadata.get("failures", [])),
            "metadata": {k: v for k, v in demos.metadata.items() if k != "failures"},
        },
        "models": models,
        "results": {label: ev.as_dict() for label, ev in evaluations.items()},
        "wall_times_s": times,
    }


__all__ = [
    "CERTIFY_DEFAULTS",
    "LYAPUNOV_DEFAULTS",
    "METHODS",
    "REFINE_DEFAULTS",
    "REFINE_EXCLUDED_KINDS",
    "ReproduceResult",
    "ReproduceSettings",
    "demos_fingerprint",
    "evaluate_methods",
    "load_unit_mse",
    "mse_and_value_figures",
    "render_report",
    "reproduce",
    "save_unit_mse",
    "train_methods",
    "write_results",
]
