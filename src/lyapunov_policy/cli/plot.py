"""``plot-scene``: a figure of a scene before collecting (obstacles, robot hull, goal, limits,
valid start cells), 2D or 3D."""

from __future__ import annotations

import argparse

from lyapunov_policy.cli._conventions import scene_help, summarize
from lyapunov_policy.cli._outputs import check_outputs
from lyapunov_policy.cli._types import Subparsers, non_negative_int, positive_float


def _cmd_plot_scene(args: argparse.Namespace) -> int:
    from lyapunov_policy.plotting.output import check_figure_path, save_figure
    from lyapunov_policy.plotting.overview import plot_scene
    from lyapunov_policy.scene.scene import load_scene

    check_figure_path(args.output)
    check_outputs([("--output", args.output, "file")], [])
    scene = load_scene(args.scene)
    fig, _ = plot_scene(
        scene,
        hull_at=args.hulls,
        step=args.step,
        style=args.style,
        elev=args.elev,
        azim=args.azim,
    )
    save_figure(fig, args.output, dpi=args.dpi)
    print(f"wrote {args.output}")
    summarize(args, {"scene": scene.name, "output": str(args.output)})
    return 0


def register(sub: Subparsers) -> None:
    from lyapunov_policy.plotting.output import FIGURE_FORMATS, PNG_DPI
    from lyapunov_policy.plotting.scene3d import AZIM, ELEV

    p = sub.add_parser(
        "plot-scene",
        help="draw a scene before collecting: obstacles, robot hull, goal, limits, start cells",
        description="Draw the scene as the collection sees it: obstacles, the obstacles grown "
        "by the robot and the band closer than d_safe (2D), the limits, the goal, the valid "
        "start cells of the start grid and the robot's hull at a few of them.",
    )
    p.add_argument("scene", help=scene_help())
    p.add_argument(
        "-o",
        "--output",
        required=True,
        help=f"figure to write ({', '.join(FIGURE_FORMATS)}: the format follows the suffix)",
    )
    p.add_argument(
        "--hulls",
        type=non_negative_int,
        default=5,
        help="draw the robot's hull at N evenly picked start cells and the goal (default 5)",
    )
    p.add_argument(
        "--step",
        type=positive_float,
        default=None,
        help="start grid step, m (default: the scene's)",
    )
    p.add_argument(
        "--style",
        choices=("wire", "cut", "solid"),
        default="wire",
        help="3D: obstacles as wire frames, cut open, or translucent solids (default wire)",
    )
    p.add_argument("--elev", type=float, default=ELEV, help=f"3D view elevation, ° ({ELEV:g})")
    p.add_argument("--azim", type=float, default=AZIM, help=f"3D view azimuth, ° ({AZIM:g})")
    p.add_argument("--dpi", type=positive_float, default=PNG_DPI, help=f"PNG dpi ({PNG_DPI})")
    p.set_defaults(func=_cmd_plot_scene)
