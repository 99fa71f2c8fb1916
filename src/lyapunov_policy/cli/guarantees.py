"""``falsify``, ``certify``, ``refine``: counterexamples, a sound certificate and the
counterexample-guided refinement loop (``docs/guarantees.md``)."""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path
from typing import Any

from lyapunov_policy.cli._conventions import (
    add_outdir,
    explain,
    explain_counts,
    scene_help,
    summarize,
)
from lyapunov_policy.cli._outputs import check_outputs
from lyapunov_policy.cli._types import bounded_int, finite_positive_float
from lyapunov_policy.cli._types import epochs as _epochs
from lyapunov_policy.cli._types import positive as _positive
from lyapunov_policy.cli._types import seconds as _seconds
from lyapunov_policy.cli._types import seed as _seed
from lyapunov_policy.cli.rollout import add_scene_mismatch
from lyapunov_policy.errors import DatasetError, FalsifyError
from lyapunov_policy.limits import MAX_GRID_POINTS

#: Exit code of ``falsify`` when counterexamples were found (the report is still written).
EXIT_FOUND = 1
#: ``certify.BOUNDS``, spelled out so that building the parser does not import torch.
CERTIFY_BOUNDS = ("taylor", "interval")
#: ``certify.LINEAR_MODES``, spelled out for the same reason.
CERTIFY_LINEAR = ("fallback", "always", "off")
#: Most splits of ``certify --depth`` (4^depth cells per base cell in 2D, 8^depth in 3D) and
#: of ``--boundary-depth``; most refinement rounds.
MAX_DEPTH = 12
MAX_BOUNDARY_DEPTH = 8
MAX_ROUNDS = 1000
#: Most adversarial rollouts of one falsification.
MAX_ROLLOUTS = 1_000_000
#: ``certify``'s run directory inside ``--outdir`` unless ``--run-dir`` says otherwise.
RUN_DIR = "certify_run"
#: Most cells ``certify --max-cells`` accepts, and most GB of ``--max-memory``.
MAX_CELLS = 10**9
MAX_CELL_BATCH = 1_000_000
MAX_MEMORY_GB = 1024.0


def _load(model: str, scene_name: str, mismatch: str = "error") -> tuple[Any, Any]:
    from lyapunov_policy.policy import check_scene, load_policy
    from lyapunov_policy.scene.scene import load_scene

    policy, scene = load_policy(model), load_scene(scene_name)
    check_scene(policy, scene, allow_mismatch=mismatch == "ok")
    return policy, scene


def _check_grid(scene: Any, step: float | None) -> None:
    """Refuse a ``--grid-step`` whose grid over the scene exceeds ``limits.MAX_GRID_POINTS``."""
    if step is None:
        return
    extent = scene.upper - scene.lower  # (d,) m
    points = 1.0
    for side in extent:
        points *= float(side) // step + 1
    if points > MAX_GRID_POINTS:
        raise FalsifyError(
            f"--grid-step {step:g} m implies {points:.3g} grid points over scene "
            f"{scene.name!r} (at most {MAX_GRID_POINTS:,}): use a coarser step"
        )


def _falsify_overrides(args: argparse.Namespace) -> dict[str, Any]:
    return {
        "grid_step": args.grid_step,
        "max_rollouts": args.max_rollouts,
        "seed": args.seed,
    }


def _cmd_falsify(args: argparse.Namespace) -> int:
    from lyapunov_policy.guarantees.falsify import falsify

    check_outputs([("--output", args.output, "file")], [args.model, args.scene])
    policy, scene = _load(args.model, args.scene, args.scene_mismatch)
    _check_grid(scene, args.grid_step)
    result = falsify(policy, scene, **_falsify_overrides(args))
    counts = explain_counts("falsify", result.counts())
    print(
        f"falsify {scene.name}: {len(result)} counterexamples ({counts}) from "
        f"{result.n_grid} grid points and {result.n_rollouts} rollouts in {result.elapsed:.1f} s"
    )
    if args.output:
        print(f"wrote {result.save(args.output)}")
    summarize(
        args,
        {
            "scene": scene.name,
            "counterexamples": len(result),
            "counts": result.counts(),
            "grid_points": result.n_grid,
            "rollouts": result.n_rollouts,
            "elapsed_s": result.elapsed,
            "output": args.output,
        },
    )
    return EXIT_FOUND if result.found else 0


