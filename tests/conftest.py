"""Shared test settings: batch sizes, tolerances by dtype, the shared scenes as fixtures.

The scene texts themselves live in :mod:`tests.scenes` (importable by any test module). The
fixtures below the scenes are shared by a stage's tests and the CLI tests (:mod:`tests.test_cli`):
the Rosenbrock demonstrations, the small ``reproduce()`` run and the refinement start.
"""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy import Demonstrations, parse_scene
from tests.scenes import DIVIDED, SMALL, block_scene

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


# -- learning: synthetic demonstrations (tests/learning/test_lyapunov.py, tests/test_cli.py) ------

#: The goal of the Rosenbrock-like V* and the starts of its descent paths.
ROSENBROCK_GOAL = np.array([1.0, 1.0])
ROSENBROCK_STARTS = np.array(
    [[0.0, 1.0], [0.3, 1.3], [-0.3, 1.2], [0.6, 1.5], [-1.2, 1.8], [1.5, 2.4], [-0.8, -0.3]]
)


def _rosen_grad(p: np.ndarray) -> np.ndarray:
    x, y = p[..., 0], p[..., 1]
    return np.stack([-2 * (1 - x) - 40 * x * (y - x * x), 20 * (y - x * x)], -1)


def rosenbrock_demos(unit: float = 1.0, step: float = 0.05, speed: float = 0.5) -> Demonstrations:
    """Constant-speed descent paths of V*(x, y) = (1 − x)² + 10 (y − x²)² from
    ROSENBROCK_STARTS (all integrated at once), ending at the goal (1, 1). Paths from above the
    curved valley first drop into it, *away* from the goal, so no quadratic V explains them."""
    goal = ROSENBROCK_GOAL
    dt = step / speed
    p = ROSENBROCK_STARTS.copy()
    paths = [[q.copy()] for q in p]
    done = np.zeros(len(p), dtype=bool)
    h, acc = 2e-3, 0.0
    for _ in range(20000):
        done |= np.linalg.norm(p - goal, axis=1) < step
        if done.all():
            break
        g = _rosen_grad(p)
        p = np.where(done[:, None], p, p - h * g / np.linalg.norm(g, axis=1, keepdims=True))
        acc += h
        if acc >= step - 1e-12:
            acc = 0.0
            for k in np.flatnonzero(~done):
                paths[k].append(p[k].copy())
    trajs = []
    for path in paths:
        pos = np.vstack([*path, goal]) * unit
        vel = np.vstack([np.diff(pos, axis=0) / dt, np.zeros((1, 2))])
        trajs.append((pos, vel))
    return Demonstrations.from_trajectories(trajs, goal * unit, dt)


@pytest.fixture(scope="module")
def demos() -> Demonstrations:
    """The Rosenbrock descent paths (:func:`rosenbrock_demos`)."""
    return rosenbrock_demos()


# -- experiments: the small reproduce() run (tests/experiments/test_reproduce.py, test_cli) -------

#: Tiny budgets for reproduce() on the SMALL scene.
REPRODUCE_TINY = {
    "workers": 1,
    "lyapunov": {"hidden": (16, 16), "epochs": 40},
    "seds": {"max_iterations": 30},
    "field_resolution": 40,
}


@pytest.fixture(scope="session")
def reproduce_run(tmp_path_factory):
    """(scene, output directory, result) of one reproduce() of the SMALL scene; expensive, so
    one run serves both test modules that read it."""
    from lyapunov_policy.experiments.reproduce import reproduce

    out = tmp_path_factory.mktemp("small")
    scene = parse_scene(SMALL, where="small.toml")
    return scene, out, reproduce(scene, out, progress=False, **REPRODUCE_TINY)


# -- guarantees: the refinement start (tests/guarantees/test_refine.py, tests/test_cli.py) --------

#: The block scene with shorter demonstrations and evaluations, for refinement.
REFINE_BLOCK = block_scene(via_points=15, steps=300)


@pytest.fixture(scope="session")
def refine_scene():
    return parse_scene(REFINE_BLOCK, where="test:block")


@pytest.fixture(scope="session")
def refine_start(refine_scene):
    """Two demonstrations from the right half and a planted policy whose V is negative on the
    strip 0.3 < x < 0.5 (a tanh dip deeper than ‖u‖), so the falsifier must find
    counterexamples there; expensive (IPOPT), so one start serves both test modules."""
    import torch

    from lyapunov_policy.demos.collect import collect
    from lyapunov_policy.learning.lyapunov import LyapunovNet, LyapunovPolicy
    from lyapunov_policy.policy import SpeedProfile

    scene = refine_scene
    demos = collect(scene, starts=[[0.8, 0.2], [0.8, 0.8]], workers=1, progress=False)
    net = LyapunovNet(scene.goal, 1.0, (2,), dtype=torch.float64)
    k = 40.0
    net.load_arrays(
        {
            "hidden_layers.0.weight": np.array([[k, 0.0], [k, 0.0]]),
            "hidden_layers.0.bias": np.array([0.6 * k, 0.4 * k]),
            "output.weight": np.array([[-1.0, 1.0]]),
            "output.bias": np.zeros(1),
        }
    )
    policy = LyapunovPolicy(net, SpeedProfile.for_scene(scene.velocity_limit, scene.scale))
    assert policy.value(np.array([0.4, 0.2])) < 0
    return demos, policy
