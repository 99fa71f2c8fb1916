"""``reproduce(scene, outdir)``: the paper's Experiment 1 end to end for one scene.

Stages (each timed, each printed as it runs):

1. demonstrations — collected by trajectory optimization, or reused from ``OUTDIR/demos.npz``
   when it exists and was made for the same scene text;
2. split into training and validation trajectories (seeded, by whole trajectories);
3. the Lyapunov policy and SEDS trained on the training trajectories (reused from
   ``lyapunov.lp`` / ``seds.lp`` when they exist and were trained on the same data with the same
   settings, as recorded in ``OUTDIR/state.json``);
4. optionally (``guarantees=True``, issue 10) the Lyapunov policy refined by
   counterexample-guided demonstrations (:func:`refine.refine` on the training trajectories,
   saved as ``lyapunov_refined.lp``; ``lyapunov.lp`` stays as trained) and certified
   (:func:`certify.certify`: ``certificate.png``, ``certificate_summary.json``); the
   evaluation then evaluates the refined policy. This stage is always recomputed;
5. both evaluated with and without obstacle avoidance (:func:`evaluation.evaluate`);
6. figures, ``metrics.json`` and ``report.md``.

``force=True`` redoes every stage. Every file is written atomically.
"""

from __future__ import annotations

import hashlib
import json
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lyapunov_policy._version import __version__
from lyapunov_policy.demos.dataset import Demonstrations, load_demonstrations
from lyapunov_policy.errors import LyapunovPolicyError
from lyapunov_policy.evaluation.evaluate import EvaluateSettings, Evaluation, evaluate
from lyapunov_policy.files import write_text
from lyapunov_policy.learning.result import TrainResult
from lyapunov_policy.learning.train import train
from lyapunov_policy.policy import Policy, load_policy
from lyapunov_policy.scene.scene import Scene, load_scene

METHODS = ("lyapunov", "seds")
#: What reproduce asks of fit_lyapunov unless told otherwise: a wall-time budget that keeps the
#: whole experiment within minutes on a laptop CPU, and one torch thread (the 128-wide network's
#: small matrix products run faster on one thread than on two contended ones).
LYAPUNOV_DEFAULTS: dict[str, Any] = {"time_budget": 240.0, "threads": 1}
#: What the guarantees stage asks of refine() unless told otherwise: a modest budget (two
#: rounds, 200 retraining epochs each, at most 4 minutes: the budget also caps each retraining,
#: which is what stops the rounds on cross, 2,210 training demonstrations).
REFINE_DEFAULTS: dict[str, Any] = {"rounds": 2, "time_budget": 240.0, "epochs": 200}
#: Counterexample kinds refinement cannot fix: rollouts that leave the workspace box are a
#: property of the modulation, not of V (the default modulation treats the box faces as
#: half-spaces, so it finds none; with the paper's modulation it can). They do not seed
#: demonstrations unless ``refine={"kinds": ...}`` says so.
REFINE_EXCLUDED_KINDS = ("left_limits",)
#: What the guarantees stage asks of certify() unless told otherwise: the default base grid
#: (scene.scale / 16) split 6 times where undecided, 8 times on the obstacles' boundaries
#: (second-order bounds: 10 to 25 s on hallway or cross on 2 shared cores), and a 3-minute
#: guard after which no cell is split further (an unknown scene's worst case).
CERTIFY_DEFAULTS: dict[str, Any] = {"depth": 6, "boundary_depth": 2, "time_budget": 180.0}


@dataclass(frozen=True)
class ReproduceSettings:
    """Settings of :func:`reproduce` (keyword overrides; unknown keys raise)."""

    validation_fraction: float = 0.2  # share of trajectories held out for validation
    seed: int = 0  # split, training and evaluation seed
    workers: int | None = None  # trajectory-optimization processes; None: all CPUs
    device: str = "cpu"  # torch device for the Lyapunov network ("cpu" or "cuda")
    methods: tuple[str, ...] = METHODS  # which learners to run
    # fit_lyapunov overrides, on top of LYAPUNOV_DEFAULTS
    lyapunov: dict[str, Any] = field(default_factory=dict)
    seds: dict[str, Any] = field(default_factory=dict)  # overrides for fit_seds
    evaluation: dict[str, Any] = field(default_factory=dict)  # overrides for EvaluateSettings
    collect: dict[str, Any] = field(default_factory=dict)  # overrides for collect()
    # ModulationSettings overrides; without "influence" the modulation fades out over
    # 10% of the scene size (eq. 15 alone bends the flow far from long obstacles and out of the
    # workspace: docs/modulation.md). Pass {"influence": math.inf} for the paper's unbounded
    # form, modulation.PAPER for the paper's modulation altogether.
    modulation: dict[str, Any] = field(default_factory=dict)
    field_resolution: int = 150  # grid resolution of the field figures
    guarantees: bool = False  # refine and certify the Lyapunov policy before evaluating it
    refine: dict[str, Any] = field(default_factory=dict)  # refine() overrides (REFINE_DEFAULTS)
    falsify: dict[str, Any] = field(default_factory=dict)  # FalsifySettings of refine's falsifier
    certify: dict[str, Any] = field(default_factory=dict)  # certify() overrides (CERTIFY_DEFAULTS)
    # with guarantees: roll the refined policy out with avoidance from at least this many
    # dense free starts (rollout.dense_check); 0 skips it
    dense_starts: int = 10_000


