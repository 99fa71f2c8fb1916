"""``train``: learn a policy (Lyapunov network or SEDS) from a demonstrations file."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from lyapunov_policy.cli._types import positive_float as _positive_float
from lyapunov_policy.cli._types import positive_int as _positive_int

#: Exit code when training ended with violated Lyapunov constraints (the model is still saved).
EXIT_VIOLATED = 1


def _cmd_train(args: argparse.Namespace) -> int:
    from lyapunov_policy.demos.dataset import load_demonstrations
    from lyapunov_policy.errors import TrainingError
    from lyapunov_policy.learning.train import train

    demos = load_demonstrations(args.demos)
    if args.method == "seds":
        given = [
            name
            for name, value in (
                ("--device", args.device),
                ("--epochs", args.epochs),
                ("--time-budget", args.time_budget),
                ("--resume", args.resume),
                ("--threads", args.threads),
            )
            if value is not None
        ]
        if given:
            raise TrainingError(f"{', '.join(given)} apply to --method lyapunov only")
        result = train(
            demos,
            method="seds",
            components=args.components,
            seed=args.seed,
            progress=not args.quiet,
        )
    else:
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
        result = train(demos, method="lyapunov", **kwargs)
    path = result.policy.save(args.output)
    viol = ", ".join(f"{k} {v}" for k, v in result.violations.items()) or "none"
    print(
        f"{args.method}: status {result.status}; violations: {viol}; "
        f"{result.wall_time:.1f} s wall; saved {path}"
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
        "demonstrations file and save the policy. Prints the status (converged, budget or "
        "violated), the constraint violations on the training pairs and the wall time. "
        f"Exit status: 0 on success; {EXIT_VIOLATED} when the budget ran out with Lyapunov "
        "constraints still violated (the model is saved anyway, loudly flagged, and can be "
        "resumed); 2 on bad input.",
    )
    p.add_argument("demos", help="demonstrations file (.npz, from `lyapunov-policy collect`)")
    p.add_argument("-o", "--output", required=True, help="policy file to write (.lp)")
    p.add_argument(
        "--method", choices=("lyapunov", "seds"), default="lyapunov", help="default: lyapunov"
    )
    p.add_argument("--device", choices=("cpu", "cuda"), help="lyapunov: torch device (cpu)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--epochs", type=_positive_int, help="lyapunov: maximum epochs")
    p.add_argument("--time-budget", type=_positive_float, help="lyapunov: wall-time budget, s")
    p.add_argument("--threads", type=_positive_int, help="lyapunov: torch CPU threads")
    p.add_argument("--components", type=_positive_int, help="seds: number of Gaussians K")
    p.add_argument("--resume", help="lyapunov: continue training this model file (.lp)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_train)
