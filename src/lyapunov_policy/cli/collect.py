"""``collect``: demonstrations by trajectory optimization; ``plot-demos``: draw a dataset."""

from __future__ import annotations

import argparse
from typing import Any

from lyapunov_policy.cli._conventions import scene_help, summarize
from lyapunov_policy.cli._outputs import check_outputs
from lyapunov_policy.cli._types import bounded_int as _bounded_int
from lyapunov_policy.cli._types import non_negative_int as _non_negative_int
from lyapunov_policy.cli._types import positive_int as _positive_int
from lyapunov_policy.cli._types import workers as _workers
from lyapunov_policy.limits import MAX_VIA_POINTS


def _cmd_collect(args: argparse.Namespace) -> int:
    from lyapunov_policy.demos.collect import collect
    from lyapunov_policy.demos.trajopt import trajopt_settings
    from lyapunov_policy.scene.scene import load_scene

    check_outputs([("--output", args.output, "file")], [args.scene])
    scene = load_scene(args.scene)
    settings = trajopt_settings(via_points=args.via_points, formulation=args.formulation)
    demos = collect(
        scene,
        workers=args.workers,
        scheduler=args.scheduler,
        settings=settings,
        progress=not args.quiet,
        limit=args.limit,
    )
    path = demos.save(args.output)
    meta: dict[str, Any] = demos.metadata
    timing = meta["timing"]
    print(
        f"saved {demos.n_trajectories} demonstrations of scene {scene.name!r} to {path} "
        f"({meta['n_failed']} of {meta['n_starts']} starts failed; dt = {demos.dt:.4g} s, "
        f"{meta['via_points']} via points; {timing['wall_time']:.1f} s wall, median IPOPT "
        f"{1e3 * timing['solve_time_median']:.0f} ms / {timing['iterations_median']:.0f} it)"
    )
    summarize(
        args,
        {
            "scene": scene.name,
            "output": str(path),
            "demonstrations": demos.n_trajectories,
            "starts": meta["n_starts"],
            "failed": meta["n_failed"],
            "dt": demos.dt,
            "via_points": meta["via_points"],
            "timing": timing,
        },
    )
    return 0


def _cmd_plot_demos(args: argparse.Namespace) -> int:
    from lyapunov_policy.demos.dataset import load_demonstrations
    from lyapunov_policy.plotting.demos import save_demonstrations_plot, scene_of

    check_outputs([("--output", args.output, "file")], [args.demos])
    demos = load_demonstrations(args.demos)
    scene = scene_of(demos, where=str(args.demos))
    most = None if args.max_trajectories == 0 else args.max_trajectories
    path = save_demonstrations_plot(
        demos, args.output, scene, arrows=not args.no_arrows, max_trajectories=most
    )
    print(f"wrote {path} ({demos.n_trajectories} demonstrations)")
    summarize(args, {"output": str(path), "demonstrations": demos.n_trajectories})
    return 0


def register(sub: Any) -> None:
    from lyapunov_policy.demos.trajopt import FORMULATIONS
    from lyapunov_policy.plotting.demos import MAX_TRAJECTORIES

    p = sub.add_parser(
        "collect",
        help="optimize one demonstration per valid start of a scene (IPOPT) and save them",
        description="Solve the trajectory optimization from every valid start of the scene's "
        "grid, verify each solution with coal, and save the verified ones as a .npz dataset. "
        "Failed starts are listed on stderr and in the dataset's metadata.",
    )
    p.add_argument("scene", help=scene_help())
    p.add_argument("-o", "--output", required=True, help="dataset to write (.npz)")
    p.add_argument("--workers", type=_workers, help="processes (default: all CPUs)")
    p.add_argument("--scheduler", help="Dask scheduler address, e.g. tcp://host:8786")
    p.add_argument("--limit", type=_positive_int, help="solve only K evenly spread starts")
    p.add_argument(
        "--via-points",
        type=_bounded_int(1, MAX_VIA_POINTS),
        help="N (default: the scene's)",
    )
    p.add_argument(
        "--formulation",
        choices=FORMULATIONS,
        help="clearance over whole segments (default) or only at via points",
    )
    p.set_defaults(func=_cmd_collect)

    q = sub.add_parser(
        "plot-demos",
        help="draw a demonstrations dataset over its scene (PNG)",
        description="Draw the demonstrations (red) with the goal (green) and the obstacles of "
        "the scene stored in the dataset.",
    )
    q.add_argument("demos", help="dataset (.npz) written by 'collect'")
    q.add_argument("-o", "--output", required=True, help="figure to write (.png)")
    q.add_argument("--no-arrows", action="store_true", help="lines only")
    q.add_argument(
        "--max-trajectories",
        type=_non_negative_int,
        default=MAX_TRAJECTORIES,
        help=f"draw at most this many, evenly spread (default {MAX_TRAJECTORIES}; 0: all)",
    )
    q.set_defaults(func=_cmd_plot_demos)