@dataclass
class ReproduceResult:
    outdir: Path
    metrics: dict[str, Any]
    evaluations: dict[str, Evaluation]
    files: list[Path]


def _sha(*parts: bytes) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(p)
    return h.hexdigest()[:16]


def demos_fingerprint(demos: Demonstrations) -> str:
    return _sha(
        demos.positions.tobytes(),
        demos.velocities.tobytes(),
        demos.lengths.tobytes(),
        np.float64(demos.dt).tobytes(),
    )


def _say(msg: str, progress: bool) -> None:
    if progress:
        print(f"[reproduce] {msg}", flush=True)


def _load_state(outdir: Path) -> dict[str, Any]:
    path = outdir / "state.json"
    if not path.is_file():
        return {}
    try:
        state = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return {}  # a damaged state file only means nothing is reused
    return state if isinstance(state, dict) else {}


def _demonstrations(
    scene: Scene, outdir: Path, s: ReproduceSettings, force: bool, progress: bool
) -> tuple[Demonstrations, bool]:
    path = outdir / "demos.npz"
    if path.is_file() and not force:
        try:
            demos = load_demonstrations(path)
        except LyapunovPolicyError as exc:
            _say(f"{path} is unreadable ({exc}); collecting again", progress)
        else:
            if demos.scene.strip() == scene.source.strip():
                _say(f"reusing {path} ({demos.n_trajectories} demonstrations)", progress)
                return demos, True
            _say(f"{path} was made for another scene; collecting again", progress)
    from lyapunov_policy.demos.collect import collect

    _say(f"collecting demonstrations for {scene.name!r}", progress)
    demos = collect(scene, workers=s.workers, progress=progress, **s.collect)
    demos.save(path)
    return demos, False


def _train(
    method: str,
    train_demos: Demonstrations,
    outdir: Path,
    s: ReproduceSettings,
    state: dict[str, Any],
    force: bool,
    progress: bool,
) -> tuple[Policy, dict[str, Any]]:
    path = outdir / f"{method}.lp"
    overrides = dict({**LYAPUNOV_DEFAULTS, **s.lyapunov} if method == "lyapunov" else s.seds)
    key = _sha(
        demos_fingerprint(train_demos).encode(),
        json.dumps(
            {"method": method, "seed": s.seed, **overrides}, sort_keys=True, default=str
        ).encode(),
    )
    previous = state.get("models", {}).get(method, {})
    if path.is_file() and not force and previous.get("key") == key:
        try:
            policy = load_policy(path)
        except LyapunovPolicyError as exc:
            _say(f"{path} is unreadable ({exc}); training again", progress)
        else:
            _say(f"reusing {path} (trained on the same data and settings)", progress)
            return policy, {**previous, "reused": True}
    _say(f"training {method} on {train_demos.n_trajectories} trajectories", progress)
    extra: dict[str, Any] = {"seed": s.seed, "progress": progress}
    if method == "lyapunov":
        extra["device"] = s.device
    result: TrainResult = train(train_demos, method=method, **extra, **overrides)
    if result.status == "violated":
        _say(
            f"WARNING: {method} finished with violated Lyapunov constraints "
            f"{result.violations}: it is not a valid Lyapunov function on the data",
            True,
        )
    result.policy.save(path)
    record = {
        "key": key,
        "status": result.status,
        "violations": {k: int(v) for k, v in result.violations.items()},
        "wall_time_s": result.wall_time,
        "epochs": len(result.history),
        "reused": False,
    }
    return result.policy, record


