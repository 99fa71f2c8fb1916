"""The stages :func:`~lyapunov_policy.experiments.reproduce.reproduce` and
:func:`~lyapunov_policy.experiments.reproduce_arm.reproduce_arm` share: their settings, the
reuse state (``state.json``), training and evaluating every method, writing the results.

``state.json`` is rewritten (atomically) as each stage finishes: the demonstrations, each
trained model (with the key of its data and settings, so a rerun reuses it), each evaluation
(its metrics), in ``finished`` in the order they finished. A run killed while training SEDS
therefore reuses the finished Lyapunov model; a run killed while training the Lyapunov model
continues from its last checkpoint (``lyapunov.checkpoint.lp``, every ``checkpoint_every`` s,
default 60 s; the resumed call gets the full ``epochs`` / ``time_budget`` budget again).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.errors import LyapunovPolicyError
from lyapunov_policy.evaluation.evaluate import EvaluateSettings, Evaluation, evaluate
from lyapunov_policy.files import fingerprint, jsonable, write_text
from lyapunov_policy.learning.result import TrainResult
from lyapunov_policy.learning.train import Method, train
from lyapunov_policy.log import get_logger
from lyapunov_policy.policy import Policy, load_policy
from lyapunov_policy.scene.scene import Scene
from lyapunov_policy.settings import Settings

logger = get_logger(__name__)

METHODS: tuple[Method, ...] = ("lyapunov", "seds")  # in the order of the reports
#: What reproduce asks of fit_lyapunov unless told otherwise: a CPU-time budget that keeps the
#: whole experiment within minutes on a laptop CPU, and one torch thread (the 128-wide network's
#: small matrix products run faster on one thread than on two contended ones). CPU time, not wall
#: time: a machine shared with other jobs trains the same number of epochs, only later (a wall
#: budget of 240 s gave the Panda 16 epochs at load 12–15 instead of ~100). The stopping rule
#: waits 300 epochs for an objective gain of 1e-5: fit_lyapunov's own default (50 epochs,
#: 1e-3) stopped hallway after 13 CPU s at a held-out median unit-vector MSE of 4.8e-4 (SEDS
#: 1.1e-3); training on to convergence reached 1.6e-5 in 179 CPU s (BENCHMARKS.md, 2026-12-22).
LYAPUNOV_DEFAULTS: dict[str, Any] = {
    "cpu_budget": 240.0,
    "threads": 1,
    "patience": 300,
    "tol": 1e-5,
}
#: Most rounds the repair stage accepts (``repair_rounds``; the CLI's ``MAX_ROUNDS``).
MAX_REPAIR_ROUNDS = 1000


@dataclass(frozen=True)
class ReproduceSettings(Settings):
    """Settings of :func:`~lyapunov_policy.experiments.reproduce.reproduce` (keyword overrides;
    bad or unknown keys raise :class:`~lyapunov_policy.errors.SettingsError`)."""

    validation_fraction: float = 0.2  # share of trajectories held out for validation
    seed: int = 0  # split, training and evaluation seed
    workers: int | None = None  # trajectory-optimization processes; None: all CPUs
    device: Literal["cpu", "cuda"] = "cpu"  # torch device for the Lyapunov network
    methods: tuple[Method, ...] = METHODS  # which learners to run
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
    # dense free starts (evaluation.dense.dense_check); 0 skips it
    dense_starts: int = 10_000
    # the repair stage (experiments.repair): at most this many rounds of falsify (stuck runs,
    # collisions, minima of V) → plan → retrain after training; 0 turns the stage off
    repair_rounds: int = 3
    repair: dict[str, Any] = field(default_factory=dict)  # refine() overrides (REPAIR_DEFAULTS)

    def validate(self) -> None:
        self.require(bool(self.methods), "methods is empty: name at least one of lyapunov, seds")
        self.require(
            0.0 < self.validation_fraction < 1.0,
            f"validation_fraction must be in (0, 1), got {self.validation_fraction}",
        )
        self.positive("workers", allow_none=True)
        self.require(
            self.field_resolution >= 8,
            f"field_resolution must be >= 8, got {self.field_resolution}",
        )
        self.positive("dense_starts", allow_zero=True)
        self.require(
            0 <= self.repair_rounds <= MAX_REPAIR_ROUNDS,
            f"repair_rounds must be in [0, {MAX_REPAIR_ROUNDS}] (0 turns the repair stage "
            f"off), got {self.repair_rounds}",
        )
        self.require(
            "rounds" not in self.repair,
            "repair={'rounds': ...} is not a setting: the rounds are repair_rounds",
        )
        self.require(
            not self.guarantees or "lyapunov" in self.methods,
            f"guarantees=True refines and certifies the Lyapunov policy, but methods is "
            f"{self.methods}: add 'lyapunov'",
        )


@dataclass(frozen=True)
class ArmReproduceSettings(Settings):
    """Settings of :func:`~lyapunov_policy.experiments.reproduce_arm.reproduce_arm` (keyword
    overrides; bad or unknown keys raise :class:`~lyapunov_policy.errors.SettingsError`)."""

    demos: int | None = None  # at most this many grid starts are planned (evenly spread); None: all
    validation_fraction: float = 0.2  # share of trajectories held out for validation
    seed: int = 0  # split, training, random starts and evaluation seed
    workers: int | None = None  # trajectory-optimization processes; None: all CPUs
    device: Literal["cpu", "cuda"] = "cpu"  # torch device for the Lyapunov network
    methods: tuple[Method, ...] = METHODS  # which learners to run
    lyapunov: dict[str, Any] = field(default_factory=dict)  # fit_lyapunov overrides
    seds: dict[str, Any] = field(default_factory=dict)  # fit_seds overrides
    collect: dict[str, Any] = field(default_factory=dict)  # ArmTrajOptSettings overrides
    evaluation: dict[str, Any] = field(default_factory=dict)  # EvaluateSettings overrides
    # ModulationSettings overrides; without "influence" the modulation fades out over 10% of
    # the scene size, as in reproduce()
    modulation: dict[str, Any] = field(default_factory=dict)
    backend: Literal["mujoco", "pybullet"] = "mujoco"  # simulator
    sim_grid: bool = True  # simulate from every grid start (else only the random ones)
    random_starts: int = 200  # random reachable starts above the shelf for the simulation
    perturbation: float = 0.05  # m, size of the mid-rollout push of the perturbation test
    perturb_runs: int = 20  # runs of the perturbation test (random starts)
    perturb_step: int = 30  # control step at which the payload is pushed
    animation: bool = True  # render a frame and a GIF (needs a headless GL context)
    frames: int = 40  # frames of the animation
    mse_from: tuple[str, ...] = ()  # other reproduce outdirs (or unit_mse.npz) for the box plot

    def validate(self) -> None:
        self.require(bool(self.methods), "methods is empty: name at least one of lyapunov, seds")
        self.positive("demos", "workers", allow_none=True)
        self.require(
            0.0 < self.validation_fraction < 1.0,
            f"validation_fraction must be in (0, 1), got {self.validation_fraction}",
        )
        self.positive("random_starts", "frames")
        self.positive("perturbation", "perturb_runs", "perturb_step", allow_zero=True)


@dataclass
class ReproduceResult:
    outdir: Path
    metrics: dict[str, Any]
    evaluations: dict[str, Evaluation]
    files: list[Path]


def demos_fingerprint(demos: Demonstrations) -> str:
    """16 hex digits of SHA-256 over positions, velocities, lengths and dt (``state.json``)."""
    return fingerprint(
        demos.positions, demos.velocities, demos.lengths, np.float64(demos.dt), digits=16
    )


def say(msg: str, progress: bool) -> None:
    """Log ``msg`` as a ``[reproduce]`` progress line (INFO; WARNING when it starts with
    ``WARNING``) when ``progress``."""
    if progress:
        warn = msg.startswith("WARNING")
        logger.log(logging.WARNING if warn else logging.INFO, "[reproduce] %s", msg)


#: fit_lyapunov / fit_seds keywords that are not settings (not checked by check_methods).
_NOT_SETTINGS = frozenset({"settings", "device", "seed", "progress", "resume_from", "checkpoint"})


def check_methods(lyapunov: dict[str, Any], seds: dict[str, Any]) -> None:
    """Build the learners' settings from the overrides before any work, so a bad one raises
    :class:`~lyapunov_policy.errors.SettingsError` before the demonstrations are collected."""
    from lyapunov_policy.learning.lyapunov.settings import lyapunov_settings
    from lyapunov_policy.learning.seds.settings import seds_settings

    lyapunov_settings(**{k: v for k, v in lyapunov.items() if k not in _NOT_SETTINGS})
    seds_settings(**{k: v for k, v in seds.items() if k not in _NOT_SETTINGS | {"components"}})


def save_state(outdir: Path, state: dict[str, Any], stage: str | None = None) -> None:
    """Write ``state`` to ``OUTDIR/state.json`` atomically; ``stage`` joins its ``finished``."""
    if stage is not None:
        finished = [f for f in state.get("finished", []) if f != stage]
        state["finished"] = [*finished, stage]
    write_text(outdir / "state.json", json.dumps(jsonable(state), indent=2))


def load_state(outdir: Path) -> dict[str, Any]:
    """``OUTDIR/state.json`` (what earlier runs trained on), ``{}`` when absent or damaged."""
    path = outdir / "state.json"
    if not path.is_file():
        return {}
    try:
        state = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return {}  # a damaged state file only means nothing is reused
    return state if isinstance(state, dict) else {}


def _train(
    method: Method,
    train_demos: Demonstrations,
    outdir: Path,
    s: ReproduceSettings,
    state: dict[str, Any],
    force: bool,
    progress: bool,
) -> tuple[Policy, dict[str, Any]]:
    path = outdir / f"{method}.lp"
    overrides = dict({**LYAPUNOV_DEFAULTS, **s.lyapunov} if method == "lyapunov" else s.seds)
    # default=str, not files.jsonable: the key of earlier runs hashed exactly this text
    key = fingerprint(
        demos_fingerprint(train_demos),
        json.dumps({"method": method, "seed": s.seed, **overrides}, sort_keys=True, default=str),
        digits=16,
    )
    previous = state.get("models", {}).get(method, {})
    if path.is_file() and not force and previous.get("key") == key:
        try:
            policy = load_policy(path)
        except LyapunovPolicyError as exc:
            say(f"{path} is unreadable ({exc}); training again", progress)
        else:
            say(f"reusing {path} (trained on the same data and settings)", progress)
            return policy, {**previous, "reused": True}
    say(f"training {method} on {train_demos.n_trajectories} trajectories", progress)
    extra: dict[str, Any] = {"seed": s.seed, "progress": progress}
    checkpoint = outdir / f"{method}.checkpoint.lp"
    if method == "lyapunov":
        extra["device"] = s.device
        extra["checkpoint"] = checkpoint
        checkpoints = state.setdefault("checkpoints", {})
        if not force and checkpoints.get(method) == key and checkpoint.is_file():
            try:
                extra["resume_from"] = load_policy(checkpoint)
                say(f"resuming {method} from {checkpoint}", progress)
            except LyapunovPolicyError as exc:
                say(f"{checkpoint} is unreadable ({exc}); training from the start", progress)
        checkpoints[method] = key
        save_state(outdir, state)
    result: TrainResult = train(train_demos, method=method, **extra, **overrides)
    if result.status == "violated":
        say(
            f"WARNING: {method} finished with violated Lyapunov constraints "
            f"{result.violations}: it is not a valid Lyapunov function on the data",
            True,
        )
    result.policy.save(path)
    if method == "lyapunov":
        checkpoint.unlink(missing_ok=True)
        state.get("checkpoints", {}).pop(method, None)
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
    """Train (or reuse) every method of ``s.methods`` on ``train_demos``, recording each in
    ``state`` and ``state.json`` as it finishes (the records of other methods stay, so a later
    run can still reuse them); returns the policies and their model records. Times go into
    ``times``."""
    policies: dict[str, Policy] = {}
    models: dict[str, Any] = {}
    state["demos"] = demos_fingerprint(demos)
    for method in s.methods:
        t = time.perf_counter()
        policies[method], models[method] = _train(
            method, train_demos, out, s, state, force, progress
        )
        times[f"train_{method}_s"] = time.perf_counter() - t
        state.setdefault("models", {})[method] = models[method]
        save_state(out, state, f"train_{method}")
    return policies, models


def evaluate_methods(
    scene: Scene,
    policies: dict[str, Policy],
    val_demos: Demonstrations,
    settings: EvaluateSettings,
    modulation: dict[str, Any],
    times: dict[str, float],
    progress: bool,
    record: Callable[[str, Evaluation], None] | None = None,
) -> dict[str, Evaluation]:
    """:func:`evaluate` every policy without and with obstacle avoidance (labels ``method``
    and ``method+avoid``); times go into ``times``; ``record(label, evaluation)`` is called
    as each finishes."""
    evaluations: dict[str, Evaluation] = {}
    for method, policy in policies.items():
        for avoid in (False, True):
            label = f"{method}{'+avoid' if avoid else ''}"
            t = time.perf_counter()
            say(f"evaluating {label}", progress)
            evaluations[label] = evaluate(
                policy, scene, val_demos, avoid=avoid, settings=settings, modulation=modulation
            )
            times[f"evaluate_{label}_s"] = time.perf_counter() - t
            say(one_line(evaluations[label]), progress)
            if record is not None:
                record(label, evaluations[label])
    return evaluations


def state_recorder(out: Path, state: dict[str, Any]) -> Callable[[str, Evaluation], None]:
    """The ``record`` of :func:`evaluate_methods`: an evaluation's metrics into ``state.json``."""

    def record(label: str, ev: Evaluation) -> None:
        state.setdefault("evaluations", {})[label] = ev.as_dict()
        save_state(out, state, f"evaluate_{label}")

    return record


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
    write_text(out / "metrics.json", json.dumps(jsonable(metrics), indent=2))
    files.append(out / "metrics.json")
    write_text(out / "report.md", render(scene, metrics, [f.name for f in files]))
    files.append(out / "report.md")
    say(f"done: {out / 'report.md'}", progress)
    return ReproduceResult(out, metrics, evaluations, files)


def one_line(ev: Evaluation) -> str:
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


__all__ = [
    "LYAPUNOV_DEFAULTS",
    "MAX_REPAIR_ROUNDS",
    "METHODS",
    "ArmReproduceSettings",
    "ReproduceResult",
    "ReproduceSettings",
    "check_methods",
    "demos_fingerprint",
    "evaluate_methods",
    "load_state",
    "one_line",
    "save_state",
    "say",
    "state_recorder",
    "train_methods",
    "write_results",
]
