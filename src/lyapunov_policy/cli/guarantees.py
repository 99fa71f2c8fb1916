"""``falsify``, ``certify``, ``refine``: counterexamples, a sound certificate and the
counterexample-guided refinement loop (``docs/guarantees.md``)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from lyapunov_policy.cli._types import non_negative_int as _non_negative_int
from lyapunov_policy.cli._types import positive as _positive

#: Exit code of ``falsify`` when counterexamples were found (the report is still written).
EXIT_FOUND = 1
#: ``certify.BOUNDS``, spelled out so that building the parser does not import torch.
CERTIFY_BOUNDS = ("taylor", "interval")


def _load(model: str, scene_name: str) -> tuple[Any, Any]:
    from lyapunov_policy.policy import load_policy
    from lyapunov_policy.scene.scene import load_scene

    return load_policy(model), load_scene(scene_name)


def _falsify_overrides(args: argparse.Namespace) -> dict[str, Any]:
    return {
        "grid_step": args.grid_step,
        "max_rollouts": args.max_rollouts,
        "seed": args.seed,
    }


def _cmd_falsify(args: argparse.Namespace) -> int:
    from lyapunov_policy.guarantees.falsify import falsify

    policy, scene = _load(args.model, args.scene)
    result = falsify(policy, scene, **_falsify_overrides(args))
    counts = ", ".join(f"{k} {v}" for k, v in result.counts().items())
    print(
        f"falsify {scene.name}: {len(result)} counterexamples ({counts}) from "
        f"{result.n_grid} grid points and {result.n_rollouts} rollouts in {result.elapsed:.1f} s"
    )
    if args.output:
        print(f"wrote {result.save(args.output)}")
    return EXIT_FOUND if result.found else 0


def _cmd_certify(args: argparse.Namespace) -> int:
    from lyapunov_policy.files import atomic_path
    from lyapunov_policy.guarantees.certify import certify
    from lyapunov_policy.plotting.certificate import plot_certificate

    policy, scene = _load(args.model, args.scene)
    cert = certify(
        policy,
        scene,
        depth=args.depth,
        boundary_depth=args.boundary_depth,
        cell_size=args.cell_size,
        bound=args.bound,
        progress=not args.quiet,
    )
    summary = cert.summary()
    counts = ", ".join(f"{k} {v}" for k, v in summary["counts"].items())
    print(
        f"certify {scene.name}: {100 * summary['certified_fraction']:.3f}% of the free cells "
        f"certified (at least {100 * summary['certified_fraction_lower']:.3f}% of the free "
        f"area, boundary cells counted as free); rho {cert.rho:.6g} (region of attraction "
        f"{100 * summary['region_of_attraction_fraction']:.2f}% of the free area), "
        f"rho_sublevel {cert.rho_sublevel:.6g}; leaves: {counts}; {cert.elapsed:.1f} s"
    )
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    cert.save(out / "certificate.json")
    if scene.dimension == 2:
        plot_certificate(cert, scene, policy, path=str(out / "certificate.png"))
    with atomic_path(out / "certificate_summary.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=1), encoding="utf-8")
    print(f"wrote {out}/certificate.json, certificate_summary.json and certificate.png")
    return 0


def _cmd_refine(args: argparse.Namespace) -> int:
    from lyapunov_policy.demos.dataset import load_demonstrations
    from lyapunov_policy.errors import ModelFileError
    from lyapunov_policy.files import atomic_path
    from lyapunov_policy.guarantees.refine import refine
    from lyapunov_policy.learning.lyapunov import LyapunovPolicy

    policy, scene = _load(args.model, args.scene)
    if not isinstance(policy, LyapunovPolicy):
        raise ModelFileError(f"{args.model}: refine needs a lyapunov model, got {policy.kind!r}")
    demos = load_demonstrations(args.demos)
    result = refine(
        policy,
        scene,
        demos,
        rounds=args.rounds,
        time_budget=args.time_budget,
        max_starts=args.max_starts,
        epochs=args.epochs,
        seed=args.seed,
        kinds=tuple(args.kinds) if args.kinds else None,
        falsify_with=_falsify_overrides(args),
        progress=not args.quiet,
    )
    for row in result.rounds:
        print(
            f"round {row['round']}: {row['total']} counterexamples {row['counterexamples']}; "
            f"{row['starts']} starts, {row['planned']} demonstrations added, "
            f"training {row['train_status']}; {row['time']:.1f} s"
        )
    print(
        f"refine {scene.name}: {result.status}; {result.demonstrations_added} demonstrations "
        f"added; final counterexamples {result.final.counts()}; {result.wall_time:.1f} s"
    )
    path = result.policy.save(args.output)
    print(f"wrote {path}")
    if args.demos_output:
        print(f"wrote {result.demos.save(args.demos_output)}")
    if args.report:
        with atomic_path(args.report, suffix=".json") as tmp:
            tmp.write_text(json.dumps(result.summary(), indent=1), encoding="utf-8")
        print(f"wrote {args.report}")
    return 0


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("model", help="policy file (.lp)")
    p.add_argument("--scene", required=True, help="built-in scene name or scene .toml")


def _falsify_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--grid-step", type=_positive(float), help="m (default: the dense grid)")
    p.add_argument(
        "--max-rollouts", type=_positive(int), default=2000, help="rollouts (default 2000)"
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")


def register(sub: Any) -> None:
    from lyapunov_policy.guarantees.falsify import KINDS

    p = sub.add_parser(
        "falsify",
        help="search the free workspace for counterexamples to stability",
        description="Dense grid plus adversarial search for V <= 0, critical points of V, "
        "violations of V(x + dt·π(x)) <= (1 − ε)V(x), and modulated rollouts that get stuck, "
        f"leave the limits or collide. Exit status {EXIT_FOUND} when any is found.",
    )
    _common(p)
    _falsify_options(p)
    p.add_argument("-o", "--output", help="write the counterexamples here (.json)")
    p.set_defaults(func=_cmd_falsify)

    p = sub.add_parser(
        "certify",
        help="prove V > 0 and the discrete decrease on cells of the free workspace",
        description="Interval bounds of V, its gradient and its Hessian through the network "
        "(second-order Taylor forms) over adaptively refined cells; writes certificate.json, "
        "certificate_summary.json and certificate.png.",
    )
    _common(p)
    p.add_argument("-o", "--output", default="certificate", help="output folder")
    p.add_argument("--depth", type=_non_negative_int, default=6, help="splits (default 6)")
    p.add_argument(
        "--boundary-depth",
        type=_non_negative_int,
        default=2,
        help="further splits of cells on an obstacle's boundary (default 2)",
    )
    p.add_argument(
        "--bound",
        choices=CERTIFY_BOUNDS,
        default="taylor",
        help="cell bounds: second-order Taylor forms (default) or first-order intervals",
    )
    p.add_argument("--cell-size", type=_positive(float), help="base cell side, m")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_certify)

    p = sub.add_parser(
        "refine",
        help="add demonstrations from counterexamples and retrain until none is found",
        description="Falsify, plan demonstrations from the clustered counterexamples, retrain "
        "from the current weights; repeat until clean or the budget is spent.",
    )
    _common(p)
    p.add_argument("--demos", required=True, help="the model's training demonstrations (.npz)")
    p.add_argument("-o", "--output", required=True, help="refined policy file (.lp)")
    p.add_argument("--demos-output", help="write the augmented demonstrations (.npz)")
    p.add_argument("--report", help="write the per-round report (.json)")
    p.add_argument("--rounds", type=_non_negative_int, default=5, help="default 5")
    p.add_argument("--time-budget", type=_positive(float), help="s of wall time")
    p.add_argument("--max-starts", type=_positive(int), default=20, help="per round")
    p.add_argument("--epochs", type=_positive(int), default=300, help="per round")
    p.add_argument(
        "--kinds",
        nargs="+",
        choices=KINDS,
        help="counterexample kinds that seed demonstrations (default: all)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _falsify_options(p)
    p.set_defaults(func=_cmd_refine)