def train_methods(
    demos: Demonstrations,
    train_demos: Demonstrations,
    out: Path,
    s: ReproduceSettings,
    state: dict[str, Any],
    force: bool,
    progress: bool,
    times: dict[str, float],
) -> tuple[dict[str, Policy], dict[str, Any]]:
    """Train (or reuse) every method of ``s.methods`` on ``train_demos`` and write
    ``state.json``; returns the policies and their model records. Times go into ``times``."""
    policies: dict[str, Policy] = {}
    models: dict[str, Any] = {}
    for method in s.methods:
        t = time.perf_counter()
        policies[method], models[method] = _train(
            method, train_demos, out, s, state, force, progress
        )
        times[f"train_{method}_s"] = time.perf_counter() - t
    write_text(
        out / "state.json",
        json.dumps({"demos": demos_fingerprint(demos), "models": models}, indent=2),
    )
    return policies, models


def evaluate_methods(
    scene: Scene,
    policies: dict[str, Policy],
    val_demos: Demonstrations,
    settings: EvaluateSettings,
    modulation: dict[str, Any],
    times: dict[str, float],
    progress: bool,
) -> dict[str, Evaluation]:
    """:func:`evaluate` every policy without and with obstacle avoidance (labels ``method``
    and ``method+avoid``); times go into ``times``."""
    evaluations: dict[str, Evaluation] = {}
    for method, policy in policies.items():
        for avoid in (False, True):
            label = f"{method}{'+avoid' if avoid else ''}"
            t = time.perf_counter()
            _say(f"evaluating {label}", progress)
            evaluations[label] = evaluate(
                policy, scene, val_demos, avoid=avoid, settings=settings, modulation=modulation
            )
            times[f"evaluate_{label}_s"] = time.perf_counter() - t
            _say(_one_line(evaluations[label]), progress)
    return evaluations


def reproduce(
    scene: Scene | str,
    outdir: str | Path,
    force: bool = False,
    progress: bool = True,
    settings: ReproduceSettings | None = None,
    **overrides: Any,
) -> ReproduceResult:
    """Run the whole experiment for ``scene`` and write everything to ``outdir``."""
    from lyapunov_policy.settings import build_settings

    s = build_settings(ReproduceSettings, settings, **overrides)
    for m in s.methods:
        if m not in METHODS:
            raise LyapunovPolicyError(f"unknown method {m!r} (choose from {', '.join(METHODS)})")
    if s.guarantees and "lyapunov" not in s.methods:
        raise LyapunovPolicyError(
            f"guarantees=True refines and certifies the Lyapunov policy, but methods is "
            f"{s.methods}: add 'lyapunov'"
        )
    sc = load_scene(scene) if isinstance(scene, str) else scene
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    times: dict[str, float] = {}
    state = {} if force else _load_state(out)

    t = time.perf_counter()
    demos, reused_demos = _demonstrations(sc, out, s, force, progress)
    times["demonstrations_s"] = time.perf_counter() - t
    train_demos, val_demos = demos.split(s.validation_fraction, seed=s.seed)
    _say(
        f"{demos.n_trajectories} demonstrations: {train_demos.n_trajectories} for training, "
        f"{val_demos.n_trajectories} for validation",
        progress,
    )

    policies, models = train_methods(demos, train_demos, out, s, state, force, progress, times)

    guarantees: dict[str, Any] | None = None
    guarantee_files: list[Path] = []
    if s.guarantees:
        policies["lyapunov"], guarantees, guarantee_files = _guarantees(
            sc, policies["lyapunov"], train_demos, out, s, times, progress
        )

    ev_settings = EvaluateSettings(**{"seed": s.seed, **s.evaluation})
    modulation = {"influence": 0.1 * sc.scale, **s.modulation}
    evaluations = evaluate_methods(
        sc, policies, val_demos, ev_settings, modulation, times, progress
    )

    t = time.perf_counter()
    files = _figures(sc, demos, val_demos, policies, evaluations, out, s, modulation)
    files += guarantee_files
    times["figures_s"] = time.perf_counter() - t

    metrics: dict[str, Any] = {
        "scene": sc.name,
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
        "settings": {
            "validation_fraction": s.validation_fraction,
            "seed": s.seed,
            "device": s.device,
            "lyapunov": {**LYAPUNOV_DEFAULTS, **s.lyapunov},
            "seds": s.seds,
            "evaluation": ev_settings.__dict__,
            "modulation": modulation,
        },
    }
    if guarantees is not None:
        metrics["guarantees"] = guarantees
        metrics["settings"]["guarantees"] = guarantees["settings"]
    return write_results(out, sc, metrics, evaluations, files, render_report, progress)


def write_results(
    out: Path,
    scene: Scene,
    metrics: dict[str, Any],
    evaluations: dict[str, Evaluation],
    files: list[Path],
    render: Callable[[Scene, dict[str, Any], list[str]], str],
    progress: bool,
) -> ReproduceResult:
    """Write ``metrics.json`` and the report ``render`` makes of it (``report.md``), both
    atomically, and return the run's :class:`ReproduceResult`."""
    write_text(out / "metrics.json", json.dumps(metrics, indent=2, default=_json_default))
    files.append(out / "metrics.json")
    write_text(out / "report.md", render(scene, metrics, [f.name for f in files]))
    files.append(out / "report.md")
    _say(f"done: {out / 'report.md'}", progress)
    return ReproduceResult(out, metrics, evaluations, files)


