"""Trajectory optimization: verified solutions, clearance over whole segments, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy import load_scene, parse_scene
from lyapunov_policy.demos.trajopt import (
    IPOPT_SUCCESS,
    NO_PATH,
    StartError,
    TrajOptError,
    TrajOptSettings,
    get_planner,
    plan_demonstration,
    resample,
    trajopt_settings,
    verify_trajectory,
)
from lyapunov_policy.errors import SettingsError
from lyapunov_policy.scene.geometry import signed_distance
from tests.scenes import DIVIDED

BOX3D = """
name = "box3d"
dimension = 3
goal = [0.9, 0.5, 0.5]
lower = [0.0, 0.0, 0.0]
upper = [1.0, 1.0, 1.0]
velocity_limit = 0.5
safety_distance = 0.02

[robot]
box = { center = [0.0, 0.0, 0.0], size = [0.06, 0.06, 0.06] }

[[obstacles]]
name = "block"
box = { center = [0.5, 0.5, 0.5], size = [0.2, 0.6, 0.6] }

[demonstrations]
grid_step = 0.25
via_points = 20
"""


@pytest.fixture(scope="module")
def hallway():
    return load_scene("hallway")


def dense_clearance(scene, positions, per_segment=200):
    """Exact NumPy signed distance (not coal, not the optimizer) on dense segment samples."""
    t = np.linspace(0.0, 1.0, per_segment + 1)[:, None, None]
    pts = positions[:-1][None] + t * (positions[1:] - positions[:-1])[None]  # (S, N, d)
    return scene.min_distance(pts.reshape(-1, scene.dimension))


@pytest.mark.parametrize("start", [[0.9, 1.0], [0.3, 0.8], [0.5, 0.5], [0.1, 0.1]])
def test_hallway_solutions_are_verified_and_clear_along_every_segment(hallway, start):
    r = plan_demonstration(hallway, start)
    assert r.success, r.reason
    assert r.status in IPOPT_SUCCESS and r.verification.ok and r.iterations > 0
    n = hallway.demonstrations.via_points
    assert r.positions.shape == r.velocities.shape == (n + 1, 2)
    np.testing.assert_allclose(r.positions[0], start, atol=0)
    np.testing.assert_allclose(r.positions[-1], hallway.goal, atol=0)
    np.testing.assert_array_equal(r.velocities[-1], 0.0)
    np.testing.assert_allclose(r.velocities[:-1], np.diff(r.positions, axis=0) / r.dt, rtol=1e-12)
    assert np.all(np.abs(r.velocities) <= hallway.velocity_limit * (1 + 1e-6))
    assert np.all(hallway.within_limits(r.positions, tol=1e-7))
    # Whole-path clearance, by a third code path, on 200 sub-samples per segment.
    assert dense_clearance(hallway, r.positions).min() >= hallway.safety_distance - 1e-6
    # coal at every via point agrees.
    coal = [signed_distance(hallway.robot.at(x), o).distance for x in r.positions for o in
            hallway.obstacle_hulls]  # fmt: skip
    assert min(coal) >= hallway.safety_distance - 1e-6


def test_top_corridor_moves_away_from_the_goal_round_the_wall(hallway):
    r = plan_demonstration(hallway, [0.9, 1.0])
    assert r.success
    # The free gap of the top corridor is at the far left, the goal at the bottom right.
    assert r.positions[:, 0].min() < 0.25
    dist = np.linalg.norm(r.positions - hallway.goal, axis=1)
    assert dist.max() > dist[0] + 0.05  # it first moves away from the goal


def test_via_point_constraints_cut_corners_and_segment_constraints_do_not(hallway):
    # Measured: with constraints only at via points, the path from the top corridor dips far
    # below d_safe between via points at the corners, although IPOPT reports success.
    start = [0.9, 1.0]
    vp = plan_demonstration(hallway, start, formulation="via_points")
    assert vp.solver_success and vp.status in IPOPT_SUCCESS
    via = hallway.min_distance(vp.positions)
    assert via.min() >= hallway.safety_distance - 1e-5  # holds at the via points ...
    between = dense_clearance(hallway, vp.positions)
    assert between.min() < hallway.safety_distance - 5e-3  # ... but not between them
    assert not vp.verification.ok and not vp.success
    assert "clearance" in vp.verification.message
    seg = plan_demonstration(hallway, start, formulation="segment")
    assert seg.success
    assert dense_clearance(hallway, seg.positions).min() >= hallway.safety_distance - 1e-6


def test_squared_steps_give_evenly_spaced_points_on_a_straight_free_path(hallway):
    start = np.array([0.1, 0.1])  # the bottom corridor sees the goal directly
    r = plan_demonstration(hallway, start)
    steps = np.linalg.norm(np.diff(r.positions, axis=0), axis=1)
    np.testing.assert_allclose(steps, np.linalg.norm(hallway.goal - start) / len(steps), rtol=1e-5)
    np.testing.assert_allclose(r.info["path_length"], np.linalg.norm(hallway.goal - start))


def test_default_dt_is_shared_and_meets_the_velocity_limits(hallway):
    planner = get_planner(hallway, trajopt_settings())
    dt = planner.default_dt()
    r = plan_demonstration(hallway, [0.9, 1.0])
    assert r.dt == pytest.approx(dt)
    longest = max(planner.graph.path_length(x) for x in hallway.valid_starts())
    assert dt * planner.N * np.min(hallway.velocity_limit) >= longest  # margin >= 1
    assert plan_demonstration(hallway, [0.1, 0.1], dt=0.2).dt == 0.2


def test_too_short_duration_returns_ipopt_infeasibility_not_an_exception(hallway):
    r = plan_demonstration(hallway, [0.9, 1.0], duration=1.0)  # needs >= 2.2 m at 0.5 m/s
    assert not r.success and not r.solver_success
    assert r.status not in IPOPT_SUCCESS
    assert r.status == "Infeasible_Problem_Detected"
    assert r.reason.startswith("solver:")


def test_unreachable_start_is_a_failed_result():
    scene = parse_scene(DIVIDED)
    r = plan_demonstration(scene, [0.1, 0.5])
    assert not r.success and r.status == NO_PATH and r.iterations == 0
    ok = plan_demonstration(scene, [0.7, 0.1])
    assert ok.success and dense_clearance(scene, ok.positions).min() >= 0.02 - 1e-6


@pytest.mark.parametrize(
    ("start", "match"),
    [
        ([0.375, 0.35], r"start \[0.375, 0.35\].*closer than safety_distance"),
        ([0.5, 0.46], r"start \[0.5, 0.46\].*closer than safety_distance"),  # within d_safe
        ([1.2, 0.1], r"start \[1.2, 0.1\] is outside the limits"),
        ([0.1, 0.1, 0.1], r"must be 2 finite numbers"),
        ([np.nan, 0.1], r"must be 2 finite numbers"),
    ],
)
def test_bad_starts_raise_naming_the_start(hallway, start, match):
    with pytest.raises(StartError, match=match):
        plan_demonstration(hallway, start)


def test_bad_settings_raise(hallway):
    with pytest.raises(SettingsError, match="formulation"):
        trajopt_settings(formulation="corners")
    with pytest.raises(SettingsError, match="via_points"):
        trajopt_settings(via_points=1)
    with pytest.raises(SettingsError, match="mu_oracle"):
        trajopt_settings(mu_oracle="fast")
    with pytest.raises(SettingsError, match="graph_step"):
        TrajOptSettings(graph_step=-0.1)  # checked on direct construction too
    with pytest.raises(SettingsError, match="unknown setting"):
        trajopt_settings(max_iterations=3)
    with pytest.raises(TrajOptError, match="dt"):
        plan_demonstration(hallway, [0.1, 0.1], dt=-1.0)


def test_verifier_catches_each_kind_of_violation(hallway):
    good = plan_demonstration(hallway, [0.1, 0.1])
    x, v, dt = good.positions, good.velocities, good.dt
    assert verify_trajectory(hallway, x, v, dt).ok
    through = resample(np.array([[0.5, 0.5], hallway.goal]), 51)  # crosses the lower wall
    bad = verify_trajectory(hallway, through)
    assert not bad.ok and bad.min_distance < 0 and "clearance" in bad.message
    short = x.copy()
    short[-1] += 0.01
    assert "from the goal" in verify_trajectory(hallway, short).message
    outside = x.copy()
    outside[10, 1] = -0.01
    assert "outside the limits" in verify_trajectory(hallway, outside).message
    assert "exceeds the limit" in verify_trajectory(hallway, x, 10 * v, dt).message
    assert "differ" in verify_trajectory(hallway, x, v, 2 * dt).message


def test_verifier_samples_between_via_points(hallway):
    # Two via points on either side of a thin wall corner: both far enough, the segment not.
    corner = np.array([[0.70, 0.48], [0.85, 0.38]])  # cuts the lower wall's right end
    assert hallway.min_distance(corner).min() >= hallway.safety_distance
    ver = verify_trajectory(hallway, np.vstack([corner, hallway.goal]))
    assert not ver.ok and ver.min_distance < hallway.safety_distance
    assert ver.queries > 3 * len(hallway.obstacles)  # sub-samples were queried


def test_every_builtin_valid_start_is_connected_to_the_goal():
    for name in ("hallway", "cross"):
        scene = load_scene(name)
        graph = get_planner(scene).graph
        lengths = np.array([graph.path_length(x) for x in scene.valid_starts()])
        assert np.all(np.isfinite(lengths)), f"{name}: {np.sum(~np.isfinite(lengths))} cut off"
        straight = np.linalg.norm(scene.valid_starts() - scene.goal, axis=1)
        assert np.all(lengths >= straight - 1e-9)


def test_initial_guess_is_collision_free(hallway):
    planner = get_planner(hallway)
    for start in ([0.9, 1.0], [0.0, 0.6], [1.0, 0.5]):
        guess = planner.initial_guess(np.array(start))
        assert guess.shape == (planner.N + 1, 2)
        assert dense_clearance(hallway, guess, 50).min() >= hallway.safety_distance - 0.01
        poly = planner.graph.path(np.array(start))
        assert dense_clearance(hallway, poly, 400).min() >= hallway.safety_distance - 1e-9


def test_three_dimensional_scene():
    scene = parse_scene(BOX3D)
    r = plan_demonstration(scene, [0.1, 0.5, 0.5], graph_step=0.05)
    assert r.success, r.reason
    assert r.positions.shape == (21, 3)
    assert dense_clearance(scene, r.positions, 50).min() >= scene.safety_distance - 1e-6
