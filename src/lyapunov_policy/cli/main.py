"""Command-line interface: ``lyapunov-policy SUBCOMMAND ...`` (``--help`` on each).

Parsing lives here only; every subcommand calls the library's public functions. Exit status
(docs/limits.md): 0 success; 1 a documented failure of the result (``train``: violated
constraints, ``falsify``: counterexamples found); 2 bad input: an argument out of range
(argparse), an error the library raises on purpose (:class:`LyapunovPolicyError`) or an
``OSError`` of the file system, each printed as one line; 130 interrupted (Ctrl-C or SIGTERM,
which the CLI turns into Ctrl-C, so every atomic save in progress is undone).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from types import FrameType

from lyapunov_policy import log
from lyapunov_policy._version import __version__
from lyapunov_policy.cli import (
    collect,
    data,
    evaluate,
    export,
    guarantees,
    lasa,
    plot,
    rollout,
    run,
    scene,
    train,
)
from lyapunov_policy.cli._conventions import (
    add_common_options,
    check_required,
    log_level,
    summary_of,
)
from lyapunov_policy.errors import LyapunovPolicyError

# The subcommand modules in pipeline order; each adds its parsers with ``register(sub)``.
COMMAND_MODULES = (
    scene,  # scene
    plot,  # plot-scene
    collect,  # collect, plot-demos
    train,  # train
    rollout,  # rollout, plot-field
    evaluate,  # evaluate, reproduce, plot-mse
    data,  # split, inspect
    lasa,  # lasa
    guarantees,  # falsify, certify, refine
    export,  # export, strip
    run,  # run (a policy on a robot)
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
    for command in sub.choices.values():
        add_common_options(command)
    return parser


#: Exit status of an interrupted command (Ctrl-C or SIGTERM).
EXIT_INTERRUPTED = 130


def main(argv: Sequence[str] | None = None) -> int:
    """Run one subcommand; returns its exit status. With ``--json`` everything the command
    prints goes to stderr and stdout gets only the JSON summary (errors included)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    check_required(parser, args)
    if not args.json:
        with log.level(log_level(args)):
            return _run(args)
    stdout = sys.stdout
    with contextlib.redirect_stdout(sys.stderr), log.level(log_level(args)):
        status = _run(args)
    print(json.dumps(summary_of(args, status), indent=2), file=stdout)
    return status


def _run(args: argparse.Namespace) -> int:
    log.use_default_handler(True)
    try:
        with _sigterm_as_ctrl_c():
            return int(args.func(args))
    except LyapunovPolicyError as exc:
        return _error(args, f"error: {exc}", 2)
    except OSError as exc:  # the file system's, not a bug: one line, like a library error
        return _error(args, f"error: {exc}", 2)
    except KeyboardInterrupt:
        return _error(args, "interrupted", EXIT_INTERRUPTED)


def _error(args: argparse.Namespace, message: str, status: int) -> int:
    print(f"lyapunov-policy {args.command}: {message}", file=sys.stderr)
    args._summary = {"error": message}
    return status


def _raise_interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


@contextlib.contextmanager
def _sigterm_as_ctrl_c() -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt while the command runs (then the previous handler is
    back): ``kill`` cleans up like Ctrl-C does."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
