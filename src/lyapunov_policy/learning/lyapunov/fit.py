"""Training of the Lyapunov function (eq. 13): the driver :func:`fit_lyapunov` and resuming.

The problem (augmented Lagrangian of the two constraints per training pair), the optional
workspace and guide conditions and the goal radius are derived in docs/learning.md.
"""

from __future__ import annotations

import math
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.errors import ModelFileError
from lyapunov_policy.files import fingerprint
from lyapunov_policy.learning.lyapunov.conditions import Guide, guide_box, workspace_points
from lyapunov_policy.learning.lyapunov.network import LyapunovNet
from lyapunov_policy.learning.lyapunov.pairs import PairData, check_demos, extent_box, prepare_pairs
from lyapunov_policy.learning.lyapunov.policy import LyapunovPolicy
from lyapunov_policy.learning.lyapunov.settings import (
    LyapunovSettings,
    default_hidden,
    lyapunov_settings,
)
from lyapunov_policy.learning.lyapunov.trainer import Trainer, resolve_device
from lyapunov_policy.learning.lyapunov.violations import count_violations
from lyapunov_policy.learning.lyapunov.weights import FloatArray
from lyapunov_policy.learning.result import TrainResult
from lyapunov_policy.learning.speed import default_speed
from lyapunov_policy.log import get_logger
from lyapunov_policy.policy import SpeedProfile, load_policy

#: s between checkpoints when a checkpoint file is given and ``checkpoint_every`` is not.
DEFAULT_CHECKPOINT_EVERY = 60.0
logger = get_logger(__name__)


def fit_lyapunov(
    demos: Demonstrations,
    settings: LyapunovSettings | None = None,
    device: str = "cpu",
    seed: int = 0,
    progress: bool = True,
    resume_from: str | Path | LyapunovPolicy | None = None,
    checkpoint: str | Path | None = None,
    **overrides: Any,
) -> TrainResult:
    """Learn V from ``demos`` (eq. 13) and return the gradient policy in a TrainResult.

    The problem, the augmented Lagrangian and the two optional workspace conditions are
    described in the docstring of this module. ``overrides`` are settings by flat name
    (:class:`~.settings.LyapunovSettings`); a bad or unknown one raises
    :class:`~lyapunov_policy.errors.SettingsError`.

    Stopping: ``"converged"`` once the checked constraints hold on every pair and the epoch
    objective has not improved by more than ``tol`` for ``patience`` epochs; otherwise at the
    budget (``epochs``, ``time_budget``). The returned policy is the feasible epoch with the
    lowest objective (``"budget"``), or the last epoch when none was feasible (``"violated"``,
    with a warning and a line on stderr: such a V is not a Lyapunov function of the data).
    Violations are recounted in float64 on the returned policy.

    ``seed`` fixes the initial weights and the batch order: on CPU the same seed gives
    bit-identical results, unless ``time_budget`` stops the run. ``resume_from`` (a policy or
    a model file) continues from its weights, scale, speed profile and settings (``overrides``
    still apply); if it carries the training state of the same data (multipliers, μ, Adam
    moments, epoch), the run continues exactly where it stopped; ``epochs`` counts the epochs
    of this call.

    ``checkpoint``: a model file written (atomically) every ``checkpoint_every`` s of wall
    time (a setting; default 60 s when ``checkpoint`` is given) with the last iterate and its
    full training state, so a killed run resumes from it with ``resume_from=checkpoint``
    (exactly, up to the convergence bookkeeping); it is left in place at the end.

    Bad input raises :class:`DatasetError` (non-finite values, demonstrations that do not end
    at the goal — see ``end_tolerance`` — or no usable pair); zero-length velocities are dropped
    from the direction term and counted in ``info``; a non-finite loss raises
    :class:`TrainingError`; a resumed model of another dimension, goal or architecture raises
    :class:`ModelFileError`. ``device="cuda"`` without CUDA raises :class:`TrainingError`.
    """
    t_start, cpu_start = time.perf_counter(), time.process_time()
    run = _setup(demos, settings, device, seed, resume_from, overrides)
    run.cpu_start = cpu_start
    loop = _Loop(epoch=run.epoch0)
    saver = None if checkpoint is None else _Checkpoint(Path(checkpoint), run, seed, t_start)
    _train(run, loop, seed, progress, t_start, saver)
    return _result(run, loop, seed, time.perf_counter() - t_start)


