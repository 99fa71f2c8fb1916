"""A scene dict (the layout of ``docs/scenes.md``) written out as TOML text, so that a scene
made in code goes through the same reader and checks as a scene file."""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from typing import Any

import numpy as np

from lyapunov_policy.errors import SceneError

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: Any, where: str) -> str:
    if not isinstance(k, str) or not k:
        raise SceneError(f"{where}: key {k!r}: keys must be non-empty strings")
    return k if _BARE_KEY.match(k) else json.dumps(k)


def _value(v: Any, key: str, where: str) -> str:
    """One TOML value (inline tables and arrays nested as needed)."""
    if isinstance(v, np.ndarray):
        v = v.tolist()
    elif isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string: JSON's escapes are TOML's
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x, f"{key}[{i}]", where) for i, x in enumerate(v)) + "]"
    if isinstance(v, Mapping):
        items = ", ".join(
            f"{_key(k, where)} = {_value(x, f'{key}.{k}', where)}" for k, x in v.items()
        )
        return "{ " + items + " }" if items else "{}"
    what = "None" if v is None else type(v).__name__
    hint = " (leave the key out for its default)" if v is None else ""
    raise SceneError(f"{where}: key '{key}': a scene value cannot be {what}{hint}")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list | tuple) and len(v) > 0 and all(isinstance(x, Mapping) for x in v)


def scene_toml(data: Mapping[str, Any], where: str = "<dict>") -> str:
    """TOML text of a scene dict (the layout of ``docs/scenes.md``): top-level values first,
    then each table (``[robot]``, ``[demonstrations]``, ...) and each array of tables
    (``[[obstacles]]``); nested tables inside them are written inline. Keys are not checked
    here (:func:`scene_from_dict` parses the text, which checks everything)."""
    if not isinstance(data, Mapping):
        raise SceneError(f"{where}: a scene must be a dict, got {type(data).__name__}")
    lines: list[str] = []
    tables: list[str] = []
    for k, v in data.items():
        if isinstance(v, Mapping):
            tables += ["", f"[{_key(k, where)}]"]
            tables += [
                f"{_key(kk, where)} = {_value(x, f'{k}.{kk}', where)}" for kk, x in v.items()
            ]
        elif _is_table_array(v):
            for i, entry in enumerate(v):
                tables += ["", f"[[{_key(k, where)}]]"]
                tables += [
                    f"{_key(kk, where)} = {_value(x, f'{k}[{i}].{kk}', where)}"
                    for kk, x in entry.items()
                ]
        else:
            lines.append(f"{_key(k, where)} = {_value(v, k, where)}")
    return "\n".join(lines + tables) + "\n"


__all__ = ["scene_toml"]
