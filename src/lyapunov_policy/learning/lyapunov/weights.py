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

FloatArray = NDArray[np.float64]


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
    return g, float(scale), widths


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
