"""The one robot clearance: the start grid's, the optimizer's and the link guard's distances are
the same numbers as coal's pair by pair, batched or one configuration at a time."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy import load_scene
from lyapunov_policy.arm.clearance import RobotClearance, robot_clearance
from lyapunov_policy.arm.guard import LinkGuard
from lyapunov_policy.arm.ik import solve_ik
from lyapunov_policy.arm.meca500 import meca500
from lyapunov_policy.scene.geometry import signed_distance


@pytest.fixture(scope="module")
def setup():
    scene, robot = load_scene("shelf"), meca500()
    rng = np.random.default_rng(5)
    # Payload targets around the top board's front edge: links and payload touch, or nearly.
    res = solve_ik(robot, rng.uniform([0.2, -0.14, 0.1], [0.34, 0.14, 0.22], size=(12, 3)))
    q = np.vstack([res.q, rng.uniform(robot.lower, robot.upper, size=(4, 6))])
    return scene, robot, q


def _pair_by_pair(robot, scene, q, own=("robot_base",)):
    """The reference: coal for every (configuration, moving hull, obstacle), one at a time."""
    tf = robot.forward_kinematics(q)
    hulls = [*robot.links[1:], robot.payload_hull]
    frames = [*range(1, robot.n_joints + 1), robot.n_joints]
    out = np.full((len(q), len(hulls), len(scene.obstacles)), np.inf)
    for b in range(len(q)):
        for k, (h, i) in enumerate(zip(hulls, frames, strict=True)):
            placed = h.at(tf[b, i, :3, 3], tf[b, i, :3, :3])
            for j, obs in enumerate(scene.obstacles):
                if robot.hull_names[k + 1] == "payload" or obs.name not in own:
                    out[b, k, j] = signed_distance(placed, obs.hull).distance
    return out


def test_batched_clearance_equals_the_pair_by_pair_loop(setup) -> None:
    scene, robot, q = setup
    d = robot_clearance(robot, scene, q)
    ref = _pair_by_pair(robot, scene, q)
    np.testing.assert_array_equal(d, ref)
    assert (d < 0).any() and np.isinf(d).any()  # penetrations, and the ignored base pairs
    hc = RobotClearance(robot, scene)
    for b in range(len(q)):  # batch of B == B batches of one
        np.testing.assert_array_equal(hc.exact(q[b]), d[b : b + 1])
    # Screened: coal's number wherever the lower bound is below the threshold, a sound bound
    # at or above the threshold elsewhere.
    threshold = scene.safety_distance + 0.03
    screened, lb = hc.below(q, threshold)
    exact = lb < threshold
    np.testing.assert_array_equal(screened[exact], d[exact])
    assert np.all(screened[~exact] >= threshold) and np.all(screened <= d + 1e-9)


def test_link_guard_sees_the_same_distances(setup) -> None:
    scene, robot, q = setup
    d = robot_clearance(robot, scene, q)
    guard = LinkGuard(robot, scene)
    tf = robot.forward_kinematics(q)
    near = guard._near(q, tf)  # (B, links, guarded obstacles)
    b, k, j = np.nonzero(near)
    assert len(b) > 10
    found = guard.clearance.contacts(tf, (b, k, guard.keep[j]))
    np.testing.assert_array_equal([c.distance for c in found], d[b, k, guard.keep[j]])
