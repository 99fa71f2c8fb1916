"""``lyapunov-policy lasa``: the LASA handwriting benchmark (:func:`..lasa.run_lasa`)."""

from __future__ import annotations

import argparse
from typing import Any

from lyapunov_policy.cli._conventions import add_outdir, summarize
from lyapunov_policy.cli._outputs import check_outputs
from lyapunov_policy.cli._types import seed as _seed
from lyapunov_policy.errors import DatasetError


def _names(text: str) -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    if not names:
        raise DatasetError(f"empty list {text!r}")
    return names


def _cmd_lasa(args: argparse.Namespace) -> int:
    from lyapunov_policy.experiments.lasa import LASA_SHAPES, run_lasa

    check_outputs([("--outdir", args.outdir, "directory")], [])
    shapes = None
    if args.shapes is not None:
        shapes = list(LASA_SHAPES) if args.shapes.strip() == "all" else _names(args.shapes)
    train_demos, test_demos = _demos(args)
    run = run_lasa(
        args.outdir,
        shapes=shapes,
        methods=_names(args.methods),
        train_demos=train_demos,
        test_demos=test_demos,
        quick=args.quick,
        seed=args.seed,
        progress=not args.quiet,
    )
    summary: dict[str, Any] = run.results["summary"]
    for method, s in summary.items():
        spurious = ", ".join(s["shapes_with_spurious"]) or "none"
        print(
            f"{method}: {s['shapes']} shapes, mean DTW {s['dtw']:.3g} mm, SEA "
            f"{s['swept_area']:.4g} mm², Fréchet {s['frechet']:.3g} mm, v RMSE "
            f"{s['velocity_rmse']:.3g} mm/s, unit MSE {s['unit_vector_mse']:.3g}; spurious "
            f"{s['spurious_total']} (shapes: {spurious}); train {s['train_time_mean']:.3g} s "
            f"mean, wall {s['wall_time']:.1f} s"
        )
        st = s["standard"]
        print(
            f"{method} (standard definitions): DTW/N {st['dtw_n']:.3g} mm, SEA "
            f"{st['swept_area']:.4g} mm², Fréchet {st['frechet']:.3g} mm, v RMSE "
            f"{st['velocity_rmse']:.3g} mm/s, unit MSE {st['unit_vector_mse']:.3g}; spurious "
            f"{st['spurious_total']} at 0.5 mm; train CPU {s['train_cpu_time_mean']:.3g} s mean"
        )
    print(f"wrote {run.json_path}, {run.markdown_path}")
    for path in run.figure_paths:
        print(f"wrote {path}")
    summarize(
        args,
        {
            "outdir": str(args.outdir),
            "summary": summary,
            "files": [str(run.json_path), str(run.markdown_path), *map(str, run.figure_paths)],
        },
    )
    return 0


def _demos(args: argparse.Namespace) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(train, test) demonstration numbers from --protocol or --train-demos/--test-demos."""
    from lyapunov_policy.experiments.lasa import PROTOCOLS, parse_demo_range

    if args.protocol is not None:
        if args.train_demos is not None or args.test_demos is not None:
            raise DatasetError(
                "--protocol sets the demonstrations: drop --train-demos/--test-demos"
            )
        return PROTOCOLS[args.protocol]
    return (
        parse_demo_range(args.train_demos or "1-4"),
        parse_demo_range(args.test_demos or "5-7"),
    )


def register(sub: Any) -> None:
    p = sub.add_parser(
        "lasa",
        help="LASA handwriting benchmark: train and evaluate per shape",
        description="Train each method on each LASA shape and write lasa.json, lasa.md, "
        "one figure per method and each shape's models (<outdir>/<Shape>/<method>.lp, mm and "
        "mm/s, loadable with load_policy); metrics defined in docs/metrics.md. Needs the "
        "'lasa' extra: pip install lyapunov-policy[lasa].",
    )
    add_outdir(p, "output directory (lasa.json, lasa.md, figures)", old=("-o",))
    p.add_argument(
        "--shapes",
        default=None,
        help="comma-separated shape names (case-insensitive) or 'all' (default: all 30; "
        "in --quick mode: Angle,CShape)",
    )
    p.add_argument(
        "--methods", default="lyapunov,seds", help="comma-separated methods (lyapunov, seds)"
    )
    p.add_argument(
        "--train-demos",
        default=None,
        help="1-based demonstration numbers, e.g. 1-4 or 1,3 (default 1-4)",
    )
    p.add_argument(
        "--test-demos", default=None, help="1-based demonstration numbers, e.g. 5-7 (default 5-7)"
    )
    p.add_argument(
        "--protocol",
        choices=("held-out", "all-demos"),
        default=None,
        help="a standard protocol instead of --train-demos/--test-demos: held-out (train 1-4, "
        "evaluate 5-7) or all-demos (train and evaluate on 1-7, as SDS-EF and CONDOR report)",
    )
    p.add_argument(
        "--quick", action="store_true", help="two shapes, tiny budgets (a smoke test, not results)"
    )
    p.add_argument("--seed", type=_seed, default=0, help="training seed (default 0)")
    p.set_defaults(func=_cmd_lasa)