# ---------------------------------------------------------------------------------------------
# Setup
# ---------------------------------------------------------------------------------------------


@dataclass
class _Run:
    """Everything one call of :func:`fit_lyapunov` trains with."""

    demos: Demonstrations
    s: LyapunovSettings
    scale: float  # m, the normalisation length s
    hidden: tuple[int, ...]
    speed: SpeedProfile
    data: PairData
    fingerprint: str
    net: LyapunovNet  # the network being trained (training dtype)
    trainer: Trainer
    info: dict[str, Any]
    n_workspace: int  # workspace points (0: the condition is off)
    epoch0: int = 0  # epochs trained before this call
    elapsed0: float = 0.0  # s of training before this call
    cpu_start: float = 0.0  # process CPU time (s) at the start of this call


@dataclass
class _Loop:
    """The bookkeeping of the epoch loop."""

    epoch: int
    history: list[dict[str, float]] = field(default_factory=list)
    best: dict[str, Any] | None = None  # the feasible epoch with the lowest objective
    best_tracked: float = math.inf  # the objective level that counts as progress
    since_improvement: int = 0
    stop_reason: str = "epochs"


def _setup(
    demos: Demonstrations,
    settings: LyapunovSettings | None,
    device: str,
    seed: int,
    resume_from: str | Path | LyapunovPolicy | None,
    overrides: dict[str, Any],
) -> _Run:
    """Check the input, prepare the pairs and the conditions, build the network and trainer."""
    dev = resolve_device(device)
    resumed = None if resume_from is None else _resumed_policy(resume_from, demos)
    base = settings if settings is not None else (resumed.settings if resumed else None)
    s = lyapunov_settings(base, **overrides)
    scale, hidden, speed = _geometry(demos, s, resumed)
    if s.speed.learned_speed and resumed is None:
        from lyapunov_policy.learning.learned_speed import fit_learned_speed

        speed = fit_learned_speed(demos, speed, s.speed, seed)
    check_demos(demos, s.constraints.end_tolerance, scale)
    data = prepare_pairs(demos, demos.goal, scale, s.constraints.goal_radius)
    n_pairs = int(data.pair_row.size)
    batch_size = s.optimiser.batch_size or int(np.clip(n_pairs // 8, 256, 2048))

    dtype = torch.float32 if s.network.dtype == "float32" else torch.float64
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = LyapunovNet(demos.goal, scale, hidden, dtype=dtype)
    if s.network.init_gain != 1.0:
        first = net.hidden_layers[0]
        assert isinstance(first, torch.nn.Linear)
        with torch.no_grad():
            first.weight.mul_(s.network.init_gain)
            first.bias.mul_(s.network.init_gain)
    info: dict[str, Any] = dict(data.counts)
    info.update(seed=seed, device=str(dev), scale=scale, batch_size=batch_size)
    x_ws = workspace_points(demos, s)  # (N, d) m
    if len(x_ws):
        info["workspace_points"] = len(x_ws)
    u_ws = (x_ws - demos.goal) / scale
    guide = None
    if s.guide.points:
        g_lo, g_hi = guide_box(demos, s)
        lower, upper = (g_lo - demos.goal) / scale, (g_hi - demos.goal) / scale
        guide = Guide(data, lower, upper, s.guide.lookahead)
    trainer = Trainer(net.to(dev), data, s, dev, dtype, batch_size, u_ws, guide)
    run = _Run(
        demos,
        s,
        scale,
        hidden,
        speed,
        data,
        _data_fingerprint(demos),
        net,
        trainer,
        info,
        len(x_ws),
    )
    if resumed is not None:
        _restore(run, resumed)
    return run


def _data_fingerprint(demos: Demonstrations) -> str:
    """sha256 (64 hex digits) of the training data, as resume checkpoints store it."""
    return fingerprint(demos.positions, demos.velocities, demos.lengths, demos.goal)


def _geometry(
    demos: Demonstrations, s: LyapunovSettings, resumed: LyapunovPolicy | None
) -> tuple[float, tuple[int, ...], SpeedProfile]:
    """The scale s (m), the hidden widths and the speed profile: the resumed model's, else
    from the data (s: the largest side of the data ∪ goal ∪ scene box)."""
    lo, hi, scene = extent_box(demos)
    extent = float(np.max(hi - lo))
    hidden = s.network.hidden
    if resumed is not None:
        if hidden is not None and tuple(hidden) != tuple(resumed.hidden):
            raise ModelFileError(
                f"hidden={hidden} does not match the resumed model's {resumed.hidden}"
            )
        return resumed.scale, resumed.hidden, resumed.speed
    speed = default_speed(demos, scene, s.speed.max_speed, s.speed.taper_radius)
    return (extent if extent > 0 else 1.0), hidden or default_hidden(demos.dimension), speed


def _resumed_policy(
    resume_from: str | Path | LyapunovPolicy, demos: Demonstrations
) -> LyapunovPolicy:
    """The policy to resume (loaded from a file if need be), checked against ``demos``."""
    if isinstance(resume_from, LyapunovPolicy):
        resumed = resume_from
    else:
        loaded = load_policy(resume_from)
        if not isinstance(loaded, LyapunovPolicy):
            raise ModelFileError(
                f"{resume_from}: a {loaded.kind!r} model cannot be resumed as a Lyapunov model"
            )
        resumed = loaded
    if resumed.dimension != demos.dimension:
        raise ModelFileError(
            f"the resumed model is {resumed.dimension}D but the demonstrations are "
            f"{demos.dimension}D"
        )
    if not np.allclose(resumed.goal, demos.goal, rtol=0, atol=1e-9 * resumed.scale):
        raise ModelFileError(
            f"the resumed model's goal {resumed.goal.tolist()} differs from the "
            f"demonstrations' goal {demos.goal.tolist()}"
        )
    return resumed


def _restore(run: _Run, resumed: LyapunovPolicy) -> None:
    """Continue from ``resumed``: its full training state when it belongs to these data,
    else only its weights."""
    ts = resumed.training_state
    n_pairs = int(run.data.pair_row.size)
    if ts is not None and ts.fingerprint == run.fingerprint and ts.lambda_decrease.size == n_pairs:
        run.trainer.restore(ts)
        run.epoch0, run.elapsed0 = ts.epoch, ts.elapsed
        run.info["resume"] = f"full training state (same data) from epoch {run.epoch0}"
    else:
        run.net.load_arrays(resumed.weights())
        run.info["resume"] = "weights only (no training state for these data)"


# ---------------------------------------------------------------------------------------------
# The epoch loop
# ---------------------------------------------------------------------------------------------


@dataclass
class _Checkpoint:
    """Writes the last iterate with its training state to ``path`` every ``every`` s."""

    path: Path
    run: _Run
    seed: int
    t_start: float
    every: float = DEFAULT_CHECKPOINT_EVERY
    last: float = field(default_factory=time.perf_counter)

    def __post_init__(self) -> None:
        self.every = self.run.s.optimiser.checkpoint_every or DEFAULT_CHECKPOINT_EVERY

    def maybe_save(self, epoch: int) -> None:
        now = time.perf_counter()
        if now - self.last < self.every:
            return
        run = self.run
        state = run.trainer.state(epoch, run.fingerprint, run.elapsed0 + now - self.t_start)
        policy = LyapunovPolicy.from_weights(
            run.demos.goal, run.scale, run.hidden, state.weights, run.speed, run.s, state
        )
        policy.info = {"status": "checkpoint", "epochs": epoch, "seed": self.seed}
        policy.save(self.path)
        self.last = time.perf_counter()


def _train(
    run: _Run,
    loop: _Loop,
    seed: int,
    progress: bool,
    t_start: float,
    checkpoint: _Checkpoint | None = None,
) -> None:
    """Run epochs until convergence or the budget, with a progress bar and ``threads``;
    ``checkpoint`` saves the run every so often."""
    from tqdm import tqdm

    s = run.s
    threads_before = torch.get_num_threads()
    if s.network.threads is not None:
        torch.set_num_threads(s.network.threads)
    bar = tqdm(
        total=s.optimiser.epochs,
        desc="lyapunov",
        unit="epoch",
        disable=None if progress else True,
        file=sys.stderr,
        dynamic_ncols=True,
        leave=False,
    )
    try:
        for _ in range(s.optimiser.epochs):
            if s.optimiser.lr_final is not None:
                run.trainer.set_lr(_scheduled_lr(run, loop, t_start))
            row = _epoch(run, loop, seed, t_start)
            if checkpoint is not None:
                checkpoint.maybe_save(loop.epoch)
            bar.update(1)
            bar.set_postfix(_postfix(row, run))
            if _converged(run, loop, row):
                loop.stop_reason = "converged"
                break
            if s.optimiser.time_budget is not None and row["time"] >= s.optimiser.time_budget:
                loop.stop_reason = "time"
                break
            cpu = s.optimiser.cpu_budget
            if cpu is not None and time.process_time() - run.cpu_start >= cpu:
                loop.stop_reason = "time"
                break
    finally:
        bar.close()
        torch.set_num_threads(threads_before)


def _scheduled_lr(run: _Run, loop: _Loop, t_start: float) -> float:
    """The cosine schedule of ``lr_final``: lr_f + (lr − lr_f)(1 + cos πf)/2, f ∈ [0, 1] the
    used share of the budget nearest its end (this call's epochs, wall time, CPU time)."""
    opt = run.s.optimiser
    assert opt.lr_final is not None
    used = [(loop.epoch - run.epoch0) / max(opt.epochs, 1)]
    if opt.time_budget is not None:
        used.append((time.perf_counter() - t_start) / opt.time_budget)
    if opt.cpu_budget is not None:
        used.append((time.process_time() - run.cpu_start) / opt.cpu_budget)
    f = min(max(used), 1.0)
    return opt.lr_final + 0.5 * (opt.lr - opt.lr_final) * (1.0 + math.cos(math.pi * f))


def _epoch(run: _Run, loop: _Loop, seed: int, t_start: float) -> dict[str, float]:
    """One epoch of Adam, then the multiplier update; appends and returns its history row."""
    trainer, epoch = run.trainer, loop.epoch
    guide_rng = np.random.default_rng([seed, epoch, 1]) if trainer.guide is not None else None
    loss, objective = trainer.run_epoch(np.random.default_rng([seed, epoch]), epoch, guide_rng)
    n_pos, n_dec, n_ws, violation = trainer.check_and_update()
    loop.epoch += 1
    row = {
        "epoch": float(loop.epoch),
        "loss": loss,
        "objective": objective,
        "violations_positivity": float(n_pos),
        "violations_decrease": float(n_dec),
        "max_violation": violation,
        "mu": float(trainer.mu),
        "time": time.perf_counter() - t_start,
    }
    if run.n_workspace:
        row["violations_workspace"] = float(n_ws)
    if trainer.guide is not None:
        row["guide_violation_fraction"] = trainer.guide_bad
    loop.history.append(row)
    return row


def _postfix(row: dict[str, float], run: _Run) -> dict[str, str]:
    """The progress bar's summary of an epoch."""
    n_pos, n_dec = int(row["violations_positivity"]), int(row["violations_decrease"])
    viol = f"{n_pos}+{n_dec}"
    if run.n_workspace:
        viol += f"+{int(row['violations_workspace'])}"
    return {
        "loss": f"{row['loss']:.4f}",
        "obj": f"{row['objective']:.4f}",
        "viol": viol,
        "mu": f"{row['mu']:.3g}",
    }


def _converged(run: _Run, loop: _Loop, row: dict[str, float]) -> bool:
    """Track the best feasible epoch; True once the objective stalled for ``patience``."""
    feasible = (
        row["violations_positivity"] == 0
        and row["violations_decrease"] == 0
        and row.get("violations_workspace", 0.0) == 0
    )
    if not feasible:
        return False
    objective, epoch = row["objective"], loop.epoch
    if "first_feasible_epoch" not in run.info:
        run.info.update(first_feasible_epoch=epoch, time_to_feasible=row["time"])
    if loop.best is None or objective < loop.best["objective"]:
        loop.best = {"objective": objective, "epoch": epoch, "weights": run.net.arrays()}
    if objective < loop.best_tracked - run.s.optimiser.tol:
        loop.best_tracked, loop.since_improvement = objective, 0
    else:
        loop.since_improvement += 1
    return loop.since_improvement >= run.s.optimiser.patience


# ---------------------------------------------------------------------------------------------
# The result
# ---------------------------------------------------------------------------------------------


def _result(run: _Run, loop: _Loop, seed: int, wall: float) -> TrainResult:
    """The best feasible (else the last) epoch as a policy, its recounted violations, status."""
    training_state = run.trainer.state(loop.epoch, run.fingerprint, run.elapsed0 + wall)
    weights: dict[str, FloatArray] = (
        loop.best["weights"] if loop.best is not None else training_state.weights
    )
    policy = LyapunovPolicy.from_weights(
        run.demos.goal, run.scale, run.hidden, weights, run.speed, run.s, training_state
    )
    violations = count_violations(policy, run.demos, run.s.constraints.epsilon)
    if violations["positivity"] or violations["decrease"] or violations.get("workspace", 0):
        status = "violated"
    else:
        status = "converged" if loop.stop_reason == "converged" else "budget"
    info = run.info
    info.setdefault("first_feasible_epoch", None)
    info.setdefault("time_to_feasible", None)
    info.update(
        status=status,
        stop_reason=loop.stop_reason,
        epochs=loop.epoch - run.epoch0,
        total_epochs=loop.epoch,
        best_epoch=loop.best["epoch"] if loop.best is not None else None,
        mu=float(run.trainer.mu),
    )
    policy.info = {"status": status, "violations": violations, "epochs": loop.epoch, "seed": seed}
    if status == "violated":
        _warn_violated(run, loop.stop_reason, violations)
    return TrainResult(policy, status, loop.history, violations, wall, info)


def _warn_violated(run: _Run, stop_reason: str, violations: dict[str, int]) -> None:
    """Say loudly (stderr and a RuntimeWarning) that the learned V is not a Lyapunov
    function of the data."""
    n_pairs = int(run.data.pair_row.size)
    msg = (
        f"Lyapunov training ended ({stop_reason}) with {violations['positivity']} positivity "
        f"and {violations['decrease']} decrease violations on {n_pairs} training pairs"
        + (
            f" and {violations['workspace']} workspace violations on {run.n_workspace} points"
            if run.n_workspace
            else ""
        )
        + ": the learned V is NOT a valid Lyapunov function of the data (raise "
        "epochs/time_budget)"
    )
    logger.warning("lyapunov-policy: WARNING: %s", msg)
    warnings.warn(msg, RuntimeWarning, stacklevel=4)
