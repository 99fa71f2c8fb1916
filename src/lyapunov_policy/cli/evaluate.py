"""``evaluate`` (one policy against validation demonstrations) and ``reproduce`` (the whole
experiment for a scene)."""

from __future__ import annotations

import argparse
import json
from typing import Any

from lyapunov_policy.cli._types import Subparsers
from lyapunov_policy.cli._types import non_negative_int as _non_negative_int


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from lyapunov_policy.demos.dataset import load_demonstrations
    from lyapunov_policy.evaluation.evaluate import evaluate
    from lyapunov_policy.files import write_text
    from lyapunov_policy.policy import load_policy
    from lyapunov_policy.scene.scene import load_scene

    policy = load_policy(args.model)
    scene = load_scene(args.scene)
    demos = load_demonstrations(args.demos)
    ev = evaluate(policy, scene, demos, avoid=args.avoid, max_grid_starts=args.max_grid_starts)
    text = json.dumps(ev.as_dict(), indent=2)
    if args.output:
        write_text(args.output, text)
        print(f"wrote {args.output}")
    else:
        print(text)
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from lyapunov_policy.errors import LyapunovPolicyError
    from lyapunov_policy.experiments.reproduce import reproduce
    from lyapunov_policy.scene.scene import load_scene

    lyap: dict[str, object] = {}
    if args.epochs is not None:
        lyap["epochs"] = args.epochs
    if args.time_budget is not None:
        lyap["time_budget"] = args.time_budget
    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    scene = load_scene(args.scene)
    common: dict[str, Any] = {
        "force": args.force,
        "progress": not args.quiet,
        "workers": args.workers,
        "device": args.device,
        "seed": args.seed,
        "lyapunov": lyap,
        "methods": methods,
    }
    if scene.dimension == 3:  # the arm experiment (Meca500): trajopt in joint space, simulation
        from lyapunov_policy.experiments.reproduce_arm import reproduce_arm

        if args.guarantees:
            raise LyapunovPolicyError(
                f"--guarantees (refinement and certificate) is for 2D scenes; {scene.name!r} is 3D"
            )
        arm = reproduce_arm(
            scene,
            args.output,
            **common,
            demos=args.demos,
            random_starts=args.random_starts,
            mse_from=tuple(args.mse_from),
        )
        print(f"report: {arm.outdir / 'report.md'}")
        return 0
    if args.demos is not None or args.mse_from:
        raise LyapunovPolicyError("--demos and --mse-from are options of the 3D arm experiment")
    result = reproduce(
        scene,
        args.output,
        **common,
        guarantees=args.guarantees,
        refine={} if args.refine_rounds is None else {"rounds": args.refine_rounds},
        certify={} if args.certify_depth is None else {"depth": args.certify_depth},
    )
    print(f"report: {result.outdir / 'report.md'}")
    return 0


def _cmd_plot_mse(args: argparse.Namespace) -> int:
    from lyapunov_policy.experiments.reproduce import load_unit_mse
    from lyapunov_policy.plotting.evaluation import mse_boxplot
    from lyapunov_policy.plotting.scene import save_figure

    errors = dict(load_unit_mse(d) for d in args.outdirs)
    fig, _ = mse_boxplot(errors, title="Unit-vector MSE per method and scene")
    save_figure(fig, args.output)
    print(f"wrote {args.output}")
    return 0


def register(sub: Subparsers) -> None:
    p = sub.add_parser(
        "evaluate",
        help="evaluate a policy: convergence, collisions, Lyapunov conditions, prediction error",
    )
    p.add_argument("model", help="policy file (.lp)")
    p.add_argument("demos", help="validation demonstrations (.npz)")
    p.add_argument("--scene", required=True, help="scene name or TOML path")
    p.add_argument("--avoid", action="store_true", help="wrap the policy in obstacle avoidance")
    p.add_argument("--max-grid-starts", type=int, default=None, help="subsample the dense grid")
    p.add_argument("-o", "--output", help="write the metrics JSON here (default: print)")
    p.set_defaults(func=_cmd_evaluate)

    r = sub.add_parser(
        "reproduce",
        help="the whole experiment: demonstrations, both methods, metrics, figures, report",
    )
    r.add_argument("scene", help="scene name (hallway, cross, shelf) or TOML path")
    r.add_argument("-o", "--output", required=True, help="output directory")
    r.add_argument("--force", action="store_true", help="redo every stage instead of reusing files")
    r.add_argument("--workers", type=int, default=None, help="trajectory-optimization processes")
    r.add_argument("--device", default="cpu", choices=["cpu", "cuda"], help="torch device")
    r.add_argument("--seed", type=int, default=0, help="split, training and evaluation seed")
    r.add_argument("--methods", default="lyapunov,seds", help="comma-separated methods to run")
    r.add_argument("--epochs", type=int, default=None, help="Lyapunov training epoch budget")
    r.add_argument("--time-budget", type=float, default=None, help="Lyapunov training seconds")
    r.add_argument(
        "--guarantees",
        action="store_true",
        help="refine the Lyapunov policy by counterexample-guided demonstrations and certify it "
        "before evaluating it (adds minutes)",
    )
    r.add_argument(
        "--refine-rounds",
        type=_non_negative_int,
        default=None,
        help="with --guarantees (default 2)",
    )
    r.add_argument(
        "--certify-depth",
        type=_non_negative_int,
        default=None,
        help="with --guarantees (default 6)",
    )
    r.add_argument(
        "--demos",
        type=_non_negative_int,
        default=None,
        help="3D arm scenes: plan at most this many grid starts (default: all, about 1200)",
    )
    r.add_argument(
        "--random-starts",
        type=_non_negative_int,
        default=200,
        help="3D arm scenes: random starts above the shelf for the simulation (default 200)",
    )
    r.add_argument(
        "--mse-from",
        nargs="*",
        default=[],
        metavar="OUTDIR",
        help="3D arm scenes: other reproduce output directories whose unit-vector MSE joins the "
        "box plot (e.g. the hallway and cross runs)",
    )
    r.add_argument("--quiet", action="store_true", help="no progress output")
    r.set_defaults(func=_cmd_reproduce)

    b = sub.add_parser(
        "plot-mse", help="box plot of the unit-vector MSE across reproduce output directories"
    )
    b.add_argument("outdirs", nargs="+", help="reproduce output directories (or unit_mse.npz)")
    b.add_argument("-o", "--output", required=True, help="PNG to write")
    b.set_defaults(func=_cmd_plot_mse)
