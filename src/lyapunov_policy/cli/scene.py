"""``scene``: validate a scene file and print a summary."""

from __future__ import annotations

import argparse

from lyapunov_policy.cli._types import Subparsers


def _cmd_scene(args: argparse.Namespace) -> int:
    from lyapunov_policy.scene.scene import load_scene

    scene = load_scene(args.scene)
    starts = scene.valid_starts()
    print(f"scene {scene.name!r} ({scene.path}): {scene.dimension}D, goal {scene.goal.tolist()}")
    print(f"  limits {scene.lower.tolist()} .. {scene.upper.tolist()} m")
    print(f"  velocity limit {scene.velocity_limit.tolist()} m/s, d_safe {scene.safety_distance} m")
    print(f"  robot: {len(scene.robot.vertices)} vertices")
    for o in scene.obstacles:
        print(f"  obstacle {o.name!r}: {len(o.hull.vertices)} vertices")
    print(
        f"  {len(starts)} valid start cells on the grid of step "
        f"{scene.demonstrations.grid_step} m ({len(scene.grid())} grid points)"
    )
    return 0


def register(sub: Subparsers) -> None:
    p = sub.add_parser("scene", help="validate a scene file and print a summary")
    p.add_argument("scene", help="built-in scene name (hallway, cross) or path to a .toml file")
    p.set_defaults(func=_cmd_scene)
