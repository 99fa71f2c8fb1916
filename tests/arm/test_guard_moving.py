"""The link guard among moving obstacles: static scenes bit for bit as before, no link closes
in on a moving box faster than the damper allows (measured by coal at the poses after the
step), bad states refused."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy import load_scene
from lyapunov_policy.arm.guard import LinkGuard
from lyapunov_policy.arm.ik import solve_ik
from lyapunov_policy.arm.meca500 import meca500
from lyapunov_policy.errors import SimulationError
from lyapunov_policy.scene.distance import signed_distance
from lyapunov_policy.scene.parse import tomllib
from lyapunov_policy.scene.scene import Scene

DT = 0.01
SPEED = 0.1  # m/s, half the shelf's speed limit


@pytest.fixture(scope="module")
def robot():
    return meca500()


@pytest.fixture(scope="module")
def near_shelf(robot):
    """(q (B, n), dq (B, n)): configurations with the payload near the shelf and random
    joint steps, some of which the static guard corrects."""
    rng = np.random.default_rng(7)
    x = np.array([0.3, 0.0, 0.13]) + rng.uniform(-0.02, 0.02, (12, 3))
    q = solve_ik(robot, x).q
    return q, rng.normal(scale=0.05, size=q.shape)


@pytest.fixture(scope="module")
def in_the_open(robot):
    """q (n,): the payload above the shelf's front edge, every link clear of the shelf."""
    return solve_ik(robot, np.array([[0.2, 0.0, 0.24]])).q[0]


def box_scene(robot, q: np.ndarray, link: int, gap: float) -> tuple[Scene, np.ndarray]:
    """The shelf with a 2 cm box beside link ``link`` (1..n; n + 1: the payload) at q (n,), on
    the +y side of it and of every hull in its way, ``gap`` (m) from the nearest, moving at
    SPEED towards them (−y) for 0.5 s (then holding); returns (scene, its approach direction)."""
    every = robot.link_vertices(q[None], robot.forward_kinematics(q[None]))
    centre = every[link][0].mean(axis=0)
    xz = [0, 2]

    def overlaps(v: np.ndarray) -> bool:  # its x-z extent meets the box's (and the gap)
        return bool(np.all(v[:, xz].min(0) < centre[xz] + 0.01 + gap)) and bool(
            np.all(v[:, xz].max(0) > centre[xz] - 0.01 - gap)
        )

    centre[1] = max(float(v[0][:, 1].max()) for v in every[1:] if overlaps(v[0])) + gap + 0.01
    data = tomllib.loads(load_scene("shelf").source)
    data["obstacles"].append(
        {
            "name": "box",
            "box": {"center": centre.tolist(), "size": [0.02, 0.02, 0.02]},
            "motion": {
                "path": [
                    {"time": 0.0, "offset": [0.0, 0.0, 0.0]},
                    {"time": 0.5, "offset": [0.0, -0.5 * SPEED, 0.0]},
                ]
            },
        }
    )
    return Scene.from_dict(data, where="<box beside a link>"), np.array([0.0, -1.0, 0.0])


def test_static_scene_is_bit_identical(robot, near_shelf) -> None:
    q, dq = near_shelf
    scene = load_scene("shelf")
    guard = LinkGuard(robot, scene)
    before, changed = guard(q, dq)
    assert changed.any()  # the case is not trivial: the guard acts
    guard.set_states(scene.obstacle_states(3.0), DT)  # a static scene: home, at rest
    again, changed2 = guard(q, dq)
    np.testing.assert_array_equal(again, before)
    np.testing.assert_array_equal(changed2, changed)
    guard.set_states(None)
    np.testing.assert_array_equal(guard(q, dq)[0], before)


def test_moving_scene_at_rest_at_home_is_the_static_guard(robot, near_shelf) -> None:
    """A moving obstacle that is home and still at t is the static guard of its home pose."""
    q, dq = near_shelf
    scene, _ = box_scene(robot, q[0], 5, 0.01)
    guard = LinkGuard(robot, scene)
    static = guard(q, dq)[0]
    guard.set_states(scene.obstacle_states(2.0).__class__(**_at_home(scene)), DT)
    np.testing.assert_array_equal(guard(q, dq)[0], static)