def _guarantees(
    scene: Scene,
    policy: Policy,
    train_demos: Demonstrations,
    out: Path,
    s: ReproduceSettings,
    times: dict[str, float],
    progress: bool,
) -> tuple[Policy, dict[str, Any], list[Path]]:
    """Refine ``policy`` on the training demonstrations, then certify the result.

    Writes ``lyapunov_refined.lp``, ``certificate_summary.json`` and (2D) ``certificate.png``;
    returns the refined policy, the ``metrics["guarantees"]`` record and the files written.
    Stage wall times go into ``times`` (``refine_s``, ``certify_s``).
    """
    from lyapunov_policy.files import atomic_path
    from lyapunov_policy.guarantees.certify import certify
    from lyapunov_policy.guarantees.falsify import KINDS
    from lyapunov_policy.guarantees.refine import refine
    from lyapunov_policy.learning.lyapunov import LyapunovPolicy

    if not isinstance(policy, LyapunovPolicy):
        raise LyapunovPolicyError(
            f"guarantees need a Lyapunov network policy, lyapunov.lp holds {policy.kind!r}"
        )
    kinds = tuple(k for k in KINDS if k not in REFINE_EXCLUDED_KINDS)
    refine_overrides = {"kinds": kinds, "seed": s.seed, **REFINE_DEFAULTS, **s.refine}
    falsify_overrides = {"seed": s.seed, **s.falsify}
    certify_overrides = {**CERTIFY_DEFAULTS, **s.certify}

    t = time.perf_counter()
    _say(
        f"refining lyapunov: up to {refine_overrides['rounds']} rounds of falsify → plan → "
        f"retrain on {train_demos.n_trajectories} training trajectories",
        progress,
    )
    refined = refine(
        policy,
        scene,
        train_demos,
        falsify_with=falsify_overrides,
        progress=progress,
        **refine_overrides,
    )
    refined.policy.save(out / "lyapunov_refined.lp")
    times["refine_s"] = time.perf_counter() - t
    for row in refined.rounds:
        _say(
            f"  round {row['round']}: {row['total']} counterexamples, {row['planned']} "
            f"demonstrations added, training {row['train_status']}",
            progress,
        )
    _say(
        f"  refinement {refined.status}: {refined.demonstrations_added} demonstrations added; "
        f"counterexamples left {refined.final.counts()}",
        progress,
    )

    t = time.perf_counter()
    _say(f"certifying the refined lyapunov policy ({certify_overrides})", progress)
    cert = certify(refined.policy, scene, progress=progress, **certify_overrides)
    summary = cert.summary()
    with atomic_path(out / "certificate_summary.json", suffix=".json") as tmp:
        tmp.write_text(json.dumps(summary, indent=1, default=_json_default), encoding="utf-8")
    files = [out / "lyapunov_refined.lp", out / "certificate_summary.json"]
    if scene.dimension == 2:
        from lyapunov_policy.plotting.certificate import plot_certificate

        plot_certificate(
            cert,
            scene,
            refined.policy,
            path=str(out / "certificate.png"),
            resolution=s.field_resolution,
        )
        files.append(out / "certificate.png")
    times["certify_s"] = time.perf_counter() - t
    _say(
        f"  {100 * cert.certified_fraction:.2f}% of the free cells certified "
        f"(>= {100 * cert.certified_fraction_lower:.2f}% of the free area), "
        f"rho {cert.rho:.4g}, rho_sublevel {cert.rho_sublevel:.4g}",
        progress,
    )
    record: dict[str, Any] = {
        "refinement": {
            "status": refined.status,
            "rounds": refined.rounds,
            "rounds_run": len(refined.rounds),
            "counterexamples_per_round": [r["total"] for r in refined.rounds],
            "demonstrations_added": refined.demonstrations_added,
            "demonstrations": refined.demos.n_trajectories,
            "final_counterexamples": refined.final.counts(),
            "final_falsifier": {
                "grid_points": refined.final.n_grid,
                "rollouts": refined.final.n_rollouts,
            },
            "wall_time_s": refined.wall_time,
        },
        "certificate": {
            k: summary[k]
            for k in (
                "certified_fraction",
                "certified_fraction_lower",
                "rho",
                "rho_sublevel",
                "region_of_attraction_area",
                "region_of_attraction_fraction",
                "free_area",
                "counts",
                "areas",
                "counterexamples",
            )
        }
        | {"wall_time_s": cert.elapsed},
        "settings": {
            "refine": refined.settings,
            "certify": summary["settings"],
        },
    }
    if s.dense_starts > 0:
        from lyapunov_policy.evaluation.rollout import dense_check

        t = time.perf_counter()
        # the same avoidance as the evaluation stage of reproduce()
        modulation = {"influence": 0.1 * scene.scale, **s.modulation}
        _say(
            f"dense check: rollouts of the refined lyapunov policy with avoidance from "
            f">= {s.dense_starts} free starts",
            progress,
        )
        dense = dense_check(refined.policy, scene, n_min=s.dense_starts, modulation=modulation)
        times["dense_s"] = time.perf_counter() - t
        record["dense"] = dense.as_dict()
        record["settings"]["dense_starts"] = s.dense_starts
        _say(
            f"  {dense.reached}/{dense.runs} reached, {dense.collided} collided, {dense.stuck} "
            f"stuck, {dense.left_limits} left the limits ({dense.wall_time:.1f} s)",
            progress,
        )
    return refined.policy, record, files


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, tuple):
        return list(obj)
    return str(obj)