def _cmd_certify(args: argparse.Namespace) -> int:
    from lyapunov_policy.files import atomic_path
    from lyapunov_policy.guarantees.certify import certify
    from lyapunov_policy.plotting.certificate import plot_certificate

    check_outputs(
        [("--outdir", args.outdir, "directory"), ("--run-dir", args.run_dir, "directory")],
        [args.model, args.scene],
    )
    policy, scene = _load(args.model, args.scene, args.scene_mismatch)
    out = Path(args.outdir)
    run_dir = Path(args.run_dir) if args.run_dir else out / RUN_DIR
    resumed = (run_dir / "run.json").exists()
    if resumed:
        print(f"resuming the certificate run in {run_dir}")
    overrides = {
        k: v
        for k, v in (
            ("max_cells", args.max_cells),
            ("time_budget", args.time_budget),
            ("max_memory_gb", args.max_memory),
            ("cell_batch", args.cell_batch),
            ("goal_depth", args.goal_depth),
            ("goal_radius", args.goal_radius),
        )
        if v is not None
    }
    try:
        cert = certify(
            policy,
            scene,
            depth=args.depth,
            boundary_depth=args.boundary_depth,
            cell_size=args.cell_size,
            bound=args.bound,
            linear=args.linear,
            progress=not args.quiet,
            run_dir=run_dir,
            workers=args.workers,
            scheduler=args.scheduler,
            **overrides,
        )
    except KeyboardInterrupt:
        print(
            f"certify interrupted: the decided cells are kept in {run_dir}; run the same "
            "command again to resume (no certificate was written)",
            file=sys.stderr,
        )
        raise
    summary = cert.summary()
    counts = explain_counts("certificate", summary["counts"])
    print(
        f"certify {scene.name}: {100 * summary['certified_fraction']:.3f}% of the free cells "
        f"certified (at least {100 * summary['certified_fraction_lower']:.3f}% of the free "
        f"area, boundary cells counted as free); rho {cert.rho:.6g} (region of attraction "
        f"{100 * summary['region_of_attraction_fraction']:.2f}% of the free area), "
        f"rho_sublevel {cert.rho_sublevel:.6g}, rho_free {cert.rho_free:.6g}; invariant set "
        f"{100 * summary['invariant_fraction']:.2f}% of the free area; leaves: {counts}; "
        f"{cert.elapsed:.1f} s"
    )
    out.mkdir(parents=True, exist_ok=True)
    cert.save(out / "certificate.json")
    if scene.dimension == 2:
        plot_certificate(cert, scene, policy, path=str(out / "certificate.png"))
    with atomic_path(out / "certificate_summary.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=1), encoding="utf-8")
    if not args.keep_run:
        shutil.rmtree(run_dir, ignore_errors=True)
    figure = " and certificate.png" if scene.dimension == 2 else ""
    print(f"wrote {out}/certificate.json, certificate_summary.json{figure}")
    summarize(args, {"scene": scene.name, "outdir": str(out), **summary})
    return 0


def _cmd_refine(args: argparse.Namespace) -> int:
    from lyapunov_policy.demos.dataset import load_demonstrations
    from lyapunov_policy.errors import ModelFileError
    from lyapunov_policy.files import atomic_path
    from lyapunov_policy.guarantees.refine import refine
    from lyapunov_policy.learning.lyapunov import LyapunovPolicy

    check_outputs(
        [
            ("--output", args.output, "file"),
            ("--demos-output", args.demos_output, "file"),
            ("--report", args.report, "file"),
        ],
        [args.model, args.demos, args.scene],
    )
    policy, scene = _load(args.model, args.scene, args.scene_mismatch)
    _check_grid(scene, args.grid_step)
    if not isinstance(policy, LyapunovPolicy):
        raise ModelFileError(f"{args.model}: refine needs a lyapunov model, got {policy.kind!r}")
    demos = load_demonstrations(args.demos)
    if demos.dimension != scene.dimension:
        raise DatasetError(
            f"{args.demos}: the demonstrations are {demos.dimension}D but scene "
            f"{scene.name!r} is {scene.dimension}D"
        )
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
            f"training {explain('lyapunov', row['train_status'])}; {row['time']:.1f} s"
        )
    print(
        f"refine {scene.name}: {explain('refine', result.status)}; "
        f"{result.demonstrations_added} demonstrations "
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
    summarize(args, {"scene": scene.name, "output": str(path), **result.summary()})
    return 0


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("model", help="policy file (.lp)")
    p.add_argument("--scene", required=True, help=scene_help())
    add_scene_mismatch(p)


def _falsify_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--grid-step", type=_positive(float), help="m (default: the dense grid)")
    p.add_argument(
        "--max-rollouts",
        type=bounded_int(1, MAX_ROLLOUTS),
        default=2000,
        help="rollouts (default 2000)",
    )
    p.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")


def _certify_parser(sub: Any) -> None:
    p = sub.add_parser(
        "certify",
        help="prove V > 0 and the discrete decrease on cells of the free workspace",
        description="Interval bounds of V, its gradient and its Hessian through the network "
        "(second-order Taylor forms) over adaptively refined cells; writes certificate.json, "
        "certificate_summary.json and certificate.png.",
    )
    _common(p)
    add_outdir(p, "output directory (default certificate)", default="certificate")
    p.add_argument("--depth", type=bounded_int(0, MAX_DEPTH), default=6, help="splits (default 6)")
    p.add_argument(
        "--boundary-depth",
        type=bounded_int(0, MAX_BOUNDARY_DEPTH),
        default=2,
        help="further splits of cells on an obstacle's boundary (default 2)",
    )
    p.add_argument(
        "--goal-depth",
        type=bounded_int(0, MAX_BOUNDARY_DEPTH),
        help="further splits of undecided cells near the goal (default 2)",
    )
    p.add_argument(
        "--goal-radius",
        type=_positive(float),
        metavar="M",
        help="m, the ball around the goal excluded from the certificate (default: the scene's "
        "rollout tolerance)",
    )
    p.add_argument(
        "--bound",
        choices=CERTIFY_BOUNDS,
        default="taylor",
        help="cell bounds: second-order Taylor forms (default) or first-order intervals",
    )
    p.add_argument("--cell-size", type=_positive(float), help="base cell side, m")
    p.add_argument(
        "--linear",
        choices=CERTIFY_LINEAR,
        help="linear relaxations of the tanh layers: on the cells the other bounds leave open "
        "(fallback), on every cell (always) or not at all (off); default: always in 3D, off "
        "in 2D",
    )
    p.add_argument(
        "--max-memory",
        type=finite_positive_float(MAX_MEMORY_GB),
        metavar="GB",
        help="refuse a run whose estimated peak memory is larger (default 4)",
    )
    p.add_argument(
        "--max-cells", type=bounded_int(1, MAX_CELLS), help="most cells evaluated (default 2e6)"
    )
    p.add_argument("--time-budget", type=_seconds, help="s; no further split once spent")
    p.add_argument(
        "--cell-batch",
        type=bounded_int(1, MAX_CELL_BATCH),
        help="cells decided at once (default 4096; the unit of work and of resuming)",
    )
    p.add_argument(
        "--run-dir",
        metavar="DIR",
        help=f"where the decided cells are streamed (default OUTDIR/{RUN_DIR}); an interrupted "
        "run resumes from it when the same command runs again",
    )
    p.add_argument(
        "--keep-run", action="store_true", help="keep the run directory after the certificate"
    )
    p.add_argument(
        "--workers",
        type=bounded_int(1, 1024),
        default=1,
        help="processes of a local Dask cluster started for the run (default 1: this process)",
    )
    p.add_argument("--scheduler", help="Dask scheduler address, e.g. tcp://host:8786")
    p.set_defaults(func=_cmd_certify)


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

    _certify_parser(sub)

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
    p.add_argument("--rounds", type=bounded_int(0, MAX_ROUNDS), default=5, help="default 5")
    p.add_argument("--time-budget", type=_seconds, help="s of wall time")
    p.add_argument("--max-starts", type=_positive(int), default=20, help="per round")
    p.add_argument("--epochs", type=_epochs, default=300, help="per round")
    p.add_argument(
        "--kinds",
        nargs="+",
        choices=KINDS,
        help="counterexample kinds that seed demonstrations (default: all)",
    )
    _falsify_options(p)
    p.set_defaults(func=_cmd_refine)
