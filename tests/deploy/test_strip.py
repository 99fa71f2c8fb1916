"""Inference-only model files: no training state, identical outputs; checkpoints keep it."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from lyapunov_policy.deploy.export import strip
from lyapunov_policy.learning.train import train
from lyapunov_policy.policy import load_policy, read_policy_file
from tests.deploy.conftest import KINDS, demonstrations, states


def _training_keys(path) -> list[str]:
    return [k for k in read_policy_file(path)[1] if "train." in k]


@pytest.mark.parametrize("kind", KINDS)
def test_inference_only_file_gives_identical_outputs(model_files, tmp_path, kind):
    policy = load_policy(model_files[kind])
    path = policy.save(tmp_path / "s.lp", inference_only=True)
    assert _training_keys(path) == []
    stripped = load_policy(path)
    x = states(policy.goal)["random"]
    np.testing.assert_array_equal(stripped(x), policy(x))
    np.testing.assert_array_equal(stripped.value(x), policy.value(x))
    np.testing.assert_array_equal(stripped(x[0]), policy(x[0]))
    if kind != "seds":
        inner = stripped.nominal
        assert getattr(inner, "training_state", None) is None
        assert _training_keys(model_files[kind])  # the checkpoint keeps it: training resumes
        assert getattr(policy.nominal, "training_state", None) is not None
        assert path.stat().st_size < model_files[kind].stat().st_size


def test_strip_of_a_large_network(tmp_path):
    """A (128, 128, 128) 2D network: the Adam moments and the last iterate triple the file."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        policy = train(
            demonstrations(), "lyapunov", hidden=(128,) * 3, epochs=1, progress=False, threads=1
        ).policy
    full = policy.save(tmp_path / "full.lp")
    result = strip(full, tmp_path / "small.lp")
    assert result.source_size == full.stat().st_size
    assert result.size == result.path.stat().st_size
    # 33 537 float64 parameters (268 kB) are kept; 3 more copies of them and the multipliers go
    assert 268_000 < result.size < 300_000
    assert result.source_size > 3.5 * result.size
