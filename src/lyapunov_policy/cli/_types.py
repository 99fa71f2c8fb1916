"""Argument types shared by the subcommands (argparse ``type=`` callables).

Every number the CLI takes goes through :func:`bounded_int` or :func:`bounded_float`, so a bad
value exits 2 with argparse's one-line message naming the option and the allowed range
(``argument --seed: expected an integer in [0, 4294967295], got -1``). The upper bounds are
documented limits (docs/limits.md): a request above them would run for days or exhaust memory.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

from lyapunov_policy.limits import MAX_STEPS

Handler = Callable[[argparse.Namespace], int]
Subparsers = argparse._SubParsersAction  # the object add_subparsers() returns

#: Seeds are NumPy/torch seeds: 0 .. 2**32 - 1.
SEED_MAX = 2**32 - 1
#: Most epochs of one training call.
MAX_EPOCHS = 10**7
#: Most items of any count the CLI takes (starts, rollouts, demonstrations).
MAX_COUNT = 10**7
#: Most processes or threads.
MAX_WORKERS = 4096
#: Most grid cells along x of a field figure.
MAX_RESOLUTION = 2000
#: Longest Euler step, s.
MAX_DT = 10.0
#: Longest wall-time budget, s (about 115 days).
MAX_SECONDS = 1e7


def _interval(lo: float, hi: float, lo_open: bool) -> str:
    return f"{'(' if lo_open else '['}{lo:g}, {hi:g}{']' if math.isfinite(hi) else ')'}"


def bounded_int(lo: int, hi: int) -> Callable[[str], int]:
    """An integer in [lo, hi]; the message names the range."""
    what = f"an integer in [{lo}, {hi}]"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"expected {what}, got {value}")
        return value

    parse.__name__ = "integer"  # argparse names the type in its own messages
    return parse


def bounded_float(
    lo: float, hi: float = math.inf, *, lo_open: bool = False, allow_inf: bool = False
) -> Callable[[str], float]:
    """A number in [lo, hi] ((lo, hi] with ``lo_open``), finite unless ``allow_inf`` (then
    ``inf`` is accepted as well as the finite range); NaN never."""
    rng = _interval(float(lo), float(hi), lo_open)
    what = f"a finite number in {rng}" + (" or inf" if allow_inf else "")

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if allow_inf and value == math.inf:
            return value
        ok = math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
        if not ok:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return value

    parse.__name__ = "number"
    return parse


def finite_positive_float(max: float = math.inf) -> Callable[[str], float]:
    """A finite number in (0, max]."""
    return bounded_float(0.0, max, lo_open=True)


def choice_list(choices: tuple[str, ...]) -> Callable[[str], tuple[str, ...]]:
    """A non-empty comma-separated list of distinct names out of ``choices``."""

    def parse(text: str) -> tuple[str, ...]:
        names = tuple(s.strip() for s in text.split(",") if s.strip())
        if not names:
            raise argparse.ArgumentTypeError(
                f"expected a comma-separated list of {', '.join(choices)}, got {text!r}"
            )
        bad = [n for n in names if n not in choices]
        if bad:
            raise argparse.ArgumentTypeError(
                f"unknown method {', '.join(bad)} (choose from {', '.join(choices)})"
            )
        if len(set(names)) != len(names):
            raise argparse.ArgumentTypeError(f"a name is repeated in {text!r}")
        return names

    parse.__name__ = "list"
    return parse


seed = bounded_int(0, SEED_MAX)
steps = bounded_int(1, MAX_STEPS)  # Euler steps of a rollout (limits.MAX_STEPS)
epochs = bounded_int(1, MAX_EPOCHS)
positive_int = bounded_int(1, MAX_COUNT)
non_negative_int = bounded_int(0, MAX_COUNT)
workers = bounded_int(1, MAX_WORKERS)
positive_float = finite_positive_float()
seconds = finite_positive_float(MAX_SECONDS)
dt = finite_positive_float(MAX_DT)
non_negative_float = bounded_float(0.0)


def positive(kind: type) -> Callable:
    """``positive(int)`` or ``positive(float)`` (finite, bounded: :data:`MAX_COUNT`)."""
    return positive_int if kind is int else positive_float
