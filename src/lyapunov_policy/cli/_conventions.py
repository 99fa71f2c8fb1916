"""The conventions every subcommand shares, in one place.

- ``-o/--output`` is always a FILE and ``--outdir`` always a DIRECTORY. A command that took a
  directory under another spelling keeps it as a hidden alias (:class:`DeprecatedAlias`) that
  prints a one-line note on stderr.
- ``--quiet`` (no progress bars, warnings and errors only), ``-v/--verbose`` (debug records),
  ``--log-level LEVEL`` on every command, through the library's ``logging``
  (:mod:`lyapunov_policy.log`); ``--no-progress`` is the old spelling of ``--quiet``.
- ``--json`` on every command: one JSON object (:func:`summarize`) on stdout and nothing else;
  the human lines go to stderr then.
- Statuses explained in words (:func:`explain`), help texts that name every built-in scene
  (:func:`scene_help`), and the modulation settings as one argument group built from
  :class:`~lyapunov_policy.avoidance.settings.ModulationSettings` (:func:`add_avoidance_arguments`).
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import logging
import math
import re
import sys
import typing
from collections.abc import Callable, Sequence
from typing import Any

from lyapunov_policy.cli._types import bounded_float, dt, non_negative_float, positive_float
from lyapunov_policy.log import LEVELS

PROG = "lyapunov-policy"


# -- output paths ---------------------------------------------------------------------------------
class DeprecatedAlias(argparse.Action):
    """An old spelling of an option (``reproduce -o DIR`` for ``--outdir DIR``): stores the value
    at the same dest and prints one note on stderr naming the new spelling."""

    def __init__(self, option_strings: Sequence[str], dest: str, use: str = "", **kw: Any):
        self.use = use
        super().__init__(option_strings, dest, **kw)

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        print(
            f"{parser.prog}: note: {option_string} is deprecated here (it names a directory); "
            f"use {self.use}",
            file=sys.stderr,
        )
        setattr(namespace, self.dest, values)


def add_outdir(
    p: argparse.ArgumentParser,
    help: str,
    *,
    default: str | None = None,
    old: Sequence[str] = ("-o", "--output"),
) -> None:
    """``--outdir DIR`` (required unless ``default``) with ``old`` kept as a hidden, deprecated
    alias. Argparse cannot require one of two spellings, so :func:`check_required` does."""
    p.add_argument("--outdir", default=default, metavar="DIR", help=help)
    if old:
        p.add_argument(
            *old, dest="outdir", action=DeprecatedAlias, use="--outdir", help=argparse.SUPPRESS
        )
    if default is None:
        p.set_defaults(_required=(*_required(p), "--outdir"))


def _required(p: argparse.ArgumentParser) -> tuple[str, ...]:
    return tuple(p.get_default("_required") or ())


def check_required(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Exit 2 with argparse's message when an option :func:`add_outdir` requires is missing."""
    missing = [o for o in getattr(args, "_required", ()) if getattr(args, o.lstrip("-")) is None]
    if missing:
        sub = _subparser(parser, args.command)
        sub.error(f"the following arguments are required: {', '.join(missing)}")


def _subparser(parser: argparse.ArgumentParser, name: str) -> argparse.ArgumentParser:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices[name]
    return parser


# -- logging, progress and --json on every command --------------------------------------------
def add_common_options(p: argparse.ArgumentParser) -> None:
    """``--quiet`` (and its old spelling ``--no-progress``), ``-v``, ``--log-level`` and
    ``--json``; an option a command already defines is left as it is."""
    have = p._option_string_actions
    g = p.add_argument_group("output and logging (every command)")
    if "--quiet" not in have:
        g.add_argument(
            "--quiet",
            action="store_true",
            help="no progress bars or progress lines: warnings and errors only",
        )
    if "--no-progress" not in have:
        g.add_argument("--no-progress", dest="quiet", action="store_true", help=argparse.SUPPRESS)
    g.add_argument(
        "-v",
        "--verbose",
        action="count",
        default=0,
        help="more detail: the library's debug records",
    )
    g.add_argument(
        "--log-level",
        type=str.upper,
        choices=LEVELS,
        default=None,
        help="the library's log level (default INFO; --quiet: WARNING; -v: DEBUG)",
    )
    if "--json" not in have:
        g.add_argument(
            "--json",
            action="store_true",
            help="print one JSON object (the summary) on stdout and nothing else",
        )


