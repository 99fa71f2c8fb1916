"""Settings objects: frozen dataclasses with defaults, updated by keyword with a check.

Every tunable of the library is a field of a frozen dataclass with a one-line comment; callers
pass keyword overrides, and an unknown key raises instead of being silently ignored.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, TypeVar

T = TypeVar("T")


def build_settings(cls: type[T], base: T | None = None, **overrides: Any) -> T:
    """``cls`` (or a copy of ``base``) with ``overrides`` applied; unknown keys raise.

    ``None`` values in ``overrides`` mean "keep the default", so CLI options can be passed
    through unconditionally.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise TypeError(
            f"{cls.__name__}: unknown setting(s) {', '.join(unknown)} "
            f"(known: {', '.join(sorted(names))})"
        )
    given = {k: v for k, v in overrides.items() if v is not None}
    if base is None:
        return cls(**given)
    return dataclasses.replace(base, **given)  # type: ignore[type-var]


def settings_dict(settings: Any) -> dict[str, Any]:
    """JSON-friendly dict of a settings dataclass (tuples become lists)."""
    out: dict[str, Any] = {}
    for k, v in dataclasses.asdict(settings).items():
        out[k] = list(v) if isinstance(v, tuple) else v
    return out


def settings_from_dict(cls: type[T], data: Mapping[str, Any]) -> T:
    """Inverse of :func:`settings_dict`; unknown keys raise."""
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    unknown = sorted(set(kwargs) - set(fields))
    if unknown:
        raise TypeError(f"{cls.__name__}: unknown setting(s) {', '.join(unknown)}")
    return cls(**kwargs)
