"""Argument types shared by the subcommands (argparse ``type=`` callables)."""

from __future__ import annotations

import argparse
from collections.abc import Callable

Handler = Callable[[argparse.Namespace], int]
Subparsers = argparse._SubParsersAction  # the object add_subparsers() returns


def _bounded(kind: Callable[[str], float], what: str, ok: Callable[[float], bool]) -> Callable:
    def parse(text: str) -> float:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not ok(value):
            raise argparse.ArgumentTypeError(f"expected {what}, got {value}")
        return value

    return parse


positive_int = _bounded(int, "a positive integer", lambda v: v >= 1)
non_negative_int = _bounded(int, "an integer >= 0", lambda v: v >= 0)
positive_float = _bounded(float, "a positive number", lambda v: v > 0)


def positive(kind: type) -> Callable:
    """``positive(int)`` or ``positive(float)``."""
    return positive_int if kind is int else positive_float
