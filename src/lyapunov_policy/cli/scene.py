"""``scene``: validate a scene file and print a summary."""

from __future__ import annotations

import argparse

from lyapunov_policy.cli._conventions import scene_help, summarize
from lyapunov_policy.cli._types import Subparsers


def _cmd_scene(args: argparse.Namespace) -> int:
    from lyapunov_policy.scene.scene import load_scene

    scene = load_scene(args.scene)
    starts = scene.valid_starts()
    n_grid = len(scene.grid())
    print(f"scene {scene.name!r} ({scene.path}): {scene.dimension}D, goal {scene.goal.tolist()}")
    print(f"  limits {scene.lower.tolist()} .. {scene.upper.tolist()} m")
    print(f"  velocity limit {scene.velocity_limit.tolist()} m/s, d_safe {scene.safety_distance} m")
    print(f"  robot: {len(scene.robot.vertices)} vertices")
    for o in scene.obstacles:
        print(f"  obstacle {o.name!r}: {len(o.hull.vertices)} vertices")
    print(
        f"  {len(starts)} valid start cells on the grid of step "
        f"{scene.demonstrations.grid_step} m ({n_grid} grid points)"
    )
    summarize(
        args,
        {
            "scene": scene.name,
            "path": str(scene.path),
            "dimension": scene.dimension,
            "goal": scene.goal.tolist(),
            "lower": scene.lower.tolist(),
            "upper": scene.upper.tolist(),
            "velocity_limit": scene.velocity_limit.tolist(),
            "safety_distance": scene.safety_distance,
            "robot_vertices": len(scene.robot.vertices),
            "obstacles": {o.name: len(o.hull.vertices) for o in scene.obstacles},
            "valid_starts": len(starts),
            "grid_points": n_grid,
            "grid_step": scene.demonstrations.grid_step,
        },
    )
    return 0


def register(sub: Subparsers) -> None:
    p = sub.add_parser(
        "scene",
        help="validate a scene file and print a summary",
        description="Validate a scene and print its limits, obstacles and start cells "
        f"(the {scene_help()}).",
    )
    p.add_argument("scene", help=scene_help())
    p.set_defaults(func=_cmd_scene)
