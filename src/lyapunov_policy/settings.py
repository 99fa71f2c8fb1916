"""One settings base: frozen dataclasses, checked on every construction.

Every tunable of the library is a field of a frozen dataclass deriving from :class:`Settings`,
with a default and a one-line comment. A value is checked against the field's annotation each
time an object is made — directly, by :meth:`Settings.replace`, from a dict or a file — and a
subclass adds its range checks in :meth:`Settings.validate`. Every problem raises
:class:`~lyapunov_policy.errors.SettingsError` naming the class, the field and the value.

The annotation decides what a value may be:

* ``Literal["a", "b"]``: one of the strings (the message lists them);
* ``int`` (never ``bool``), ``float`` (an int is converted), ``bool``, ``str``;
* ``tuple[int, ...]`` or ``tuple[float, float]``: any sequence, stored as a tuple;
* a nested :class:`Settings` class: an instance or a dict of its fields (groups of settings);
* ``X | None``: ``None`` or an ``X``.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, ClassVar, Literal, TypeVar, Union, get_args, get_origin

import numpy as np

from lyapunov_policy.errors import SettingsError

T = TypeVar("T")
S = TypeVar("S", bound="Settings")

_HINTS: dict[type, dict[str, Any]] = {}


@dataclasses.dataclass(frozen=True)
class Settings:
    """Base class of every settings dataclass (see the module docstring)."""

    # Old flat field names a file may still carry -> their dotted path in nested groups.
    ALIASES: ClassVar[Mapping[str, str]] = {}

    def __post_init__(self) -> None:
        hints = _hints(type(self))
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            conformed = _conform(value, hints.get(f.name, Any), self._where(f.name))
            if conformed is not value:
                object.__setattr__(self, f.name, conformed)
        self.validate()

    # -- for subclasses ---------------------------------------------------------------------
    def validate(self) -> None:
        """Range and cross-field checks; call :meth:`require` for each."""

    def require(self, ok: bool, message: str) -> None:
        """Raise :class:`SettingsError` with ``message`` (prefixed by the class) unless ``ok``."""
        if not ok:
            raise SettingsError(f"{type(self).__name__}: {message}")

    def positive(self, *names: str, allow_none: bool = False, allow_zero: bool = False) -> None:
        """Each named field is a finite number > 0 (>= 0 with ``allow_zero``; None if allowed)."""
        for name in names:
            v = getattr(self, name)
            if v is None and allow_none:
                continue
            ok = v is not None and math.isfinite(v) and (v >= 0 if allow_zero else v > 0)
            bound = ">= 0" if allow_zero else "> 0"
            self.require(ok, f"{name} must be {bound}{' or None' if allow_none else ''}, got {v}")

    def _where(self, name: str) -> str:
        return f"{type(self).__name__}.{name}"

    def __getattr__(self, name: str) -> Any:
        # Only called when normal lookup fails: resolves a flat alias (``s.guide_points``) to
        # its grouped field (``s.guide.points``).
        aliases = type(self).ALIASES
        if name in aliases:
            group, _, leaf = aliases[name].partition(".")
            return getattr(getattr(self, group), leaf)
        raise AttributeError(f"{type(self).__name__} has no setting {name!r}")

    # -- building ---------------------------------------------------------------------------
    def replace(self: S, **overrides: Any) -> S:
        """A copy with ``overrides`` applied (``None`` keeps the current value); checked."""
        return build_settings(type(self), self, **overrides)

    @classmethod
    def from_dict(cls: type[S], data: Mapping[str, Any]) -> S:
        """Inverse of :meth:`to_dict` (lists become tuples, groups come from dicts); checked.

        Keys of :attr:`ALIASES` (a flat layout that older files wrote) are accepted too.
        """
        if not isinstance(data, Mapping):
            raise SettingsError(f"{cls.__name__}: expected a table of settings, got {data!r}")
        return cls(**_grouped(cls, dict(data)))

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict (tuples become lists, groups become dicts)."""
        return settings_dict(self)


