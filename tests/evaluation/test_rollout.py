"""Batched rollouts: bookkeeping against planted policies, batched == one-by-one, file round
trip and the field plot (the CLI's rollout and plot-field are tested in tests/test_cli.py)."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import pytest

from lyapunov_policy.avoidance.modulation import PAPER, avoid
from lyapunov_policy.errors import DatasetError
from lyapunov_policy.evaluation.dense import dense_check, dense_free_starts, dense_grid_step
from lyapunov_policy.evaluation.rollout import Rollouts, load_rollouts, rollout
from lyapunov_policy.policy import AttractorPolicy, Policy, SpeedProfile
from lyapunov_policy.scene.scene import Scene, load_scene, parse_scene
from tests.scenes import block_scene

EMPTY = """
name = "empty"
dimension = 2
goal = [1.0, 0.5]
lower = [0.0, 0.0]
upper = [1.2, 1.0]
velocity_limit = [0.5, 0.5]
safety_distance = 0.0
[robot]
vertices = [[-0.01, -0.01], [0.01, -0.01], [0.01, 0.01], [-0.01, 0.01]]
"""


class ConstantSpeed(Policy):
    """Straight at the goal with a constant speed (no taper), V = distance; not registered."""

    kind: ClassVar[str] = ""

    def __init__(self, goal: Any, speed: float, nan_beyond: float | None = None) -> None:
        self.goal = np.asarray(goal, dtype=np.float64)
        self.speed = speed
        self.nan_beyond = nan_beyond

    def batch_velocity(self, x: np.ndarray) -> np.ndarray:
        e = self.goal - x
        v = self.speed * e / np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-300)
        if self.nan_beyond is not None:
            v[x[:, 1] > self.nan_beyond] = np.nan
        return v

    def batch_value(self, x: np.ndarray) -> np.ndarray:
        return np.linalg.norm(x - self.goal, axis=1)


def attractor(scene: Scene) -> AttractorPolicy:
    return AttractorPolicy(scene.goal, SpeedProfile.for_scene(scene.velocity_limit, scene.scale))


def test_reached_step_and_frozen_runs_match_a_planted_policy() -> None:
    scene = parse_scene(EMPTY)
    policy = ConstantSpeed(scene.goal, 0.5)
    # distances to the goal 0.6, 0.3, 0.004 (already there) m; step 0.005 m
    starts = np.array([[0.4, 0.5], [1.0, 0.2], [1.0, 0.504]])
    r = rollout(policy, scene, starts, dt=0.01, steps=200, tolerance=0.012)
    expected = [int(np.ceil((0.6 - 0.012) / 0.005)), int(np.ceil((0.3 - 0.012) / 0.005)), 0]
    assert r.reached_step.tolist() == expected
    assert r.reached.all() and not r.stuck.any()
    assert np.allclose(r.reached_time, np.array(expected) * 0.01)
    assert r.positions is not None and r.velocities is not None and r.values is not None
    assert r.positions.shape == (3, 201, 2) and r.velocities.shape == (3, 200, 2)
    assert r.values.shape == (3, 201)
    for i, k in enumerate(expected):
        assert np.all(r.positions[i, k:] == r.positions[i, k])  # stopped after reaching
        assert np.all(r.velocities[i, k:] == 0.0)
        assert np.allclose(np.linalg.norm(r.velocities[i, :k], axis=1), 0.5)
        assert np.linalg.norm(r.positions[i, k] - scene.goal) <= 0.012
        if k:
            assert np.linalg.norm(r.positions[i, k - 1] - scene.goal) > 0.012
    assert np.allclose(r.values, policy.batch_value(r.positions.reshape(-1, 2)).reshape(3, -1))
    assert np.allclose(r.positions[:, 1:], r.positions[:, :-1] + 0.01 * r.velocities)
    # V = distance falls by exactly dt·speed per step; no step at all for the third run
    assert np.allclose(r.max_value_increase[:2], -0.005) and r.max_value_increase[2] == -np.inf
    assert np.array_equal(r.final_positions, r.positions[:, -1])
    assert not r.position_violation.any() and not r.velocity_violation.any()
    assert r.min_distance.shape == (3, 0) and not r.collided().any()


def test_stuck_limits_and_divergence_are_flagged() -> None:
    scene = parse_scene(EMPTY)
    # too few steps: stuck, never reached
    r = rollout(ConstantSpeed(scene.goal, 0.5), scene, [[0.1, 0.5]], dt=0.01, steps=10)
    assert r.stuck.all() and r.reached_step.tolist() == [-1]
    assert np.isnan(r.reached_time[0]) and r.final_speed[0] == pytest.approx(0.5)
    # faster than the scene's 0.5 m/s: velocity-limit violation
    r = rollout(ConstantSpeed(scene.goal, 0.8), scene, [[0.1, 0.5]], dt=0.01, steps=300)
    assert r.velocity_violation.all() and r.reached.all()
    # the goal outside the limits (x > 1.2) : the run leaves the box, a position violation
    outside = ConstantSpeed([1.5, 0.5], 0.5)
    r = rollout(outside, scene, [[1.0, 0.5], [1.0, 0.2]], dt=0.01, steps=50)
    assert r.position_violation.all() and not r.velocity_violation.any()
    assert not rollout(outside, scene, [[0.1, 0.5]], dt=0.01, steps=50).position_violation.any()
    # a NaN velocity stops the run and flags it
    nan = ConstantSpeed(scene.goal, 0.5, nan_beyond=0.6)
    r = rollout(nan, scene, [[1.0, 0.3], [1.0, 0.7]], dt=0.01, steps=100)
    assert r.diverged.tolist() == [False, True]
    assert r.reached.tolist() == [True, False]
    assert np.all(np.isfinite(r.positions))
    assert r.summary()["diverged"] == 1


def test_min_distance_is_the_minimum_over_the_recorded_positions() -> None:
    scene = load_scene("cross")
    starts = scene.valid_starts(0.08)
    plain = rollout(attractor(scene), scene, starts, steps=400)
    assert plain.positions is not None
    sd = scene.distances(plain.positions.reshape(-1, 2))[0].reshape(len(starts), -1, 2)
    assert np.allclose(plain.min_distance, sd.min(axis=1), atol=1e-12)
    assert plain.collided().sum() > 10  # the plain attractor drives into the cross
    modulated = rollout(avoid(attractor(scene), scene, basis="reference"), scene, starts)
    assert modulated.positions is not None
    sd = scene.distances(modulated.positions.reshape(-1, 2))[0].reshape(len(starts), -1, 2)
    assert np.allclose(modulated.min_distance, sd.min(axis=1), atol=1e-12)
    assert not modulated.collided().any()
    # V = ‖x − x_g‖² falls along the straight plain runs but rises on the detours round the
    # cross: modulation keeps V as a function, not its decrease
    assert np.all(plain.max_value_increase <= 1e-15)
    assert np.any(modulated.max_value_increase > 1e-3)
    s = modulated.summary()
    assert s["runs"] == len(starts) and s["reached"] + s["stuck"] == len(starts)


def test_batched_equals_one_by_one_and_record_false_agrees() -> None:
    scene = load_scene("hallway")
    policy = avoid(attractor(scene), scene)
    starts = scene.valid_starts()[::4]
    batched = rollout(policy, scene, starts, steps=600)
    lean = rollout(policy, scene, starts, steps=600, record=False)
    assert lean.positions is None and lean.velocities is None and lean.values is None
    blind = rollout(policy, scene, starts, steps=600, track_value=False)
    assert blind.values is None and np.isnan(blind.max_value_increase).all()
    assert np.array_equal(blind.positions, batched.positions)
    for name in ("final_positions", "reached_step", "min_distance", "max_value_increase"):
        assert np.array_equal(getattr(batched, name), getattr(lean, name)), name
    assert batched.positions is not None
    for i in range(0, len(starts), 3):
        one = rollout(policy, scene, starts[i : i + 1], steps=600)
        assert one.positions is not None
        assert np.allclose(one.positions[0], batched.positions[i], atol=1e-13)
        assert one.reached_step[0] == batched.reached_step[i]
        assert np.allclose(one.min_distance[0], batched.min_distance[i], atol=1e-13)


def test_dense_free_starts_are_a_regular_free_grid_of_at_least_n_min() -> None:
    scene = load_scene("hallway")
    default = len(scene.dense_starts())  # 558 at the scene's dense step
    step = dense_grid_step(scene, 2000)
    starts = dense_free_starts(scene, 2000)
    assert default < 2000 <= len(starts) < 2000 * 1.2  # not much more than asked
    assert step < scene.demonstrations.grid_step / 3
    assert np.array_equal(starts, scene.valid_starts(step))
    assert np.all(scene.is_free(starts))
    assert np.all(np.linalg.norm(starts - scene.goal, axis=1) > scene.evaluation.tolerance)
    k = (starts - scene.lower) / step  # on the grid lower + k·step
    assert np.allclose(k, np.round(k), atol=1e-6)
    assert np.array_equal(dense_free_starts(scene, 2000), starts)  # deterministic
    assert len(dense_free_starts(scene, 100)) == default  # already dense enough
    with pytest.raises(ValueError, match="n_min"):
        dense_grid_step(scene, 0)


def test_dense_check_counts_and_the_stuck_free_default() -> None:
    """The straight-line attractor round one block with the goal straight behind it: the
    paper's modulation leaves the runs that meet the block's face head-on stuck there; the
    default (stuck-free) modulation brings every run to the goal without a collision."""
    text = block_scene().replace("goal = [0.9, 0.5]", "goal = [0.5, 0.45]")
    scene = parse_scene(text, where="test:block-behind")
    inner = attractor(scene)
    paper = dense_check(inner, scene, n_min=600, modulation=PAPER)
    assert paper.runs >= 600 and paper.stuck > 0 and not paper.passed
    assert paper.reached + paper.stuck == paper.runs
    free = dense_check(inner, scene, n_min=600)
    assert free.runs == paper.runs and free.step == paper.step
    assert free.passed and free.reached == free.runs
    assert free.collided == free.stuck == free.left_limits == free.diverged == 0
    assert free.closest >= 0 and free.wall_time > 0 and free.median_time > 0
    d = free.as_dict()
    assert d["runs"] == free.runs and d["passed"] is True
    assert d["modulation"]["escape"] is True and d["modulation"]["basis"] == "reference"
    with pytest.raises(ValueError, match="already modulated"):
        dense_check(avoid(inner, scene), scene, n_min=10, modulation={"margin": 0.01})


def test_save_load_round_trip(tmp_path) -> None:
    scene = load_scene("cross")
    starts = scene.valid_starts(0.1)
    for record in (True, False):
        r = rollout(avoid(attractor(scene), scene), scene, starts, steps=200, record=record)
        path = r.save(tmp_path / f"runs_{record}")  # no suffix: still one .npz file, atomically
        assert path.exists() and not list(tmp_path.glob(".*"))
        back = load_rollouts(path)
        for name in ("starts", "reached_step", "min_distance", "position_violation", "goal"):
            assert np.array_equal(getattr(back, name), getattr(r, name))
        assert (back.positions is None) == (not record)
        if record:
            assert np.array_equal(back.positions, r.positions)
            assert np.array_equal(back.values, r.values)
        assert back.dt == r.dt and back.steps == 200 and back.tolerance == r.tolerance
        assert back.obstacle_names == ("horizontal_bar", "vertical_bar")
        assert back.info["policy"] == "modulated"
        assert back.summary() == r.summary()
    bad = tmp_path / "bad.npz"
    np.savez(bad, x=np.zeros(3))
    with pytest.raises(DatasetError, match=r"not a readable rollouts file|format"):
        Rollouts.load(bad)
    with pytest.raises(DatasetError, match="no such"):
        load_rollouts(tmp_path / "missing.npz")


def test_bad_arguments_raise() -> None:
    scene = parse_scene(EMPTY)
    p = ConstantSpeed(scene.goal, 0.5)
    with pytest.raises(ValueError, match="dt"):
        rollout(p, scene, [[0.1, 0.1]], dt=0.0)
    with pytest.raises(ValueError, match="steps"):
        rollout(p, scene, [[0.1, 0.1]], steps=0)
    with pytest.raises(ValueError, match="shape"):
        rollout(p, scene, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="NaN"):
        rollout(p, scene, [[np.nan, 0.1]])


def test_plot_field_masks_obstacles_and_draws_streamlines() -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.collections import LineCollection

    from lyapunov_policy.plotting.field import plot_field
    from lyapunov_policy.plotting.scene import new_figure

    scene = load_scene("cross")
    _, ax = new_figure(scene)
    plot_field(attractor(scene), scene, ax=ax, avoid=True, resolution=60, basis="reference")
    lines = [c for c in ax.collections if isinstance(c, LineCollection)]
    segments = np.concatenate([np.asarray(s) for c in lines for s in c.get_segments()])
    assert len(segments) > 500
    inside = scene.min_distance(segments.reshape(-1, 2)) < -0.02
    assert inside.mean() < 0.01  # streamlines stay out of the masked obstacle cells
    assert "modulated" in ax.get_title()
    with pytest.raises(ValueError, match="avoid=True"):
        plot_field(attractor(scene), scene, ax=ax, basis="reference")
