"""Training and batched evaluation on CUDA (issue #16): run where a GPU is present.

On a machine without CUDA these tests are skipped with the reason shown in pytest's summary
(``-rs``); they are not skipped anywhere else.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from lyapunov_policy.learning.lyapunov.policy import LyapunovPolicy
from lyapunov_policy.learning.train import train
from lyapunov_policy.policy import load_policy
from tests.deploy.conftest import demonstrations, states

pytestmark = pytest.mark.skipif(
    not torch.cuda.is_available(),
    reason="no CUDA device: torch.cuda.is_available() is False (the GPU tests need one)",
)


def _fit(device: str) -> LyapunovPolicy:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        result = train(
            demonstrations(),
            "lyapunov",
            device=device,
            epochs=3,
            hidden=(16, 16),
            seed=0,
            progress=False,
            dtype="float64",
        )
    assert isinstance(result.policy, LyapunovPolicy)
    assert result.info["device"].startswith(device)
    return result.policy


def test_cuda_training_keeps_the_contract(tmp_path):
    policy = _fit("cuda")
    x = states(policy.goal)["random"]
    v, value = policy.velocity_and_value(x)
    assert v.shape == x.shape and value.shape == (len(x),)
    assert np.all(np.isfinite(v)) and np.all(value > 0)
    assert policy.value(policy.goal) == 0.0
    np.testing.assert_array_equal(policy(policy.goal), np.zeros(2))
    limit = np.asarray(policy.speed.velocity_limit)
    assert np.all(np.abs(v) <= limit + 1e-12)
    np.testing.assert_array_equal(load_policy(policy.save(tmp_path / "cuda.lp"))(x), v)
    # Same seed, same data: CPU and CUDA float64 training agree to rounding.
    cpu = _fit("cpu")
    np.testing.assert_allclose(policy.value(x), cpu.value(x), rtol=1e-6, atol=1e-9)


def test_cuda_batched_evaluation_matches_numpy():
    policy = _fit("cpu")
    x = states(policy.goal)["random"]
    net = policy.net.to("cuda")
    value, grad = net.value_and_gradient(torch.as_tensor(x, device="cuda"))
    ref_value, ref_grad = policy.value_and_gradient(x)
    np.testing.assert_allclose(value.detach().cpu().numpy(), ref_value, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(grad.detach().cpu().numpy(), ref_grad, rtol=1e-10, atol=1e-12)
    v = policy(torch.as_tensor(x, device="cuda"))  # torch in, torch out, on the same device
    assert v.device.type == "cuda"
    np.testing.assert_array_equal(v.cpu().numpy(), policy(x))
