"""Subcommands of the ``lyapunov-policy`` CLI, one module each, in pipeline order.

Each module defines ``register(sub)`` that adds its parser(s) to the subparsers object and sets
``func`` to a handler returning the exit code. :mod:`lyapunov_policy.cli` imports them in the
order of :data:`COMMAND_MODULES` (a module not present yet is skipped).
"""

COMMAND_MODULES = (
    "collect",  # collect, plot-demos
    "train",  # train
    "rollout",  # rollout, plot-field
    "evaluate",  # evaluate, reproduce
    "lasa",  # lasa
    "guarantees",  # falsify, certify, refine
)
