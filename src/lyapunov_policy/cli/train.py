"""``train``: learn a policy (Lyapunov network or SEDS) from a demonstrations file."""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path
from typing import Any

from lyapunov_policy.cli._conventions import STATUS_WORDS, explain, summarize
from lyapunov_policy.cli._outputs import check_outputs
from lyapunov_policy.cli._types import MAX_SECONDS, MAX_WORKERS, bounded_float
from lyapunov_policy.cli._types import bounded_int as _bounded_int
from lyapunov_policy.cli._types import epochs as _epochs
from lyapunov_policy.cli._types import seconds as _seconds
from lyapunov_policy.cli._types import seed as _seed
from lyapunov_policy.limits import MAX_SEDS_COMPONENTS

#: Exit code when training ended with violated Lyapunov constraints (the model is still saved).
EXIT_VIOLATED = 1
#: Default s between checkpoints of a Lyapunov training (``--checkpoint-every``).
CHECKPOINT_EVERY = 60.0


def checkpoint_path(output: str) -> Path:
    """Where ``train -o OUTPUT`` keeps its checkpoint: ``OUTPUT`` with ``.checkpoint.lp``."""
    p = Path(output)
    return p.with_name(f"{p.stem if p.suffix == '.lp' else p.name}.checkpoint.lp")


def _train_seds(args: argparse.Namespace, demos: Any) -> Any:
    """SEDS from the parsed arguments (the Lyapunov-only options are refused)."""
    from lyapunov_policy.errors import TrainingError
    from lyapunov_policy.learning.train import train

    given = [
        name
        for name, value in (
            ("--device", args.device),
            ("--epochs", args.epochs),
            ("--time-budget", args.time_budget),
            ("--resume", args.resume),
            ("--threads", args.threads),
            ("--checkpoint-every", args.checkpoint_every),
        )
        if value is not None
    ]
    if given:
        raise TrainingError(f"{', '.join(given)} apply to --method lyapunov only")
    return train(
        demos,
        method="seds",
        components=args.components,
        seed=args.seed,
        progress=not args.quiet,
    )


def _train_lyapunov(
    args: argparse.Namespace, demos: Any, checkpoint: Any, every: float | None
) -> Any:
    """The Lyapunov learner from the parsed arguments, checkpointing every ``every`` s."""
    from lyapunov_policy.errors import TrainingError
    from lyapunov_policy.learning.train import train

    if args.components is not None:
        raise TrainingError("--components applies to --method seds only")
    kwargs: dict[str, Any] = {
        "device": args.device or "cpu",
        "seed": args.seed,
        "progress": not args.quiet,
        "resume_from": args.resume,
        "epochs": args.epochs,
        "time_budget": args.time_budget,
        "threads": args.threads,
    }
    if every:
        kwargs.update(checkpoint=checkpoint, checkpoint_every=every)
    return train(demos, method="lyapunov", **kwargs)


def _cmd_train(args: argparse.Namespace) -> int:
    from lyapunov_policy.demos.dataset import load_demonstrations

    checkpoint = checkpoint_path(args.output) if args.output else None
    every = CHECKPOINT_EVERY if args.checkpoint_every is None else args.checkpoint_every
    ckpt = str(checkpoint) if args.method == "lyapunov" and every else None
    check_outputs(
        [("--output", args.output, "file"), ("checkpoint", ckpt, "file")],
        [args.demos],
        force=args.force,
    )
    demos = load_demonstrations(args.demos)
    result = (
        _train_seds(args, demos)
        if args.method == "seds"
        else _train_lyapunov(args, demos, checkpoint, every)
    )
    path = result.policy.save(args.output)
    if args.method == "lyapunov" and every and checkpoint is not None:
        with contextlib.suppress(FileNotFoundError):
            checkpoint.unlink()  # the saved model carries the same training state
    if "resume" in result.info:
        print(f"{args.method}: resumed: {result.info['resume']}")
    viol = ", ".join(f"{k} {v}" for k, v in result.violations.items()) or "none"
    print(
        f"{args.method}: status {explain(args.method, result.status)}; violations: {viol}; "
        f"{result.wall_time:.1f} s wall; saved {path}"
    )
    summarize(
        args,
        {
            "method": args.method,
            "status": result.status,
            "status_meaning": STATUS_WORDS[args.method].get(result.status, ""),
            "violations": result.violations,
            "wall_time_s": result.wall_time,
            "output": str(path),
            "resumed": result.info.get("resume"),
        },
    )
    if result.status == "violated":
        print(
            f"lyapunov-policy train: ERROR: constraints are violated on the training data; the "
            f"saved model {path} is not a valid Lyapunov policy (train longer: --epochs, "
            "--time-budget, or --resume it)",
            file=sys.stderr,
        )
        return EXIT_VIOLATED
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser(
        "train",
        help="learn a policy from demonstrations and save it (.lp)",
        description="Fit a Lyapunov network (eq. 13, augmented Lagrangian) or SEDS to a "
        "demonstrations file and save the policy. Prints the status with its meaning "
        "(converged or budget: a usable model, stopped by convergence or at the epoch/time "
        "budget with every constraint satisfied; violated: constraints still violated, not a "
        "valid Lyapunov policy), the constraint violations on the training pairs and the "
        "wall time. "
        f"Exit status: 0 on success; {EXIT_VIOLATED} when the budget ran out with Lyapunov "
        "constraints still violated (the model is saved anyway, loudly flagged, and can be "
        "resumed); 2 on bad input (nothing is written); 130 when interrupted (Ctrl-C, "
        "SIGTERM). A Lyapunov training saves a checkpoint OUTPUT.checkpoint.lp every "
        "--checkpoint-every s (removed at the end): after a kill, continue it with "
        "--resume OUTPUT.checkpoint.lp.",
    )
    p.add_argument("demos", help="demonstrations file (.npz, from `lyapunov-policy collect`)")
    p.add_argument("-o", "--output", required=True, help="policy file to write (.lp)")
    p.add_argument(
        "--method", choices=("lyapunov", "seds"), default="lyapunov", help="default: lyapunov"
    )
    p.add_argument("--device", choices=("cpu", "cuda"), help="lyapunov: torch device (cpu)")
    p.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    p.add_argument("--epochs", type=_epochs, help="lyapunov: maximum epochs")
    p.add_argument(
        "--time-budget", type=_seconds, help=f"lyapunov: wall-time budget, s (<= {MAX_SECONDS:g})"
    )
    p.add_argument(
        "--threads", type=_bounded_int(1, MAX_WORKERS), help="lyapunov: torch CPU threads"
    )
    p.add_argument(
        "--components",
        type=_bounded_int(1, MAX_SEDS_COMPONENTS),
        help="seds: number of Gaussians K",
    )
    p.add_argument(
        "--resume",
        help="lyapunov: continue training this model file (.lp; it may be the output: the "
        "model is then continued in place)",
    )
    p.add_argument(
        "--checkpoint-every",
        type=bounded_float(0.0, MAX_SECONDS),
        help=f"lyapunov: s between checkpoints (default {CHECKPOINT_EVERY:g}; 0: none)",
    )
    p.add_argument("--force", action="store_true", help="allow the output to replace an input file")
    p.set_defaults(func=_cmd_train)
