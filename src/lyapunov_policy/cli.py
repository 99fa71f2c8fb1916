"""Command-line interface: ``lyapunov-policy SUBCOMMAND ...`` (``--help`` on each).

Parsing lives here only; every subcommand calls the library's public functions. Errors the
library raises on purpose (:class:`LyapunovPolicyError`) are printed as one line and exit 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence

from . import __version__
from .commands import COMMAND_MODULES
from .errors import LyapunovPolicyError

Handler = Callable[[argparse.Namespace], int]
Subparsers = argparse._SubParsersAction  # the object add_subparsers() returns


def _cmd_scene(args: argparse.Namespace) -> int:
    from .scene import load_scene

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


def _add_scene(sub: Subparsers) -> None:
    p = sub.add_parser("scene", help="validate a scene file and print a summary")
    p.add_argument("scene", help="built-in scene name (hallway, cross) or path to a .toml file")
    p.set_defaults(func=_cmd_scene)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lyapunov-policy",
        description="Learn stable, collision-free motion policies from demonstrations.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _add_scene(sub)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(f"lyapunov_policy.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"lyapunov_policy.commands.{name}":
                raise
            continue
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except LyapunovPolicyError as exc:
        print(f"lyapunov-policy {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"lyapunov-policy {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
