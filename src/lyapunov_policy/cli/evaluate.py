"""``evaluate`` (one policy against validation demonstrations) and ``reproduce`` (the whole
experiment for a scene)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from lyapunov_policy.cli._conventions import (
    add_avoidance_arguments,
    add_outdir,
    modulation_given,
    modulation_overrides,
    scene_help,
    summarize,
)
from lyapunov_policy.cli._outputs import check_outputs
from lyapunov_policy.cli._types import Subparsers, bounded_int, choice_list
from lyapunov_policy.cli._types import epochs as _epochs
from lyapunov_policy.cli._types import positive_int as _positive_int
from lyapunov_policy.cli._types import seconds as _seconds
from lyapunov_policy.cli._types import seed as _seed
from lyapunov_policy.cli._types import workers as _workers
from lyapunov_policy.cli.rollout import EXIT_FAILED, EXIT_HELP, add_scene_mismatch, failure_line

#: Most refinement rounds (``--refine-rounds``, ``--repair-rounds``) and certificate splits
#: ``reproduce`` accepts.
MAX_ROUNDS = 1000
MAX_DEPTH = 12


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from lyapunov_policy.demos.dataset import load_demonstrations
    from lyapunov_policy.errors import SettingsError
    from lyapunov_policy.evaluation.evaluate import evaluate
    from lyapunov_policy.files import write_text
    from lyapunov_policy.policy import load_policy
    from lyapunov_policy.scene.scene import load_scene

    check_outputs([("--output", args.output, "file")], [args.model, args.demos, args.scene])
    tuned = modulation_given(args)
    if tuned and not args.avoid:
        raise SettingsError(f"{', '.join(tuned)} only apply with --avoid")
    policy = load_policy(args.model)
    scene = load_scene(args.scene)
    demos = load_demonstrations(args.demos)
    ev = evaluate(
        policy,
        scene,
        demos,
        avoid=args.avoid,
        modulation=modulation_overrides(args),
        max_grid_starts=args.max_grid_starts,
        allow_scene_mismatch=args.scene_mismatch == "ok",
    )
    text = json.dumps(ev.as_dict(), indent=2)
    summarize(args, ev.as_dict())
    if args.output:
        write_text(args.output, text)
        print(f"wrote {args.output}")
    elif not args.json:  # --json prints the same object
        print(text)
    f = ev.failures()
    failed = failure_line(f["runs"], f["collided"], f["not_reached"])
    if failed:
        print(failed, file=sys.stderr)
        return EXIT_FAILED
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from lyapunov_policy.errors import LyapunovPolicyError
    from lyapunov_policy.experiments.reproduce import reproduce
    from lyapunov_policy.scene.scene import load_scene

    lyap: dict[str, object] = {}
    if args.epochs is not None:
        lyap["epochs"] = args.epochs
    if args.time_budget is not None:  # a wall budget replaces the default CPU budget
        lyap["time_budget"], lyap["cpu_budget"] = args.time_budget, None
    check_outputs([("--outdir", args.outdir, "directory")], [args.scene])
    methods = args.methods
    scene = load_scene(args.scene)
    common: dict[str, Any] = {
        "force": args.force,
        "progress": not args.quiet,
        "workers": args.workers,
        "device": args.device,
        "seed": args.seed,
        "lyapunov": lyap,
        "methods": methods,
        "modulation": modulation_overrides(args),
    }
    if scene.moving and scene.dimension == 3:  # the arm among moving obstacles
        return _reproduce_arm_moving(args, scene, common)
    if scene.moving:  # moving obstacles: train on the static part, run among the moving ones
        return _reproduce_moving(args, scene, common)
    if scene.dimension == 3:  # the arm experiment (Meca500): trajopt in joint space, simulation
        from lyapunov_policy.experiments.reproduce_arm import reproduce_arm

        robot = None
        if args.robot is not None:  # a URDF in place of the scene's arm (or the Meca500)
            from lyapunov_policy.arm.from_scene import robot_from_scene

            robot = robot_from_scene(scene, args.robot)
        arm = reproduce_arm(
            scene,
            args.outdir,
            **common,
            robot=robot,
            demos=args.demos,
            random_starts=args.random_starts,
            mse_from=tuple(args.mse_from),
            guarantees=args.guarantees,
        )
        print(f"report: {arm.outdir / 'report.md'}")
        _summarize_reproduce(args, arm)
        return 0
    if args.demos is not None or args.mse_from or args.robot is not None:
        raise LyapunovPolicyError(
            "--demos, --mse-from and --robot are options of the 3D arm experiment"
        )
    result = reproduce(
        scene,
        args.outdir,
        **common,
        guarantees=args.guarantees,
        refine={} if args.refine_rounds is None else {"rounds": args.refine_rounds},
        certify={} if args.certify_depth is None else {"depth": args.certify_depth},
        repair_rounds=args.repair_rounds,
    )
    print(f"report: {result.outdir / 'report.md'}")
    _summarize_reproduce(args, result)
    return 0


def _reproduce_moving(args: argparse.Namespace, scene: Any, common: dict[str, Any]) -> int:
    """``reproduce`` of a scene whose obstacles move (:func:`~lyapunov_policy.experiments.
    moving.reproduce_moving`); the flags it cannot honour are refused."""
    from lyapunov_policy.errors import LyapunovPolicyError
    from lyapunov_policy.experiments.moving import MovingSettings, reproduce_moving

    ignored = [
        flag
        for flag, given in (
            ("--guarantees", args.guarantees),
            ("--demos", args.demos is not None),
            ("--mse-from", bool(args.mse_from)),
            ("--robot", args.robot is not None),
        )
        if given
    ]
    if ignored:
        raise LyapunovPolicyError(
            f"{', '.join(ignored)}: not available for scene {scene.name!r}, whose obstacles "
            "move (its reproduce trains on the static part and evaluates among the moving "
            "obstacles)"
        )

    moving = reproduce_moving(
        scene,
        args.outdir,
        force=args.force,
        progress=not args.quiet,
        settings=MovingSettings(modulation=common.pop("modulation")),
        **{k: v for k, v in common.items() if k not in ("force", "progress")},
    )
    print(f"report: {moving['files'][1]}")
    summarize(args, {"scene": scene.name, "outdir": str(args.outdir), **moving})
    return 0


def _reproduce_arm_moving(args: argparse.Namespace, scene: Any, common: dict[str, Any]) -> int:
    """``reproduce`` of a 3D arm scene whose obstacles move (:func:`~lyapunov_policy.
    experiments.arm_moving.reproduce_arm_moving`): trains on the static part (``--demos``,
    ``--methods`` with lyapunov), simulates ``--random-starts`` starts at every speed."""
    from lyapunov_policy.errors import LyapunovPolicyError
    from lyapunov_policy.experiments.arm_moving import ArmMovingSettings, reproduce_arm_moving

    if args.guarantees or args.mse_from:
        raise LyapunovPolicyError(
            f"--guarantees, --mse-from: not available for scene {scene.name!r}, whose obstacles "
            "move (its reproduce trains on the static part and simulates among the moving "
            "obstacles)"
        )
    robot = None
    if args.robot is not None:
        from lyapunov_policy.arm.from_scene import robot_from_scene

        robot = robot_from_scene(scene, args.robot)
    settings = ArmMovingSettings(
        random_starts=args.random_starts, seed=args.seed, modulation=common.pop("modulation")
    )
    moving = reproduce_arm_moving(
        scene,
        args.outdir,
        force=common.pop("force"),
        progress=common.pop("progress"),
        robot=robot,
        settings=settings,
        demos=args.demos,
        **common,
    )
    print(f"report: {moving['files'][1]}")
    summarize(args, {"scene": scene.name, "outdir": str(args.outdir), **moving})
    return 0


def _summarize_reproduce(args: argparse.Namespace, result: Any) -> None:
    m = result.metrics
    summarize(
        args,
        {
            "scene": m.get("scene"),
            "outdir": str(result.outdir),
            "report": str(result.outdir / "report.md"),
            "metrics": str(result.outdir / "metrics.json"),
            "models": m.get("models"),
            "wall_times_s": m.get("wall_times_s"),
            "files": [str(f) for f in result.files],
        },
    )


def _cmd_plot_mse(args: argparse.Namespace) -> int:
    from lyapunov_policy.experiments.reproduce import load_unit_mse
    from lyapunov_policy.plotting.evaluation import mse_boxplot
    from lyapunov_policy.plotting.scene import save_figure

    check_outputs([("--output", args.output, "file")], args.outdirs)
    errors = dict(load_unit_mse(d) for d in args.outdirs)
    fig, _ = mse_boxplot(errors, title="Unit-vector MSE per method and scene")
    save_figure(fig, args.output)
    print(f"wrote {args.output}")
    summarize(args, {"output": str(args.output), "scenes": sorted(errors)})
    return 0


def register(sub: Subparsers) -> None:
    _register_evaluate(sub)
    _register_reproduce(sub)
    _register_plot_mse(sub)


def _register_evaluate(sub: Subparsers) -> None:
    p = sub.add_parser(
        "evaluate",
        help="evaluate a policy: convergence, collisions, Lyapunov conditions, prediction error",
        description="Evaluate a policy against validation demonstrations on a scene (rollouts "
        "from the validation starts and a dense grid). " + EXIT_HELP,
    )
    p.add_argument("model", help="policy file (.lp)")
    p.add_argument("demos", help="validation demonstrations (.npz)")
    p.add_argument("--scene", required=True, help=scene_help())
    p.add_argument("--avoid", action="store_true", help="wrap the policy in obstacle avoidance")
    p.add_argument(
        "--max-grid-starts", type=_positive_int, default=None, help="subsample the dense grid"
    )
    p.add_argument("-o", "--output", help="write the metrics JSON here (default: print)")
    add_scene_mismatch(p)
    add_avoidance_arguments(p, "with --avoid")
    p.set_defaults(func=_cmd_evaluate)


def _register_reproduce(sub: Subparsers) -> None:
    r = sub.add_parser(
        "reproduce",
        help="the whole experiment: demonstrations, both methods, metrics, figures, report",
    )
    r.add_argument("scene", help=scene_help())
    add_outdir(r, "output directory (report.md, metrics.json, models, figures)")
    r.add_argument("--force", action="store_true", help="redo every stage instead of reusing files")
    r.add_argument(
        "--workers", type=_workers, default=None, help="trajectory-optimization processes"
    )
    r.add_argument("--device", default="cpu", choices=["cpu", "cuda"], help="torch device")
    r.add_argument("--seed", type=_seed, default=0, help="split, training and evaluation seed")
    r.add_argument(
        "--methods",
        type=choice_list(("lyapunov", "seds")),
        default=("lyapunov", "seds"),
        help="comma-separated methods to run (lyapunov, seds)",
    )
    r.add_argument("--epochs", type=_epochs, default=None, help="Lyapunov training epoch budget")
    r.add_argument(
        "--time-budget",
        type=_seconds,
        default=None,
        help="Lyapunov training wall seconds (default: 240 s of CPU time)",
    )
    r.add_argument(
        "--guarantees",
        action="store_true",
        help="refine the Lyapunov policy by counterexample-guided demonstrations and certify it "
        "before evaluating it (adds minutes)",
    )
    r.add_argument(
        "--refine-rounds",
        type=bounded_int(0, MAX_ROUNDS),
        default=None,
        help="with --guarantees (default 2)",
    )
    r.add_argument(
        "--certify-depth",
        type=bounded_int(0, MAX_DEPTH),
        default=None,
        help="with --guarantees (default 6)",
    )
    r.add_argument(
        "--repair-rounds",
        type=bounded_int(0, MAX_ROUNDS),
        default=3,
        help="2D scenes: after training, search for stuck runs and minima of V and repair them "
        "by new demonstrations and retraining, at most this many rounds (default 3; 0: off; "
        "skipped with --guarantees)",
    )
    _add_arm_arguments(r)
    add_avoidance_arguments(r, "the +avoid variants")
    r.set_defaults(func=_cmd_reproduce)


def _add_arm_arguments(r: argparse.ArgumentParser) -> None:
    """reproduce's options for the 3D arm scenes."""
    r.add_argument(
        "--demos",
        type=_positive_int,
        default=None,
        help="3D arm scenes: plan at most this many grid starts (default: all, about 1200) "
        "and simulate only from those; the task-space evaluation uses at most 10 dense starts "
        "per demonstration then (a quick look: --demos 60 --random-starts 10)",
    )
    r.add_argument(
        "--random-starts",
        type=_positive_int,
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
    r.add_argument(
        "--robot",
        default=None,
        metavar="URDF",
        help="3D arm scenes: the arm's URDF file (or pybullet_data:REL), in place of the "
        "scene's [robot] urdf (default: the scene's arm, else the Meca500)",
    )


def _register_plot_mse(sub: Subparsers) -> None:
    b = sub.add_parser(
        "plot-mse", help="box plot of the unit-vector MSE across reproduce output directories"
    )
    b.add_argument("outdirs", nargs="+", help="reproduce output directories (or unit_mse.npz)")
    b.add_argument("-o", "--output", required=True, help="figure to write (.pdf, .svg, .png)")
    b.set_defaults(func=_cmd_plot_mse)