def _one_line(ev: Evaluation) -> str:
    g = ev.convergence["grid"]
    c = ev.collisions["grid"]
    lv = ev.lyapunov["validation_pairs"]
    mse = ev.prediction.get("median")
    return (
        f"  grid: {g['reached']}/{g['runs']} reached, {g['stuck']} stuck, "
        f"{c['count_below_0']} collided; Lyapunov conditions on validation pairs "
        f"{100 * lv['both_fraction']:.2f}%; median unit-vector MSE "
        f"{'n/a' if mse is None else f'{mse:.4g}'}"
    )


def _figures(
    scene: Scene,
    demos: Demonstrations,
    val_demos: Demonstrations,
    policies: dict[str, Policy],
    evaluations: dict[str, Evaluation],
    out: Path,
    s: ReproduceSettings,
    modulation: dict[str, Any],
) -> list[Path]:
    from lyapunov_policy.plotting.demos import plot_demonstrations
    from lyapunov_policy.plotting.field import plot_field
    from lyapunov_policy.plotting.scene import save_figure

    files = [out / "demos.npz"]
    for method in policies:
        files.append(out / f"{method}.lp")
    if scene.dimension == 2:
        fig, _ = plot_demonstrations(demos, scene, title=f"{scene.name}: demonstrations")
        save_figure(fig, str(out / "demos.png"))
        files.append(out / "demos.png")
        for method, policy in policies.items():
            ev = evaluations[f"{method}+avoid"]
            ax = plot_field(
                policy,
                scene,
                avoid=True,
                rollouts=ev.rollouts["validation"],
                resolution=s.field_resolution,
                title=f"{scene.name}: {method} with obstacle avoidance",
                **modulation,
            )
            save_figure(ax.figure, str(out / f"field_{method}.png"))
            files.append(out / f"field_{method}.png")
    return files + mse_and_value_figures(scene, val_demos, policies, evaluations, out)


def mse_and_value_figures(
    scene: Scene,
    val_demos: Demonstrations,
    policies: dict[str, Policy],
    evaluations: dict[str, Evaluation],
    out: Path,
    mse_from: tuple[str, ...] = (),
) -> list[Path]:
    """``unit_mse.npz``, the unit-vector MSE box plot (this scene after the ``mse_from``
    scenes: other output directories or unit_mse.npz files) and V/V₀ along demonstrations and
    rollouts; returns the files written."""
    from lyapunov_policy.plotting.evaluation import mse_boxplot, value_along_trajectories
    from lyapunov_policy.plotting.scene import save_figure

    errors: dict[str, dict[str, Any]] = dict(load_unit_mse(src) for src in mse_from)
    errors[scene.name] = {m: evaluations[m].unit_mse for m in policies}
    save_unit_mse(out / "unit_mse.npz", scene.name, errors[scene.name])
    title = "unit-vector MSE on validation data"
    fig, _ = mse_boxplot(errors, title=title if mse_from else f"{scene.name}: {title}")
    save_figure(fig, str(out / "mse_boxplot.png"))
    rollouts = {
        m: [
            ("no avoidance", evaluations[m].rollouts["validation"]),
            ("avoidance", evaluations[f"{m}+avoid"].rollouts["validation"]),
        ]
        for m in policies
    }
    fig, _ = value_along_trajectories(
        policies, val_demos, rollouts, title=f"{scene.name}: V normalised by its initial value"
    )
    save_figure(fig, str(out / "lyapunov_values.png"))
    return [out / "unit_mse.npz", out / "mse_boxplot.png", out / "lyapunov_values.png"]


