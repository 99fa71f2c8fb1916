"""Small array helpers shared by every stage (one home for each)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def unit_rows(v: NDArray[Any]) -> NDArray[Any]:
    """Each row of ``v`` (B, d) divided by its Euclidean norm; rows of norm 0 stay 0.

    The dtype of ``v`` is kept (float32 in, float32 out).
    """
    n = np.sqrt(np.einsum("ij,ij->i", v, v))[:, None]  # (B, 1)
    return np.divide(v, n, out=np.zeros_like(v), where=n > 0)
