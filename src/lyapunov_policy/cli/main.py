"""Command-line interface: ``lyapunov-policy SUBCOMMAND ...`` (``--help`` on each).

Parsing lives here only; every subcommand calls the library's public functions. Errors the
library raises on purpose (:class:`LyapunovPolicyError`) are printed as one line and exit 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from lyapunov_policy._version import __version__
from lyapunov_policy.cli import collect, evaluate, guarantees, lasa, rollout, scene, train
from lyapunov_policy.errors import LyapunovPolicyError

# The subcommand modules in pipeline order; each adds its parsers with ``register(sub)``.
COMMAND_MODULES = (
    scene,  # scene
    collect,  # collect, plot-demos
    train,  # train
    rollout,  # rollout, plot-field
    evaluate,  # evaluate, reproduce, plot-mse
    lasa,  # lasa
    guarantees,  # falsify, certify, refine
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lyapunov-policy",
        description="Learn stable, collision-free motion policies from demonstrations.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for module in COMMAND_MODULES:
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
