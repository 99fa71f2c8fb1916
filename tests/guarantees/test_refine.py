"""Counterexample-guided refinement: new demonstrations from counterexamples, retraining."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from lyapunov_policy import parse_scene
from lyapunov_policy.errors import SettingsError
from lyapunov_policy.guarantees.refine import (
    RefineError,
    RefineSettings,
    cluster_starts,
    refine,
    refine_settings,
)
from lyapunov_policy.learning.lyapunov import LyapunovNet, LyapunovPolicy
from lyapunov_policy.policy import SpeedProfile
from tests.conftest import REFINE_BLOCK as BLOCK

FALSIFY = {
    "grid_step": 0.1,
    "max_rollouts": 60,
    "adversarial_starts": 4,
    "adversarial_steps": 10,
}


@pytest.fixture(scope="module")
def scene(refine_scene):
    """The scene the shared refinement start (``refine_start``, tests/conftest.py) is on."""
    return refine_scene


def test_cluster_starts_keeps_one_per_cell_and_caps_spread_out():
    pts = np.array([[0.01, 0.01], [0.02, 0.02], [0.51, 0.5], [0.52, 0.51], [0.9, 0.9]])
    pick = cluster_starts(pts, -pts[:, 0], 0.1, 10)
    assert len(pick) == 3  # three occupied cells
    assert {tuple(np.floor(pts[i] / 0.1)) for i in pick} == {(0, 0), (5, 5), (9, 9)}
    two = cluster_starts(pts, -pts[:, 0], 0.1, 2)
    assert len(two) == 2
    chosen = pts[two]
    assert np.linalg.norm(chosen[0] - chosen[1]) > 0.8  # farthest-point: the two extremes
    assert len(cluster_starts(np.zeros((0, 2)), np.zeros(0), 0.1, 3)) == 0


@pytest.mark.filterwarnings("ignore:Lyapunov training ended")
def test_refine_adds_demonstrations_from_counterexamples_and_retrains(scene, refine_start):
    demos, policy = refine_start
    res = refine(policy, scene, demos, rounds=2, max_starts=3, epochs=10, falsify_with=FALSIFY)
    assert res.rounds, "the briefly trained policy must have counterexamples"
    first = res.rounds[0]
    assert first["total"] > 0 and sum(first["counterexamples"].values()) == first["total"]
    assert 1 <= first["starts"] <= 3
    assert first["planned"] + first["failed"] <= first["starts"]
    added = res.demonstrations_added
    assert added >= 1
    assert res.demos.n_trajectories == demos.n_trajectories + added
    assert res.demos.dt == demos.dt
    # The new demonstrations start at free counterexample locations and end at the goal.
    new_starts = res.demos.starts[demos.n_trajectories :]
    assert np.all(scene.is_free(new_starts))
    ends = np.array([p[-1] for p, _ in res.demos.trajectories()])
    assert np.all(np.linalg.norm(ends - scene.goal, axis=1) < 1e-6)
    assert res.policy is not policy and res.status in ("clean", "budget", "no_new_demonstrations")
    assert res.policy.net.hidden == policy.net.hidden  # retrained from the current weights
    assert first["train_status"] in ("converged", "budget", "violated")
    assert set(first["after"]) == set(first["counterexamples"])
    assert res.wall_time > 0 and all("time" in r for r in res.rounds)
    summary = res.summary()
    assert summary["demonstrations_added"] == added
    assert json.dumps(summary)


@pytest.mark.filterwarnings("ignore:Lyapunov training ended")
def test_retraining_is_capped_by_what_is_left_of_the_time_budget(scene, refine_start, monkeypatch):
    import lyapunov_policy.guarantees.refine as refine_module

    budgets = []
    real = refine_module.fit_lyapunov

    def spy(*args, **kwargs):
        budgets.append(kwargs.get("time_budget"))
        return real(*args, **kwargs)

    monkeypatch.setattr(refine_module, "fit_lyapunov", spy)
    demos, policy = refine_start
    res = refine(policy, scene, demos, rounds=1, max_starts=1, epochs=5, time_budget=600.0,
                 falsify_with=FALSIFY)  # fmt: skip
    assert len(budgets) == 1 and budgets[0] is not None
    assert 1.0 <= budgets[0] < 600.0  # the falsification and the planning came first
    assert res.rounds[0]["planned"] == 1
    refine(policy, scene, demos, rounds=1, max_starts=1, epochs=5, falsify_with=FALSIFY)
    assert budgets[1] is None  # no refinement budget: the model's own settings apply


def test_refine_with_zero_rounds_changes_nothing(scene, refine_start):
    demos, policy = refine_start
    res = refine(policy, scene, demos, rounds=0, falsify_with=FALSIFY)
    assert res.rounds == [] and res.policy is policy and res.demos is demos
    assert res.final.found and res.status == "budget"


def test_bad_input_raises(scene, refine_start):
    demos, policy = refine_start
    with pytest.raises(SettingsError, match="kinds"):
        refine(policy, scene, demos, kinds=("wobbly",))
    with pytest.raises(SettingsError, match="kinds"):
        refine(policy, scene, demos, kinds=())
    with pytest.raises(SettingsError, match="max_starts"):
        refine(policy, scene, demos, max_starts=0)
    other = LyapunovPolicy(
        LyapunovNet([0.1, 0.1], 1.0, (4,), dtype=torch.float64), SpeedProfile(0.5, 0.05)
    )
    moved = parse_scene(BLOCK.replace("goal = [0.9, 0.5]", "goal = [0.1, 0.1]"))
    with pytest.raises(RefineError, match="goal"):
        refine(other, moved, demos)


def test_refine_settings_take_numpy_kinds_and_check_every_construction():
    s = refine_settings(kinds=np.array(["stuck", "critical"]), rounds=2)
    assert s.kinds == ("stuck", "critical") and all(type(k) is str for k in s.kinds)
    assert RefineSettings.from_dict(s.to_dict()) == s
    with pytest.raises(SettingsError, match="epochs"):
        s.replace(epochs=0)