def _at_home(scene: Scene) -> dict:
    st = scene.obstacle_states(0.0)
    return {
        "time": 0.0,
        "rotations": st.rotations,
        "translations": st.translations,
        "pivots": st.pivots,
        "linear": np.zeros_like(st.linear),
        "angular": np.zeros_like(st.angular),
        "moving": st.moving,
    }


def _gaps(robot, guard: LinkGuard, scene: Scene, q: np.ndarray, t: float) -> np.ndarray:
    """(n + 1,) coal distances of links 1..n and the payload at q (n,) to the box at time t."""
    box = scene.obstacles[-1]
    st = scene.obstacle_states(t)
    placed = box.hull.at(st.translations[-1], st.rotations[-1])
    tf = robot.forward_kinematics(q[None])[0]
    cl = guard.clearance
    out = []
    for k in range(robot.n_joints + 1):
        pose = tf[cl.frames[k]]
        out.append(signed_distance(cl.hulls[k].at(pose[:3, 3], pose[:3, :3]), placed).distance)
    return np.array(out)


#: What the linearised damper may miss in one step, m: it holds at each pair's witness point,
#: and a link that turns as it gives way brings another corner of a face parallel to the box
#: a little closer (second order in the step; 45 µm seen here for 1 mm steps of the box).
LINEARISATION = 1e-4


@pytest.mark.parametrize("link", [4, 5, 6, 7], ids=["link4", "link5", "link6", "payload"])
def test_a_link_gives_way_to_a_box_coming_at_it(robot, in_the_open, link) -> None:
    """The arm stands still (dq = 0) while a box comes at the links (or the payload, 7) at
    0.1 m/s: with the states the guard moves them away so that no link's (nor the payload's)
    gap closes by more than the share ξ of what is left above d_s in a step (coal after the
    step, box at its pose then); the static guard lets the box run into them."""
    q0 = in_the_open
    scene, _ = box_scene(robot, q0, link, 0.006)
    guard = LinkGuard(robot, scene)
    xi, ds = guard.gain, guard.distance
    q = q0[None].copy()
    gaps = [_gaps(robot, guard, scene, q[0], 0.0)]
    assert gaps[0].min() >= 0.006 - 1e-9
    for k in range(50):
        guard.set_states(scene.obstacle_states(k * DT), DT)
        dq, _ = guard(q, np.zeros_like(q))
        q = q + dq
        gaps.append(_gaps(robot, guard, scene, q[0], (k + 1) * DT))
        floor = gaps[-2] - xi * (gaps[-2] - ds)
        assert np.all(gaps[-1] >= floor - LINEARISATION), (k, gaps[-2], gaps[-1])
    assert np.min(gaps) > 0.5 * ds
    # Without the states the guard sees the box at home, at rest: the box runs into a link.
    blind = LinkGuard(robot, scene)
    q = q0[None].copy()
    for _ in range(50):
        q = q + blind(q, np.zeros_like(q))[0]
    assert _gaps(robot, guard, scene, q[0], 0.5).min() < 0.0


def test_bad_states(robot) -> None:
    scene = load_scene("shelf_moving")
    guard = LinkGuard(robot, scene)
    with pytest.raises(SimulationError, match="states for 8 obstacles"):
        guard.set_states(load_scene("shelf").obstacle_states(0.0), DT)
    with pytest.raises(SimulationError, match="dt must be finite"):
        guard.set_states(scene.obstacle_states(0.0), -0.01)
    st = scene.obstacle_states(0.0)
    bad = st.__class__(
        **{**_at_home(scene), "linear": np.where(st.moving[:, None], np.nan, st.linear)}
    )
    with pytest.raises(SimulationError, match="obstacle 'box'"):
        guard.set_states(bad, DT)