def build_settings(cls: type[T], base: T | None = None, **overrides: Any) -> T:
    """``cls`` (or a copy of ``base``) with ``overrides`` applied; unknown keys raise.

    ``None`` values in ``overrides`` mean "keep the default", so CLI options can be passed
    through unconditionally. Flat aliases of grouped fields (``ALIASES``) are accepted.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    given = {k: v for k, v in overrides.items() if v is not None}
    given = _grouped(cls, given, base)
    if base is None:
        return cls(**given)
    return dataclasses.replace(base, **given)  # type: ignore[type-var]


def settings_dict(settings: Any) -> dict[str, Any]:
    """JSON-friendly dict of a settings dataclass (tuples become lists, groups dicts).

    A class with ``ALIASES`` is written in its flat layout (each grouped field under its alias),
    so files keep the layout they had before the fields were grouped.
    """
    out: dict[str, Any] = {}
    flat = {path: alias for alias, path in getattr(type(settings), "ALIASES", {}).items()}
    for f in dataclasses.fields(settings):
        value = getattr(settings, f.name)
        if flat and dataclasses.is_dataclass(value) and not isinstance(value, type):
            rest = {}
            for g in dataclasses.fields(value):
                alias = flat.get(f"{f.name}.{g.name}")
                if alias is None:
                    rest[g.name] = _plain(getattr(value, g.name))
                else:
                    out[alias] = _plain(getattr(value, g.name))
            if rest:
                out[f.name] = rest
            continue
        out[f.name] = _plain(value)
    return out


def settings_from_dict(cls: type[T], data: Mapping[str, Any]) -> T:
    """Inverse of :func:`settings_dict`; unknown keys raise :class:`SettingsError`."""
    if isinstance(cls, type) and issubclass(cls, Settings):
        return cls.from_dict(data)
    if not isinstance(data, Mapping):
        raise SettingsError(f"{cls.__name__}: expected a table of settings, got {data!r}")
    kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    return cls(**_grouped(cls, kwargs))


# -- internals --------------------------------------------------------------------------------
def _plain(v: Any) -> Any:
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return settings_dict(v)
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v


def _grouped(cls: type, given: dict[str, Any], base: Any = None) -> dict[str, Any]:
    """Check the keys of ``given`` and fold flat aliases into their nested groups."""
    fields = {f.name for f in dataclasses.fields(cls)}
    aliases: Mapping[str, str] = getattr(cls, "ALIASES", {})
    unknown = sorted(k for k in given if k not in fields and k not in aliases)
    if unknown:
        raise SettingsError(
            f"{cls.__name__}: unknown setting(s) {', '.join(unknown)} "
            f"(known: {', '.join(sorted(fields | set(aliases)))})"
        )
    out = {k: v for k, v in given.items() if k in fields}
    nested: dict[str, dict[str, Any]] = {}
    for k, v in given.items():
        if k in fields:
            continue
        group, _, leaf = aliases[k].partition(".")
        nested.setdefault(group, {})[leaf] = v
    for group, values in nested.items():
        current = out.get(group)
        if current is None and base is not None:
            current = getattr(base, group)
        hint = _hints(cls).get(group)
        group_cls = _settings_class(hint)
        if group_cls is None:  # pragma: no cover - a wrong ALIASES table is a bug
            raise SettingsError(f"{cls.__name__}: alias group {group!r} is not a settings group")
        if isinstance(current, Mapping):
            current = group_cls.from_dict(current)
        out[group] = (
            build_settings(group_cls, current, **values)
            if current is not None
            else group_cls.from_dict(values)
        )
    return out


def _hints(cls: type) -> dict[str, Any]:
    hints = _HINTS.get(cls)
    if hints is None:
        hints = typing.get_type_hints(cls)  # each class's annotations in its own module
        _HINTS[cls] = hints
    return hints


def _settings_class(hint: Any) -> type[Settings] | None:
    if isinstance(hint, type) and issubclass(hint, Settings):
        return hint
    for arg in get_args(hint):
        if isinstance(arg, type) and issubclass(arg, Settings):
            return arg
    return None


def _describe(hint: Any) -> str:
    origin = get_origin(hint)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(hint))
    if origin in (Union, types.UnionType):
        return " or ".join(_describe(a) for a in get_args(hint))
    if origin is tuple:
        args = get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a sequence of {_describe(args[0])}"
        return f"a sequence of {len(args)} ({', '.join(_describe(a) for a in args)})"
    if hint is type(None):
        return "None"
    if isinstance(hint, type):
        if issubclass(hint, Settings):
            return f"a {hint.__name__} or a table of its fields"
        return {int: "an integer", float: "a number", bool: "true or false", str: "a string"}.get(
            hint, hint.__name__
        )
    return str(hint)


class _Mismatch(Exception):
    pass


def _conform(value: Any, hint: Any, where: str) -> Any:
    try:
        return _match(value, hint)
    except _Mismatch:
        raise SettingsError(f"{where} must be {_describe(hint)}, got {value!r}") from None


def _match(value: Any, hint: Any) -> Any:
    if hint is Any or hint is object:
        return value
    origin = get_origin(hint)
    if origin is Literal:
        if any(value == a and type(value) is type(a) for a in get_args(hint)):
            return value
        raise _Mismatch
    if origin in (Union, types.UnionType):
        for arg in get_args(hint):
            try:
                return _match(value, arg)
            except _Mismatch:
                continue
        raise _Mismatch
    if hint is type(None):
        if value is None:
            return value
        raise _Mismatch
    if origin is tuple:
        if isinstance(value, str | bytes | Mapping) or not hasattr(value, "__iter__"):
            raise _Mismatch
        items = list(value)
        args = get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            conformed = tuple(_match(v, args[0]) for v in items)
        else:
            if len(items) != len(args):
                raise _Mismatch
            conformed = tuple(_match(v, a) for v, a in zip(items, args, strict=True))
        return value if isinstance(value, tuple) and conformed == value else conformed
    if isinstance(hint, type):
        if issubclass(hint, Settings):
            if isinstance(value, hint):
                return value
            if isinstance(value, Mapping):
                return hint.from_dict(value)
            raise _Mismatch
        if hint is bool:
            if isinstance(value, bool | np.bool_):
                return bool(value)
            raise _Mismatch
        if hint is int:
            if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
                raise _Mismatch
            return value if type(value) is int else int(value)
        if hint is float:
            if isinstance(value, bool | np.bool_) or not isinstance(
                value, int | float | np.integer | np.floating
            ):
                raise _Mismatch
            return value if type(value) is float else float(value)
        if hint is str:
            if isinstance(value, str):
                return value
            raise _Mismatch
        if origin is None and not isinstance(value, hint):
            raise _Mismatch
        return value
    return value  # dict[...], callables and other annotations are not checked here