def save_unit_mse(path: Path, scene: str, errors: dict[str, Any]) -> None:
    """Per-point unit-vector errors of each method (for box plots across scenes)."""
    from lyapunov_policy.files import atomic_path

    with atomic_path(path, suffix=".npz") as tmp:
        arrays: dict[str, Any] = {m: np.asarray(e) for m, e in errors.items()}
        arrays["scene"] = np.str_(scene)
        np.savez_compressed(tmp, **arrays)


def load_unit_mse(path: str | Path) -> tuple[str, dict[str, Any]]:
    """(scene name, {method: per-point errors}) written by :func:`save_unit_mse`."""
    p = Path(path)
    if p.is_dir():
        p = p / "unit_mse.npz"
    try:
        with np.load(p, allow_pickle=False) as f:
            return str(f["scene"]), {k: f[k] for k in f.files if k != "scene"}
    except (OSError, KeyError, ValueError) as exc:
        raise LyapunovPolicyError(f"{p}: not a unit_mse.npz written by reproduce ({exc})") from None


def _pct(x: float | None) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{100 * x:.2f}%"


def _num(x: float | None, fmt: str = ".3g") -> str:
    return "n/a" if x is None else format(x, fmt)


def _verdict(method: str, results: dict[str, Any], model: dict[str, Any]) -> str:
    plain, avoid = results[method], results[f"{method}+avoid"]
    ga, gp = avoid["convergence"]["grid"], plain["convergence"]["grid"]
    va = avoid["convergence"]["validation_starts"]
    ca = avoid["collisions"]["grid"]
    lv = plain["lyapunov"]["validation_pairs"]
    lg = plain["lyapunov"]["grid"]
    parts = []
    conv_all = ga["reached"] == ga["runs"] and va["reached"] == va["runs"]
    parts.append(
        "converges from every start with avoidance"
        if conv_all
        else f"does NOT converge from every start with avoidance ({ga['runs'] - ga['reached']} of "
        f"{ga['runs']} grid starts and {va['runs'] - va['reached']} of {va['runs']} validation "
        "starts fail)"
    )
    coll = ca["count_below_0"] + avoid["collisions"]["validation_starts"]["count_below_0"]
    parts.append(
        "collision-free with avoidance"
        if coll == 0
        else f"NOT collision-free with avoidance ({coll} rollouts penetrate an obstacle, worst "
        f"sd {_num(ca['worst_distance'])} m)"
    )
    no_avoid_coll = plain["collisions"]["grid"]["count_below_0"]
    parts.append(
        f"without avoidance {gp['reached']}/{gp['runs']} grid rollouts reach the goal and "
        f"{no_avoid_coll} collide"
    )
    if lv["both_fraction"] == 1.0:
        valid = "a valid Lyapunov function on every validation pair"
    else:
        valid = (
            f"NOT a valid Lyapunov function on {_pct(1 - lv['both_fraction'])} of validation pairs"
        )
    valid += f" (and on {_pct(lg['both_fraction'])} of dense-grid points)"
    parts.append(valid)
    if model.get("status") == "violated":
        parts.append("training ended with violated constraints")
    return f"- **{method}**: " + "; ".join(parts) + "."