def log_level(args: argparse.Namespace) -> int:
    """The level ``--log-level`` / ``-v`` / ``--quiet`` ask for (in that precedence)."""
    if getattr(args, "log_level", None):
        return int(logging.getLevelName(args.log_level))
    if getattr(args, "verbose", 0):
        return logging.DEBUG
    if getattr(args, "quiet", False):
        return logging.WARNING
    return logging.INFO


def summarize(args: argparse.Namespace, summary: dict[str, Any]) -> None:
    """Record the command's summary: ``--json`` prints it (and only it) on stdout."""
    args._summary = summary


def summary_of(args: argparse.Namespace, status: int) -> dict[str, Any]:
    """The JSON object of ``--json``: the command's summary with its name and exit status."""
    from lyapunov_policy.files import jsonable

    recorded = getattr(args, "_summary", None) or {}
    out = {"command": args.command, "exit_status": status, **recorded}
    return dict(jsonable(out))


# -- words for statuses -------------------------------------------------------------------------
STATUS_WORDS: dict[str, dict[str, str]] = {
    "lyapunov": {
        "converged": "every constraint satisfied and the loss settled before the budget — "
        "a usable model",
        "budget": "stopped at the epoch/time budget with every constraint satisfied — "
        "a usable model (more budget may lower the loss)",
        "violated": "constraints are still violated on the training data — NOT a valid "
        "Lyapunov policy (train longer or resume it)",
    },
    "seds": {
        "converged": "the optimizer converged with every stability constraint satisfied — "
        "a usable model",
        "budget": "stopped at the iteration budget with every stability constraint "
        "satisfied — a usable model (more iterations may lower the error)",
    },
    "refine": {
        "clean": "the falsifier finds no counterexample any more",
        "budget": "rounds or time ran out with counterexamples left — the policy is better "
        "but not clean",
        "no_new_demonstrations": "counterexamples are left but no new demonstration could be "
        "planned from them — stopped early",
    },
    "certificate": {
        "certified": "V > 0 and the discrete decrease are proven on the cell",
        "refuted": "a point of the cell violates a condition",
        "undecided": "the bounds were too loose at the deepest split",
        "goal": "the cell holds the goal (not checked)",
        "boundary": "the cell crosses an obstacle's boundary",
        "blocked": "the cell lies inside an obstacle",
    },
    "falsify": {
        "nonpositive": "V(x) <= 0 away from the goal",
        "critical": "a critical point of V away from the goal",
        "no_decrease": "V does not decrease along one Euler step",
        "stuck": "a modulated rollout got stuck",
        "left_limits": "a modulated rollout left the workspace limits",
        "collided": "a modulated rollout collided",
    },
    "run": {
        "reached": "the payload reached the goal",
        "stopped": "the safety supervisor stopped the run",
        "duration": "the run ended at its duration without reaching the goal",
    },
}


def explain(kind: str, status: str) -> str:
    """``"budget (stopped at the epoch/time budget ... a usable model)"``: the status with its
    meaning (the status alone when it has none on record)."""
    words = STATUS_WORDS.get(kind, {}).get(status)
    return f"{status} ({words})" if words else status


def explain_counts(kind: str, counts: dict[str, int]) -> str:
    """``"certified 12 (V > 0 and ... proven on the cell), refuted 0, ..."``: each nonzero
    count with the meaning of its status."""
    words = STATUS_WORDS.get(kind, {})
    return ", ".join(
        f"{k} {v} ({words[k]})" if v and k in words else f"{k} {v}" for k, v in counts.items()
    )


# -- scenes -------------------------------------------------------------------------------------
def scene_help(what: str = "scene") -> str:
    """``"built-in scene (hallway, cross, shelf) or a .toml file"``, from
    :data:`~lyapunov_policy.scene.scene.BUILTIN_SCENES`."""
    from lyapunov_policy.scene.scene import BUILTIN_SCENES

    return f"built-in {what} ({', '.join(BUILTIN_SCENES)}) or a scene .toml file"


# -- the modulation settings --------------------------------------------------------------------
#: Option names where the field name would clash with another option of the same command.
_RENAMED = {"dt": "--modulation-dt"}
_DEST = "modulation_"


def _influence(text: str) -> float | str | None:
    """``--influence``: a distance > 0 in m, ``inf`` (never fade: eq. 15 alone), ``auto``."""
    if text.strip().lower() == "auto":
        return "auto"
    return bounded_float(0.0, lo_open=True, allow_inf=True)(text)


_influence.__name__ = "distance"


def _at_least_1(text: str) -> float:
    return bounded_float(1.0)(text)


