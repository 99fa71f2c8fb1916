"""The parameters of the Lyapunov network as NumPy arrays: their names, shapes and checks.

One home for the layout that the torch network (:mod:`.network`), the NumPy kernel
(:mod:`.kernel`) and model files share: the arrays are keyed by the network's state-dict names
(``hidden_layers.k.weight`` (H_k, H_{k-1}), ``hidden_layers.k.bias`` (H_k,), ``output.weight``
(1, H_L), ``output.bias`` (1,)), float64. Nothing here needs torch.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.errors import ModelFileError, TrainingError
from lyapunov_policy.learning.lyapunov.settings import default_hidden
from lyapunov_policy.limits import MAX_MEMORY_BYTES, MAX_NETWORK_WIDTH

FloatArray = NDArray[np.float64]

#: Hidden layers of a Lyapunov network (Table A1 uses 3); deeper ones are refused up front.
MAX_NETWORK_DEPTH = 32


def checked_architecture(
    goal: ArrayLike, scale: float, hidden: Sequence[int] | None
) -> tuple[FloatArray, float, tuple[int, ...]]:
    """(goal (d,) float64, scale s, hidden widths) of a network, or a :class:`TrainingError`.

    ``hidden`` None gives the Table A1 widths of the dimension.
    """
    g = np.asarray(goal, dtype=np.float64).ravel()
    if g.size < 1 or not np.all(np.isfinite(g)):
        raise TrainingError(f"LyapunovNet: the goal must be a finite vector, got {g}")
    if not (math.isfinite(scale) and scale > 0):
        raise TrainingError(f"LyapunovNet: the scale must be a positive length, got {scale}")
    widths = default_hidden(int(g.size)) if hidden is None else tuple(int(h) for h in hidden)
    if not widths or min(widths) < 1:
        raise TrainingError(f"LyapunovNet: bad hidden widths {widths}")
    check_network_size(int(g.size), widths, TrainingError)
    return g, float(scale), widths


def check_network_size(
    dimension: int, hidden: Sequence[int], error: type[Exception] = ModelFileError
) -> None:
    """Raise ``error`` for widths above ``MAX_NETWORK_WIDTH``, more than
    :data:`MAX_NETWORK_DEPTH` layers, or parameters beyond ``MAX_MEMORY_BYTES`` (float64), before
    anything is allocated (a file declaring 200000 units would ask for hundreds of GB)."""
    if len(hidden) > MAX_NETWORK_DEPTH:
        raise error(
            f"hidden widths {_brief(hidden)}: {len(hidden)} layers, the limit is "
            f"{MAX_NETWORK_DEPTH}"
        )
    if max(hidden, default=0) > MAX_NETWORK_WIDTH:
        raise error(
            f"hidden widths {_brief(hidden)}: {max(hidden)} units in a layer, the limit is "
            f"{MAX_NETWORK_WIDTH} (lyapunov_policy.limits.MAX_NETWORK_WIDTH)"
        )
    n = sum(int(np.prod(s)) for s in parameter_shapes(dimension, hidden).values())
    if 8 * n > MAX_MEMORY_BYTES:
        raise error(
            f"hidden widths {_brief(hidden)}: {n} parameters ({8 * n / 1e9:.3g} GB), the limit "
            f"is {MAX_MEMORY_BYTES / 1e9:.3g} GB"
        )


def read_hidden(value: Any, dimension: int) -> tuple[int, ...]:
    """A model file's ``hidden`` config: 1 to :data:`MAX_NETWORK_DEPTH` integers in [1,
    ``MAX_NETWORK_WIDTH``] within the memory limit, or :class:`ModelFileError`."""
    ints = isinstance(value, list) and all(
        isinstance(h, int) and not isinstance(h, bool) for h in value
    )
    if not ints or not value or min(value) < 1:
        raise ModelFileError(
            f"config field 'hidden' must be a list of positive integers, got {_brief(value)}"
        )
    widths = tuple(value)
    check_network_size(dimension, widths, ModelFileError)
    return widths


def _brief(value: Any) -> str:
    text = repr(list(value) if isinstance(value, tuple) else value)
    return text if len(text) <= 60 else text[:57] + "..."


def parameter_shapes(dimension: int, hidden: Sequence[int]) -> dict[str, tuple[int, ...]]:
    """The shape of every parameter, in the network's state-dict order."""
    sizes = (dimension, *hidden)
    shapes: dict[str, tuple[int, ...]] = {}
    for k in range(len(hidden)):
        shapes[f"hidden_layers.{k}.weight"] = (sizes[k + 1], sizes[k])
        shapes[f"hidden_layers.{k}.bias"] = (sizes[k + 1],)
    shapes["output.weight"] = (1, sizes[-1])
    shapes["output.bias"] = (1,)
    return shapes


def check_weights(
    arrays: Mapping[str, NDArray[Any]],
    shapes: Mapping[str, tuple[int, ...]],
    hidden: Sequence[int],
    dimension: int,
) -> None:
    """Raise :class:`ModelFileError` unless ``arrays`` has exactly the parameters of
    ``shapes`` (:func:`parameter_shapes`), each of its shape and finite."""
    missing = sorted(set(shapes) - set(arrays))
    extra = sorted(set(arrays) - set(shapes))
    if missing or extra:
        raise ModelFileError(
            f"network weights do not match the architecture {tuple(hidden)} "
            f"(missing: {missing or 'none'}, unexpected: {extra or 'none'})"
        )
    for k, shape in shapes.items():
        a = np.asarray(arrays[k])
        if tuple(a.shape) != tuple(shape):
            raise ModelFileError(
                f"weight {k!r} has shape {a.shape}, the architecture {tuple(hidden)} "
                f"in {dimension}D needs {tuple(shape)}"
            )
        if not np.all(np.isfinite(a)):
            raise ModelFileError(f"weight {k!r} contains NaN or infinite values")


def layers_from_arrays(
    arrays: Mapping[str, NDArray[Any]], n_hidden: int
) -> list[tuple[FloatArray, FloatArray]]:
    """[(W (in, out), b (out,)) float64] for every layer, the output layer last."""
    names = [f"hidden_layers.{k}" for k in range(n_hidden)] + ["output"]
    return [
        (
            np.asarray(arrays[f"{n}.weight"], dtype=np.float64).T.copy(),
            np.asarray(arrays[f"{n}.bias"], dtype=np.float64).copy(),
        )
        for n in names
    ]
