"""The output check every writing subcommand runs first, before any work."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Literal

from lyapunov_policy.errors import OutputError
from lyapunov_policy.files import check_output

Kind = Literal["file", "directory"]


def check_outputs(
    outputs: Sequence[tuple[str, str | None, Kind]],
    inputs: Sequence[str | None],
    force: bool = False,
) -> None:
    """Check each ``(option, path, kind)`` of ``outputs`` whose path is given (``None``: not
    asked for; the empty string is refused) with :func:`files.check_output` against
    ``inputs``, and that no two outputs are the same path; raises :class:`OutputError`."""
    seen: dict[str, str] = {}
    for option, path, kind in outputs:
        if path is None:
            continue
        check_output(path, *inputs, force=force, kind=kind, what=option)
        key = os.path.realpath(path)
        if key in seen:
            raise OutputError(f"{option} and {seen[key]} are the same path {path}")
        seen[key] = option