_at_least_1.__name__ = "number"


#: What the numeric options take, in the usage line.
_METAVARS = {"margin": "M", "influence": "{M,inf,auto}", "dt": "S"}
#: The argparse type of each numeric field (the field's validate() has the same bounds).
_TYPES: dict[str, Callable[[str], Any]] = {
    "margin": non_negative_float,
    "influence": _influence,
    "max_inverse_gamma": _at_least_1,
    "escape_speed": positive_float,
    "kappa": bounded_float(0.0, 1.0, lo_open=True),
    "dt": dt,
}


def field_comments(cls: type) -> dict[str, str]:
    """Each field's comment in the source of the dataclass ``cls``: the trailing ``# ...`` of
    its line, else the comment lines right above it."""
    try:
        lines = inspect.getsource(cls).splitlines()
    except (OSError, TypeError):  # no source (a frozen build): no comments
        return {}
    names = {f.name for f in dataclasses.fields(cls)}
    out: dict[str, str] = {}
    above: list[str] = []
    for line in lines:
        text = line.strip()
        if text.startswith("#"):
            above.append(text.lstrip("#").strip())
            continue
        m = re.match(r"(\w+)\s*:[^#]*?(?:#\s*(.*))?$", text)
        if m and m.group(1) in names:
            out[m.group(1)] = (m.group(2) or " ".join(above)).strip()
        above = []
    return out


def _option(name: str) -> str:
    return _RENAMED.get(name, "--" + name.replace("_", "-"))


def add_avoidance_arguments(p: argparse.ArgumentParser, note: str = "") -> None:
    """One argument group with every :class:`ModulationSettings` field (the field's comment
    is its help) and ``--paper``. Unset options keep the library's default;
    :func:`modulation_overrides` collects the set ones."""
    from lyapunov_policy.avoidance.settings import ModulationSettings

    comments = field_comments(ModulationSettings)
    hints = typing.get_type_hints(ModulationSettings)
    g = p.add_argument_group(
        "obstacle avoidance (ModulationSettings, docs/modulation.md)"
        + (f"; {note}" if note else ""),
    )
    g.add_argument(
        "--paper",
        dest=_DEST + "paper",
        action="store_true",
        help="the paper's modulation, eq. 15 as published (avoidance.settings.PAPER: normal "
        "basis, centroid references, no escape, no step bound, unbounded influence); the "
        "options below go on top",
    )
    for f in dataclasses.fields(ModulationSettings):
        default = f.default
        shown = "inf" if default == math.inf else default
        text = f"{comments.get(f.name, '')} (default {shown})".strip()
        text = text.replace("%", "%%")
        kwargs: dict[str, Any] = {"dest": _DEST + f.name, "default": None, "help": text}
        options = typing.get_args(hints[f.name])
        if hints[f.name] is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        elif options and all(isinstance(o, str) for o in options):
            kwargs["choices"] = options
        else:
            kwargs["type"] = _TYPES[f.name]
            kwargs["metavar"] = _METAVARS.get(f.name, "X")
        g.add_argument(_option(f.name), **kwargs)


def modulation_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The ModulationSettings keywords the command line gave (``--paper``: :data:`PAPER` with
    the given ones on top); ``{}`` when none."""
    from lyapunov_policy.avoidance.settings import PAPER, ModulationSettings

    given = {
        f.name: getattr(args, _DEST + f.name)
        for f in dataclasses.fields(ModulationSettings)
        if getattr(args, _DEST + f.name, None) is not None
    }
    return {**PAPER, **given} if getattr(args, _DEST + "paper", False) else given


def modulation_settings(args: argparse.Namespace) -> Any:
    """The :class:`ModulationSettings` the command line asks for (checked: a bad combination
    raises :class:`~lyapunov_policy.errors.SettingsError`)."""
    from lyapunov_policy.avoidance.settings import ModulationSettings
    from lyapunov_policy.settings import build_settings

    return build_settings(ModulationSettings, None, **modulation_overrides(args))


def modulation_given(args: argparse.Namespace) -> list[str]:
    """The avoidance options set on the command line (to refuse them without ``--avoid``)."""
    names = [f.name for f in dataclasses.fields(_settings_class())]
    out = ["--paper"] if getattr(args, _DEST + "paper", False) else []
    return out + [_option(n) for n in names if getattr(args, _DEST + n, None) is not None]


def _settings_class() -> type:
    from lyapunov_policy.avoidance.settings import ModulationSettings

    return ModulationSettings
