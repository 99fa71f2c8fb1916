"""Checks of the values a policy reads: model-file config values and arrays, and states.

Every value read from a model file is checked before it is used or allocated (types,
finiteness, signs, shapes against the config and against :data:`MAX_DIMENSION`): a bad one
raises :class:`~lyapunov_policy.errors.ModelFileError` naming the field. A state with NaN,
±inf or complex entries raises :class:`~lyapunov_policy.errors.StateError`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.errors import ModelFileError, StateError
from lyapunov_policy.limits import MAX_DATASET_DIMENSION

FloatArray = NDArray[np.float64]

#: The largest state dimension a model file may declare (that of a dataset: a model comes from one).
MAX_DIMENSION = MAX_DATASET_DIMENSION


# -- checks of model-file values ------------------------------------------------------------------
def _is_real(value: Any) -> bool:
    """A real number (int or float, NumPy's included), never a bool."""
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(
        value, bool | np.bool_
    )


def _kind(value: Any) -> str:
    return type(value).__name__


def _short(value: Any, width: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= width else text[: width - 3] + "..."


def config_number(
    cfg: Any,
    key: Any,
    field: str = "",
    minimum: float | None = None,
    inclusive: bool = True,
    maximum: float | None = None,
    integer: bool = False,
) -> Any:
    """``cfg[key]`` as a finite float (an int with ``integer``) in [minimum, maximum] (the
    minimum excluded unless ``inclusive``), or :class:`ModelFileError` naming the config field
    ``field.key``."""
    name = f"{field}.{key}" if field else str(key)
    if not isinstance(cfg, dict) or key not in cfg:
        raise ModelFileError(f"config field {name!r} is missing")
    value = cfg[key]
    what = "an integer" if integer else "a finite number"
    ok = _is_real(value) and math.isfinite(value)
    if integer:
        ok = ok and float(value) == int(value)
    if ok and minimum is not None:
        ok = value >= minimum if inclusive else value > minimum
    if ok and maximum is not None:
        ok = value <= maximum
    if not ok:
        rng = []
        if minimum is not None:
            rng.append(f"{'>=' if inclusive else '>'} {minimum:g}")
        if maximum is not None:
            rng.append(f"<= {maximum:g}")
        bound = f" {' and '.join(rng)}" if rng else ""
        raise ModelFileError(f"config field {name!r} must be {what}{bound}, got {_short(value)}")
    return int(value) if integer else float(value)


def config_array(
    tensors: dict[str, Any], key: str, shape: tuple[int, ...], what: str = ""
) -> FloatArray:
    """Array ``key`` of a model file as float64, or :class:`ModelFileError` unless it exists,
    is real, has ``shape`` (from the config) and is finite."""
    if key not in tensors:
        raise ModelFileError(f"array {key!r} is missing")
    a = np.asarray(tensors[key])
    if a.dtype.kind not in "fiu":
        raise ModelFileError(f"array {key!r} has dtype {a.dtype}, expected real numbers")
    if tuple(a.shape) != tuple(shape):
        why = f" ({what})" if what else ""
        raise ModelFileError(f"array {key!r} has shape {a.shape}, expected {shape}{why}")
    out = np.asarray(a, dtype=np.float64)
    if not np.all(np.isfinite(out)):
        raise ModelFileError(f"array {key!r} contains NaN or infinite values")
    return out


def config_goal(tensors: dict[str, Any], dimension: int | None = None) -> FloatArray:
    """The ``goal`` array (d,) of a model file: 1 to :data:`MAX_DIMENSION` finite numbers (d =
    ``dimension`` when the config declares one), or :class:`ModelFileError`."""
    raw = np.asarray(tensors.get("goal", np.zeros((0, 0))))
    n = int(raw.shape[0]) if raw.ndim == 1 else -1
    if dimension is None and not 1 <= n <= MAX_DIMENSION:
        raise ModelFileError(
            f"array 'goal' must be a vector of 1 to {MAX_DIMENSION} numbers, got shape {raw.shape}"
        )
    d = n if dimension is None else dimension
    return config_array(tensors, "goal", (d,), f"the config says {d}D")


# -- checks of states ------------------------------------------------------------------------------
def check_states(x: FloatArray) -> FloatArray:
    """x (B, d) float64 itself, or :class:`StateError` naming the first row with NaN or ±inf.

    A single row costs well under 1 µs: its sum is finite only if every entry is (NaN and ±inf
    propagate); only a non-finite sum (or an overflowing one) runs the exact per-entry check.
    """
    if x.shape[0] == 1:
        total = sum(x.tolist()[0])
    else:
        with np.errstate(over="ignore"):
            total = float(np.sum(x))
    if math.isfinite(total):
        return x
    ok = np.isfinite(x).all(axis=1)  # (B,)
    if ok.all():  # the sum overflowed: huge but finite
        return x
    row = int(np.argmin(ok))
    raise StateError(
        f"state row {row} is not finite ({x[row].tolist()}); the policy needs finite positions (m)"
    )


def _as_states(x: Any, owner: str) -> NDArray[Any]:
    """``x`` as a float64 array, or :class:`StateError` for complex or non-numeric input (NumPy
    would drop an imaginary part with only a warning)."""
    arr = np.asarray(x)
    if arr.dtype == np.float64:
        return arr
    if arr.dtype.kind == "c":
        raise StateError(
            f"{owner}: positions must be real, got complex values (dtype {arr.dtype}); the "
            "imaginary part is not dropped silently"
        )
    if arr.dtype.kind not in "fiu":
        raise StateError(f"{owner}: positions must be real numbers, got dtype {arr.dtype}")
    return arr.astype(np.float64)
