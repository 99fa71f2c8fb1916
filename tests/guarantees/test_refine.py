"""Counterexample-guided refinement: new demonstrations from counterexamples, retraining."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from lyapunov_policy import parse_scene
from lyapunov_policy.errors import SettingsError
from lyapunov_policy.guarantees.falsify import Falsification
from lyapunov_policy.guarantees.refine import (
    RefineError,
    RefineSettings,
    backed_off_ends,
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


@pytest.mark.filterwarnings("ignore:Lyapunov training ended")
def test_first_search_modulation_and_clean_means_the_seeding_kinds(
    scene, refine_start, monkeypatch
):
    import lyapunov_policy.guarantees.refine as refine_module
    from lyapunov_policy.avoidance.modulation import ModulatedPolicy

    searched = []
    real = refine_module.falsify

    def spy(policy, *args, **kwargs):
        searched.append(policy)
        return real(policy, *args, **kwargs)

    monkeypatch.setattr(refine_module, "falsify", spy)
    demos, policy = refine_start
    first = real(policy, scene, **FALSIFY)
    assert first.counts()["nonpositive"] > 0 and first.counts()["left_limits"] == 0
    # Only kinds the falsifier did not find seed demonstrations: nothing to fix, no search.
    res = refine(policy, scene, demos, kinds=("left_limits",), first=first, falsify_with=FALSIFY)
    assert res.status == "clean" and res.rounds == [] and res.policy is policy
    assert res.final is first and searched == []
    # The falsifier's rollouts use the caller's modulation.
    res = refine(policy, scene, demos, rounds=1, max_starts=1, epochs=5, falsify_with=FALSIFY,
                 modulation={"influence": 0.05}, kinds=("nonpositive",))  # fmt: skip
    assert len(searched) == 2 and all(isinstance(p, ModulatedPolicy) for p in searched)
    assert all(p.settings.influence == 0.05 for p in searched)
    assert res.rounds[0]["planned"] == 1 and res.status in ("clean", "budget")


def _found(n: int) -> Falsification:
    """A falsification with ``n`` stuck runs (at the origin)."""
    pts = np.zeros((n, 2))
    return Falsification(
        points=pts, kinds=np.full(n, "stuck"), values=np.ones(n), margins=np.ones(n),
        sources=np.full(n, "rollout"), final=pts, n_grid=1, n_rollouts=n, elapsed=0.0,
    )  # fmt: skip


def test_keep_best_returns_the_round_with_the_fewest_counterexamples(
    scene, refine_start, monkeypatch
):
    import lyapunov_policy.guarantees.refine as refine_module

    demos, policy = refine_start
    script = iter([_found(1), _found(2)])  # after round 1, after round 2
    trained: list[object] = []

    markers = {1: demos.subset([0]), 2: demos.subset([1])}  # the dataset of each round

    def plan(loop, found, number, current):
        loop.demos = markers[number]
        return {"round": number, "counterexamples": found.counts(), "total": len(found),
                "starts": 1, "planned": 1, "failed": 0}  # fmt: skip

    def retrain(loop, current):
        trained.append(object())
        return trained[-1], "converged"

    monkeypatch.setattr(refine_module, "falsify", lambda *a, **k: next(script))
    monkeypatch.setattr(refine_module, "_plan_round", plan)
    monkeypatch.setattr(refine_module, "_retrain", retrain)
    first = _found(3)
    for keep_best, kept, returned in ((True, 1, 0), (False, 2, 1)):
        script = iter([_found(1), _found(2)])
        trained.clear()
        res = refine(policy, scene, demos, rounds=2, kinds=("stuck",), first=first,
                     keep_best=keep_best)  # fmt: skip
        assert res.kept_round == kept and res.policy is trained[returned]
        assert len(res.final) == kept and res.demonstrations_added == kept
        assert res.demos is markers[kept]
        assert len(res.rounds) == 2 and res.status == "budget"
        assert res.summary()["kept_round"] == kept


def test_backed_off_ends_are_free_starts_against_the_flow(scene):
    from tests.guarantees.test_falsify import small_policy

    policy = small_policy(scene)  # V ≈ ‖u‖: the flow heads for the goal, into the block here
    # Left of the block (its face at x = 0.4, robot half-size 0.03): closer than d_safe.
    ends = np.array([[0.355, 0.75], [0.36, 0.7], [3.0, 3.0]])  # the last: far outside
    assert not scene.is_free(ends).any()
    got = backed_off_ends(scene, policy, ends)
    assert len(got) == 2 and np.all(scene.is_free(got))
    away = -policy(ends[: len(got)])
    away /= np.linalg.norm(away, axis=1, keepdims=True)
    moved = got - ends[: len(got)]
    dist = np.linalg.norm(moved, axis=1)
    assert np.all(dist <= 10 * scene.safety_distance + 1e-12)
    np.testing.assert_allclose(moved / dist[:, None], away, atol=1e-9)
    assert backed_off_ends(scene, policy, np.zeros((0, 2))).shape == (0, 2)