def _guarantees_section(g: dict[str, Any]) -> list[str]:
    """The "## Guarantees" section of the report from ``metrics["guarantees"]``."""
    ref, cert = g["refinement"], g["certificate"]
    counts = cert["counts"]
    lines = [
        "",
        "## Guarantees",
        "",
        "The Lyapunov policy evaluated above is the *refined* one (`lyapunov_refined.lp`; "
        "`lyapunov.lp` is the policy as trained). Refinement: the falsifier searched the free "
        "workspace (dense grid, gradient-based adversarial search on V, and rollouts with the "
        "falsifier's default obstacle modulation) for counterexamples; trajectory optimization "
        "planned new training demonstrations from the clustered ones and the network was "
        "retrained from its weights.",
        "",
        f"- refinement: {ref['status']} after {ref['rounds_run']} round(s), "
        f"{ref['demonstrations_added']} demonstrations added "
        f"({ref['demonstrations']} training trajectories in all), "
        f"{_num(ref['wall_time_s'], '.1f')} s",
        "",
        "| round | counterexamples found | starts tried | demonstrations added "
        "| training | counterexamples after |",
        "|---|---|---|---|---|---|",
    ]
    for r in ref["rounds"]:
        after = r.get("after")
        lines.append(
            f"| {r['round']} | {r['total']} ({_kinds(r['counterexamples'])}) | {r['starts']} "
            f"| {r['planned']} | {r['train_status']} "
            f"| {'—' if after is None else f'{sum(after.values())} ({_kinds(after)})'} |"
        )
    final = ref["final_counterexamples"]
    lines += [
        "",
        f"Falsifier on the final policy ({ref['final_falsifier']['grid_points']} free grid "
        f"points, {ref['final_falsifier']['rollouts']} rollouts): "
        f"{sum(final.values())} counterexamples — "
        + ", ".join(f"{k} {v}" for k, v in final.items())
        + ". The falsifier samples: finding nothing would be evidence, not proof; the "
        "certificate below is the proof.",
        "",
        "Certificate (sound, by interval arithmetic through the network, not by sampling): on "
        "every *certified* cell of the free workspace, V > 0 and one Euler step of the nominal "
        "policy (no obstacle modulation) at the rollout dt decreases V by the factor (1 − ε). "
        "Every rollout of the nominal policy that starts in a certified cell with V < ρ stays in "
        "certified cells (inside the limits, at least d_safe from every obstacle) until it "
        "reaches the goal cells; {V < ρ_sublevel} within the workspace lies entirely in "
        "certified or goal cells.",
        "",
        f"- certified: {_pct(cert['certified_fraction'])} of the free cells (cells proven free; "
        f"at least {_pct(cert.get('certified_fraction_lower'))} of the free area, counting the "
        f"boundary cells as free) ({counts['certified']} certified, {counts['refuted']} refuted, "
        f"{counts['undecided']} undecided, {counts['goal']} goal cells; "
        f"{counts['boundary']} boundary and {counts['blocked']} blocked cells are not free)",
        f"- ρ = {_num(cert['rho'], '.4g')}: certified region of attraction covers at least "
        f"{_pct(cert['region_of_attraction_fraction'])} of the free area; "
        f"ρ_sublevel = {_num(cert['rho_sublevel'], '.4g')}",
        f"- {cert['counterexamples']} refuted cell centres (points where V ≤ 0 or V does not "
        f"decrease); certification took {_num(cert['wall_time_s'], '.1f')} s",
    ]
    dense = g.get("dense")
    if dense:
        runs = max(int(dense["runs"]), 1)
        mod = dense.get("modulation", {})
        how = [f"{mod.get('basis', '?')} basis"]
        how.append("escape on" if mod.get("escape") else "no escape (the paper's modulation)")
        if mod.get("step_bound"):
            how.append(
                f"each Euler step bounded (κ = {mod.get('kappa')}) so that it cannot cross into "
                "an obstacle" + (" or out of the workspace" if mod.get("limits") else "")
            )
        elif mod.get("limits"):
            how.append("steps bounded at the workspace limits only")
        lines += [
            "",
            "Dense check (sampling): the refined policy rolled out with obstacle avoidance as "
            f"in the evaluation ({'; '.join(how)}; `docs/modulation.md`) from every free point "
            "of a regular grid.",
            "",
            f"- dense check: {dense['runs']} free starts (grid step "
            f"{_num(dense['step'], '.4g')} m, {dense['steps']} steps of {_num(dense['dt'])} s): "
            f"reached {dense['reached']} ({_pct(dense['reached'] / runs)}), collided "
            f"{dense['collided']}, stuck {dense['stuck']}, left the limits "
            f"{dense['left_limits']}; closest approach {_num(dense['closest'], '.3g')} m; "
            f"rollouts took {_num(dense['wall_time_s'], '.1f')} s",
        ]
    return lines


def _kinds(counts: dict[str, int]) -> str:
    text = ", ".join(f"{k} {v}" for k, v in counts.items() if v)
    return text or "none"


