"""NaN, infinite, complex and misshapen states raise StateError in every checked entry point of
every policy type (``policy(x)``, ``value``, ``velocity_and_value``; the modulated wrapper and
the runtime included); the batched kernels stay the unchecked fast path."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lyapunov_policy.avoidance.modulation import ModulatedPolicy
from lyapunov_policy.deploy.runtime import RuntimePolicy
from lyapunov_policy.errors import StateError
from lyapunov_policy.learning.lyapunov import LyapunovPolicy
from lyapunov_policy.learning.lyapunov.weights import parameter_shapes
from lyapunov_policy.learning.seds import SEDSPolicy
from lyapunov_policy.policy import AttractorPolicy, Policy, SpeedProfile, check_states
from tests.deploy.conftest import SCENE

GOAL = SCENE.goal
SPEED = SpeedProfile.for_scene(SCENE.velocity_limit, SCENE.scale)


def tiny_lyapunov(hidden: tuple[int, ...] = (8,), seed: int = 0) -> LyapunovPolicy:
    """A random 2D network (no training): what is tested is the checks, not the model."""
    rng = np.random.default_rng(seed)
    weights = {k: 0.5 * rng.standard_normal(s) for k, s in parameter_shapes(2, hidden).items()}
    return LyapunovPolicy.from_weights(GOAL, SCENE.scale, hidden, weights, SPEED)


def tiny_seds() -> SEDSPolicy:
    means = np.array([[0.3, 0.3], [0.7, 0.6]])
    covs = np.stack([0.05 * np.eye(2)] * 2)
    A = np.stack([-np.eye(2), -2 * np.eye(2)])
    return SEDSPolicy(GOAL, [0.5, 0.5], means, covs, A, SPEED)


def make(kind: str) -> Policy:
    if kind == "attractor":
        return AttractorPolicy(GOAL, SPEED)
    if kind == "lyapunov":
        return tiny_lyapunov()
    if kind == "seds":
        return tiny_seds()
    if kind == "runtime":
        return RuntimePolicy(tiny_lyapunov())
    return ModulatedPolicy(tiny_lyapunov(), SCENE)


KINDS = ("attractor", "lyapunov", "seds", "modulated", "runtime")
POLICIES = {k: make(k) for k in KINDS}
CALLS = {
    "call": lambda p, x: p(x),
    "value": lambda p, x: p.value(x),
    "velocity_and_value": lambda p, x: p.velocity_and_value(x),
}
# name -> (state, a word the message must contain)
BAD_STATES = {
    "nan": (np.array([np.nan, np.nan]), "not finite"),
    "inf": (np.array([np.inf, 0.0]), "not finite"),
    "row2_nan": (np.array([[0.2, 0.3], [0.4, 0.9], [0.5, np.nan]]), "row 2"),
    "complex": (np.array([0.2 + 1e-3j, 0.3]), "complex"),
    "torch_nan": (torch.tensor([float("nan"), 0.2], dtype=torch.float64), "not finite"),
    "wrong_shape": (np.zeros(3), "shape"),
    "text": (np.array(["a", "b"]), "real numbers"),
}


@pytest.mark.parametrize("state", sorted(BAD_STATES))
@pytest.mark.parametrize("call", sorted(CALLS))
@pytest.mark.parametrize("kind", KINDS)
def test_bad_state_raises_state_error(kind: str, call: str, state: str) -> None:
    x, word = BAD_STATES[state]
    before = np.array(x, copy=True) if isinstance(x, np.ndarray) else x.clone()
    with pytest.raises(StateError, match=word):
        CALLS[call](POLICIES[kind], x)
    same = np.asarray(before).astype(str) == np.asarray(x).astype(str)
    assert same.all()  # the input is untouched


@pytest.mark.parametrize("kind", KINDS)
def test_good_states_still_work_and_keep_their_type(kind: str) -> None:
    p = POLICIES[kind]
    x = np.array([[0.2, 0.3], [0.9, 0.9]])
    v, value = p.velocity_and_value(x)
    assert v.shape == (2, 2) and value.shape == (2,) and np.all(np.isfinite(v))
    assert np.allclose(p(x), v) and np.allclose(p.value(x), value)
    t = torch.tensor(x[0])
    assert isinstance(p(t), torch.Tensor) and p(t).shape == (2,)
    assert np.allclose(p([0.2, 0.3]), v[0])  # lists and ints are fine
    assert np.isfinite(p.value(np.array([1, 0])))


def test_the_batched_kernel_is_the_unchecked_fast_path() -> None:
    p = POLICIES["attractor"]
    assert np.isnan(p.batch_velocity(np.array([[np.nan, 0.2]]))).all()
    with pytest.raises(StateError):
        POLICIES["runtime"].batch_velocity(np.array([[np.nan, 0.2]]))  # runtime checks it too


def test_check_states_accepts_huge_finite_values_and_names_the_row() -> None:
    huge = np.full((3, 2), 1e308)  # the sum overflows; the entries are finite
    assert check_states(huge) is huge
    with pytest.raises(StateError, match=r"row 1 .*\[inf, 0.0\]"):
        check_states(np.array([[0.0, 0.0], [np.inf, 0.0]]))
