"""Rollouts, the dense check and evaluate in a scene with moving obstacles: collisions judged
at every step against the obstacles' poses then."""

from __future__ import annotations

import numpy as np

from lyapunov_policy.avoidance.modulation import avoid
from lyapunov_policy.evaluation.dense import dense_check
from lyapunov_policy.evaluation.rollout import rollout
from lyapunov_policy.policy import AttractorPolicy, SpeedProfile
from lyapunov_policy.scene.scene import Scene, parse_scene
from tests.scenes import block_scene

# A box that crosses the straight line y = 0.5 at 0.25 m/s (half the speed limit) while runs
# from the left pass; at both ends it leaves the robot room against the floor and the block.
CROSSING = """
[[obstacles]]
name = "cart"
box = { center = [0.5, 0.3], size = [0.08, 0.08] }
[obstacles.motion]
after = "reverse"
path = [{ time = 0.0, offset = [0.0, -0.15] }, { time = 1.2, offset = [0.0, 0.15] }]
"""


def crossing(steps: int = 300) -> Scene:
    return parse_scene(block_scene(steps=steps) + CROSSING, where="crossing.toml")


def attractor(scene: Scene) -> AttractorPolicy:
    return AttractorPolicy(scene.goal, SpeedProfile.for_scene(scene.velocity_limit, scene.scale))


def starts() -> np.ndarray:
    return np.array([[0.1, y] for y in np.linspace(0.3, 0.6, 9)])


def test_plain_policy_collides_with_the_moving_box_at_the_time():
    sc = crossing()
    ro = rollout(attractor(sc), sc, starts(), record=True, track_value=False)
    hit = ro.collided()
    assert hit.any() and ro.info["moving"]
    # judged against the box's pose at each step: the box frozen at t = 0 is clear of every path
    at0 = sc.at(0.0).distances(ro.positions.reshape(-1, 2))[0]
    assert at0.min() > 0.0
    i = int(np.flatnonzero(hit)[0])
    last = int(ro.reached_step[i]) if ro.reached[i] else ro.steps
    sd_t = [sc.at(k * ro.dt).distances(ro.positions[i, k])[0][0, 1] for k in range(last + 1)]
    assert min(sd_t) == ro.min_distance[i, 1] < 0.0


def test_modulated_policy_avoids_the_moving_box_and_is_restored():
    sc = crossing()
    policy = avoid(attractor(sc), sc)
    policy.set_time(0.25)
    before = policy.obstacle_states
    ro = rollout(policy, sc, starts(), record=False, track_value=False)
    assert not ro.collided().any()
    assert ro.reached.all()
    assert policy.obstacle_states is before  # the rollout gave the policy its state back
    late = rollout(policy, sc, starts(), record=False, track_value=False, start_time=0.6)
    assert not late.collided().any()
    assert not np.array_equal(late.final_positions, ro.final_positions) or late.reached.all()


def test_dense_check_runs_in_time_from_starts_free_at_t0():
    sc = crossing(steps=250)
    out = dense_check(attractor(sc), sc, n_min=150)
    assert out.runs >= 150 and out.collided == 0 and out.left_limits == 0
    assert out.reached >= 0.99 * out.runs
    free0 = sc.at(0.0).valid_starts(out.step)
    assert len(free0) == out.runs
