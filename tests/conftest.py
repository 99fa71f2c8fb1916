"""Shared test settings: batch sizes, tolerances by dtype, the shared scenes as fixtures.

The scene texts themselves live in :mod:`tests.scenes` (importable by any test module).
"""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy import parse_scene
from tests.scenes import DIVIDED, block_scene

#: Batch sizes every batched kernel is checked at (a batch must equal a per-sample loop).
BATCH_SIZES = (1, 10)

#: One written tolerance policy: (rtol, atol) by dtype.
TOLERANCES = {np.dtype(np.float32): (1e-5, 1e-6), np.dtype(np.float64): (1e-10, 1e-12)}


def tolerance(dtype: object) -> tuple[float, float]:
    """(rtol, atol) for comparing arrays of ``dtype``."""
    return TOLERANCES[np.dtype(dtype)]  # type: ignore[call-overload]


@pytest.fixture(params=BATCH_SIZES, ids=lambda b: f"B{b}")
def batch_size(request: pytest.FixtureRequest) -> int:
    return int(request.param)


@pytest.fixture
def block():
    """One 0.2 m block above the line to the goal (tests.scenes.block_scene)."""
    return parse_scene(block_scene(), where="<block>")


@pytest.fixture
def divided():
    """A wall splits the workspace: the left half cannot reach the goal."""
    return parse_scene(DIVIDED, where="<divided>")
