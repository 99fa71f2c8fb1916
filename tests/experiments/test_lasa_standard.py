"""The standard LASA protocol (experiments/lasa_standard.py) and the models run_lasa saves."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from lyapunov_policy.demos.lasa import load_lasa
from lyapunov_policy.errors import DatasetError
from lyapunov_policy.experiments.lasa_standard import PROTOCOLS, evaluate_lasa_standard
from lyapunov_policy.policy import Policy, load_policy


class Linear(Policy):
    """v = −x / τ: Euler gives x_n = x_0 (1 − dt/τ)^n exactly."""

    def __init__(self, tau: float) -> None:
        self.goal = np.zeros(2)
        self.tau = tau

    def batch_velocity(self, x):
        return -x / self.tau

    def batch_value(self, x):
        return np.sum(x * x, axis=1)


def test_rollouts_use_each_demos_own_step_and_length():
    tau = 0.5
    m = evaluate_lasa_standard(Linear(tau), "Angle", [2, 6], grid_size=4)
    recorded = load_lasa("Angle", [2, 6])
    expected = [
        np.linalg.norm(pos[0]) * (1 - dt / tau) ** (len(pos) - 1)
        for (pos, _), dt in zip(
            recorded.trajectories(), recorded.metadata["dt_per_demo"], strict=True
        )
    ]
    finals = [d["final_distance"] for d in m["per_demo"]]
    np.testing.assert_allclose(finals, expected, rtol=1e-9)
    assert m["final_distance_max"] == pytest.approx(max(expected))
    assert [d["demo"] for d in m["per_demo"]] == [2, 6] and m["eval_demos"] == [2, 6]
    assert m["spurious"] == 0 and m["grid_starts"] == 16 and m["tolerance"] == 0.5
    assert m["dtw_n"] > 0 and m["swept_area"] > 0 and m["frechet"] > m["dtw_n"]


def test_spurious_count_uses_the_standard_tolerance():
    # Radially inwards, stopping on the circle r = 0.7 mm: converged at 1 mm, not at 0.5 mm.
    class Ring(Policy):
        def __init__(self):
            self.goal = np.zeros(2)

        def batch_velocity(self, x):
            r = np.linalg.norm(x, axis=1, keepdims=True)
            speed = 40.0 * np.clip((r - 0.7) / 5.0, 0.0, 1.0)
            return -np.divide(x, r, out=np.zeros_like(x), where=r > 0) * speed

        def batch_value(self, x):
            return np.sum(x * x, axis=1)

    strict = evaluate_lasa_standard(Ring(), "Angle", [1], grid_size=4)
    loose = evaluate_lasa_standard(Ring(), "Angle", [1], grid_size=4, standard_tolerance=1.0)
    assert strict["spurious"] == 16 and loose["spurious"] == 0
    assert strict["spurious_stalled"] == 16


def test_policy_must_be_2d_at_the_origin():
    class Away(Linear):
        def __init__(self):
            super().__init__(1.0)
            self.goal = np.ones(2)

    with pytest.raises(DatasetError, match="goal at the origin"):
        evaluate_lasa_standard(Away(), "Angle", [1])


def test_protocols():
    assert PROTOCOLS["all-demos"] == (tuple(range(1, 8)), tuple(range(1, 8)))
    assert PROTOCOLS["held-out"] == ((1, 2, 3, 4), (5, 6, 7))


def test_run_lasa_saves_loadable_models_with_their_speed(tmp_path):
    from lyapunov_policy.experiments.lasa import run_lasa

    with warnings.catch_warnings():  # quick budgets leave the Lyapunov constraints violated
        warnings.simplefilter("ignore")
        run = run_lasa(tmp_path, shapes=["Angle"], quick=True, progress=False, grid_size=4,
                       train_demos=[1, 2], test_demos=[3])  # fmt: skip
    for method in ("lyapunov", "seds"):
        row = run.results["results"][method]["Angle"]
        path = tmp_path / "Angle" / f"{method}.lp"
        assert row["model"] == str(path) and row["train_cpu_time"] > 0
        policy = load_policy(path)
        again = evaluate_lasa_standard(policy, "Angle", [3], grid_size=4)
        for key in ("dtw_n", "swept_area", "frechet", "velocity_rmse", "unit_vector_mse"):
            assert again[key] == row["standard"][key]
        assert policy.speed.max_speed == pytest.approx(row["speed"]["max_speed"])  # type: ignore[attr-defined]
        assert policy.speed.max_speed > 5.0  # type: ignore[attr-defined]  # mm/s, not m/s
    assert run.results["summary"]["lyapunov"]["standard"]["spurious_total"] >= 0
    assert "Standard definitions" in run.markdown_path.read_text()


def test_cli_protocol_and_explicit_demos_conflict(tmp_path):
    from lyapunov_policy.cli.main import main

    argv = ["lasa", "-o", str(tmp_path), "--quick", "--protocol", "held-out"]
    assert main([*argv, "--train-demos", "1-3"]) == 2
    assert not list(tmp_path.iterdir())
