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
    from lyapunov_policy.experiments.lasa import LASA_SHAPES, parse_demo_range, run_lasa

    check_outputs([("--outdir", args.outdir, "directory")], [])
    shapes = None
    if args.shapes is not None:
        shapes = list(LASA_SHAPES) if args.shapes.strip() == "all" else _names(args.shapes)
    run = run_lasa(
        args.outdir,
        shapes=shapes,
        methods=_names(args.methods),
        train_demos=parse_demo_range(args.train_demos),
        test_demos=parse_demo_range(args.test_demos),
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


def register(sub: Any) -> None:
    p = sub.add_parser(
        "lasa",
        help="LASA handwriting benchmark: train and evaluate per shape",
        description="Train each method on each LASA shape and write lasa.json, lasa.md and "
        "one figure per method (metrics defined in docs/metrics.md). Needs the 'lasa' extra: "
        "pip install lyapunov-policy[lasa].",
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
        "--train-demos", default="1-4", help="1-based demonstration numbers, e.g. 1-4 or 1,3"
    )
    p.add_argument("--test-demos", default="5-7", help="1-based demonstration numbers, e.g. 5-7")
    p.add_argument(
        "--quick", action="store_true", help="two shapes, tiny budgets (a smoke test, not results)"
    )
    p.add_argument("--seed", type=_seed, default=0, help="training seed (default 0)")
    p.set_defaults(func=_cmd_lasa)
