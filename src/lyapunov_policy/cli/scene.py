"""``scene``: validate a scene file and print a summary."""

from __future__ import annotations

import argparse
from typing import Any

from lyapunov_policy.cli._conventions import scene_help, summarize
from lyapunov_policy.cli._types import Subparsers


def shape_summary(hull: Any) -> str:
    """A hull in words: its exact shape (circle, capsule, sphere, ellipse) or its vertex count."""
    semi_axes = getattr(hull, "semi_axes", None)
    kind = getattr(hull, "kind", "ellipse")  # scene.solids: "ellipsoid", "exact_cylinder"
    if kind == "exact_cylinder":
        return f"exact cylinder, radius {hull.radius:g} m, height {2 * hull.half_height:g} m"
    if semi_axes is not None and len(semi_axes):
        return f"{kind}, semi-axes {[round(float(a), 6) for a in semi_axes]} m"
    radius = float(getattr(hull, "radius", 0.0))
    if radius > 0.0:
        core = getattr(hull, "core", ())
        kind = "capsule" if len(core) > 1 else ("circle" if hull.dimension == 2 else "sphere")
        return f"{kind}, radius {radius:g} m"
    return f"{len(hull.vertices)} vertices"


def _cmd_scene(args: argparse.Namespace) -> int:
    from lyapunov_policy.scene.scene import load_scene

    scene = load_scene(args.scene)
    starts = scene.valid_starts()
    n_grid = len(scene.grid())
    print(f"scene {scene.name!r} ({scene.path}): {scene.dimension}D, goal {scene.goal.tolist()}")
    print(f"  limits {scene.lower.tolist()} .. {scene.upper.tolist()} m")
    print(f"  velocity limit {scene.velocity_limit.tolist()} m/s, d_safe {scene.safety_distance} m")
    print(f"  robot: {shape_summary(scene.robot)}")
    for o in scene.obstacles:
        print(f"  obstacle {o.name!r}: {shape_summary(o.hull)}")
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
            "shapes": {
                "robot": shape_summary(scene.robot),
                **{o.name: shape_summary(o.hull) for o in scene.obstacles},
            },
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