def render_report(scene: Scene, metrics: dict[str, Any], files: list[str]) -> str:
    """The Markdown report: metric table, figures, settings, verdicts."""
    res = metrics["results"]
    lines = [
        f"# Experiment report: {scene.name}",
        "",
        f"lyapunov-policy {metrics['library_version']}, {metrics['date']}, {metrics['machine']}.",
        "",
        f"Scene: {scene.description or scene.name} ({scene.path}); "
        f"{metrics['demonstrations']['trajectories']} demonstrations "
        f"({metrics['demonstrations']['training']} training, "
        f"{metrics['demonstrations']['validation']} validation; "
        f"{metrics['demonstrations']['failed_starts']} starts failed in trajectory optimization).",
        "",
        "## Verdict",
        "",
    ]
    methods = [m for m in METHODS if m in res]
    for m in methods:
        lines.append(_verdict(m, res, metrics["models"].get(m, {})))
    lines += [
        "",
        "## Metrics",
        "",
        "Convergence: share of rollouts that end within the goal tolerance "
        "(validation-demonstration starts / dense grid of valid starts). "
        "Collisions: share of rollouts whose minimum signed distance to an obstacle went "
        "below 0 (and below d_safe), worst value. Lyapunov: share of "
        "validation pairs / dense-grid points (one rollout step each) where V > 0 and "
        "V(x') ≤ (1 − ε)V(x). MSE: unit-vector MSE on validation demonstrations.",
        "",
        "| method | avoidance | converged (val) | converged (grid) | stuck (grid) "
        "| collided < 0 (grid) | below d_safe (grid) | worst sd [m] "
        "| Lyapunov ok (val pairs) | Lyapunov ok (grid) "
        "| MSE median | MSE mean |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in res.values():
        cv, cg = r["convergence"]["validation_starts"], r["convergence"]["grid"]
        kg = r["collisions"]["grid"]
        lv, lg = r["lyapunov"]["validation_pairs"], r["lyapunov"]["grid"]
        p = r["prediction"]
        lines.append(
            f"| {r['method']} | {'on' if r['avoid'] else 'off'} | {_pct(cv['fraction'])} "
            f"| {_pct(cg['fraction'])} ({cg['reached']}/{cg['runs']}) | {cg['stuck']} "
            f"| {_pct(kg['fraction_below_0'])} | {_pct(kg['fraction_below_d_safe'])} "
            f"| {_num(kg['worst_distance'])} | {_pct(lv['both_fraction'])} "
            f"| {_pct(lg['both_fraction'])} | {_num(p.get('median'))} | {_num(p.get('mean'))} |"
        )
    lines += [
        "",
        "## Training",
        "",
        "| method | status | violations | wall time [s] | reused |",
        "|---|---|---|---|---|",
    ]
    for m, rec in metrics["models"].items():
        viol = dict(rec.get("violations") or {})
        pairs = viol.pop("pairs", None)
        text = ", ".join(f"{k} {v}" for k, v in viol.items()) or "none"
        if pairs is not None:
            text += f" (of {pairs} training pairs)"
        lines.append(
            f"| {m} | {rec.get('status')} | {text} "
            f"| {_num(rec.get('wall_time_s'), '.1f')} | {rec.get('reused')} |"
        )
    if "guarantees" in metrics:
        lines += _guarantees_section(metrics["guarantees"])
    lines += ["", "## Wall times", "", "| stage | seconds |", "|---|---|"]
    for k, v in metrics["wall_times_s"].items():
        lines.append(f"| {k.removesuffix('_s')} | {v:.1f} |")
    lines += ["", "## Figures", ""]
    captions = {
        "demos.png": "Demonstrations (red), goal (green), obstacles (grey).",
        "field_lyapunov.png": "Lyapunov policy: V (colour, contours), streamlines with avoidance.",
        "field_seds.png": "SEDS: V = ‖x − x*‖² (colour, contours), streamlines with avoidance.",
        "mse_boxplot.png": "Unit-vector MSE on validation demonstrations (log scale).",
        "lyapunov_values.png": "V / V(x_0) along validation demonstrations and rollouts.",
        "certificate.png": "Certificate of the refined Lyapunov policy: certified (green), "
        "refuted (red), undecided (grey) and goal (blue) cells; V = ρ (solid), "
        "V = ρ_sublevel (dashed).",
    }
    for f in files:
        if f.endswith(".png"):
            lines += [f"![{f}]({f})", "", captions.get(f, ""), ""]
    lines += ["## Where it fails", ""]
    any_fail = False
    for label, r in res.items():
        cg = r["convergence"]["grid"]
        if cg["stuck_starts"]:
            any_fail = True
            lines.append(
                f"- {label}: stuck from {cg['stuck']} grid starts, e.g. {cg['stuck_starts'][:5]}"
            )
        kg = r["collisions"]["grid"]
        if kg["collided_starts"]:
            any_fail = True
            lines.append(
                f"- {label}: collisions from {kg['count_below_0']} grid starts, "
                f"e.g. {kg['collided_starts'][:5]}"
            )
    for m in methods:
        lv = res[m]["lyapunov"]["validation_pairs"]
        if lv["decrease_failures"] or lv["positive_failures"]:
            any_fail = True
            lines.append(
                f"- {m}: Lyapunov conditions fail on validation pairs at "
                f"{(lv['positive_failures'] + lv['decrease_failures'])[:5]}"
            )
    if not any_fail:
        lines.append("- nothing: every check passed.")
    lines += [
        "",
        "## Settings",
        "",
        "```json",
        json.dumps(metrics["settings"], indent=2, default=_json_default),
        "```",
        "",
        "Files: " + ", ".join(f"`{f}`" for f in files) + ".",
        "",
    ]
    return "\n".join(lines)
