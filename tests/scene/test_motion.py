"""Moving obstacles in scene files: the ``motion`` table, poses and velocities in time, the
scene at a time, and every bad input named."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lyapunov_policy.errors import SceneError
from lyapunov_policy.scene.motion import ConstantTwist, PathMotion
from lyapunov_policy.scene.scene import Scene, load_scene, parse_scene
from tests.scenes import block_scene

BOX = '\n[[obstacles]]\nname = "box"\nbox = { center = [0.3, 0.3], size = [0.1, 0.1] }\n'


def moving(motion: str, text: str | None = None) -> Scene:
    return parse_scene((text or block_scene()) + BOX + motion, where="moving.toml")


PATH = """[obstacles.motion]
after = "{after}"
path = [
    {{ time = 0.5, offset = [0.0, 0.0] }},
    {{ time = 1.5, offset = [0.2, 0.0], angle = 1.0 }},
    {{ time = 2.5, offset = [0.2, 0.1], angle = 1.0 }},
]
"""


def test_twist_moves_the_pivot_and_turns_about_it():
    sc = moving("motion = { velocity = [0.1, -0.05], angular_velocity = 0.5 }\n")
    assert sc.moving and isinstance(sc.obstacles[1].motion, ConstantTwist)
    st = sc.obstacle_states(2.0)
    np.testing.assert_allclose(st.pivots[1], [0.3 + 0.2, 0.3 - 0.1])
    np.testing.assert_allclose(st.linear[1], [0.1, -0.05])
    np.testing.assert_allclose(st.angular[1], [0.5])
    c, s = math.cos(1.0), math.sin(1.0)
    np.testing.assert_allclose(st.rotations[1], [[c, -s], [s, c]])
    # the pivot is a fixed point of the displacement R p + t once it has moved
    np.testing.assert_allclose(st.rotations[1] @ [0.3, 0.3] + st.translations[1], st.pivots[1])
    # the static obstacle stays at home, at rest
    np.testing.assert_array_equal(st.rotations[0], np.eye(2))
    np.testing.assert_array_equal(st.translations[0], [0.0, 0.0])
    assert not st.moving[0] and st.moving[1]


def test_material_point_velocity_matches_finite_differences():
    sc = moving("motion = { velocity = [0.1, -0.05], angular_velocity = 0.7 }\n")
    p_home = np.array([0.33, 0.27])
    t, h = 1.3, 1e-6

    def world(tt: float) -> np.ndarray:
        st = sc.obstacle_states(tt)
        return st.rotations[1] @ p_home + st.translations[1]

    numeric = (world(t + h) - world(t - h)) / (2 * h)
    st = sc.obstacle_states(t)
    points = np.broadcast_to(world(t), (1, 2, 2)).copy()
    np.testing.assert_allclose(st.point_velocity(points)[0, 1], numeric, atol=1e-8)


@pytest.mark.parametrize("after", ["hold", "reverse"])
def test_path_interpolates_and_continues(after):
    sc = moving(PATH.format(after=after))
    m = sc.obstacles[1].motion
    assert isinstance(m, PathMotion)
    st = sc.obstacle_states(0.0)  # before the first time: the first pose, at rest
    np.testing.assert_allclose(st.pivots[1], [0.3, 0.3])
    assert st.still
    st = sc.obstacle_states(1.0)  # halfway through the first segment
    np.testing.assert_allclose(st.pivots[1], [0.4, 0.3])
    np.testing.assert_allclose(st.linear[1], [0.2, 0.0])
    np.testing.assert_allclose(st.angular[1], [1.0])
    late = sc.obstacle_states(3.0)
    if after == "hold":
        np.testing.assert_allclose(late.pivots[1], [0.5, 0.4])
        assert late.still
    else:  # 0.5 s back along the last segment
        np.testing.assert_allclose(late.pivots[1], [0.5, 0.35])
        np.testing.assert_allclose(late.linear[1], [0.0, -0.1])


def test_loop_must_close_and_then_repeats():
    closed = PATH.replace("{{ time = 2.5, offset = [0.2, 0.1], angle = 1.0 }}", "{{ time = 2.5 }}")
    sc = moving(closed.format(after="loop"))
    np.testing.assert_allclose(sc.obstacle_states(1.0 + 2.0).pivots[1], [0.4, 0.3])
    with pytest.raises(SceneError, match=r"obstacles\[1\]\.motion\.after.*'box'.*first pose"):
        moving(PATH.format(after="loop"))


def test_the_scene_at_a_time_moves_the_hulls_only():
    sc = moving("motion = { velocity = [0.1, 0.0] }\n")
    later = sc.at(1.0)
    assert not later.moving and later.source == ""
    np.testing.assert_allclose(
        later.obstacles[1].hull.world_vertices,
        sc.obstacles[1].hull.world_vertices + np.array([0.1, 0.0]),
    )
    assert later.obstacles[0].hull is sc.obstacles[0].hull
    # the static queries of the moving scene see the home pose
    x = np.array([[0.3, 0.44]])
    assert sc.distances(x)[0][0, 1] < later.distances(x)[0][0, 1]
    static = load_scene("hallway")
    assert static.at(3.0) is static and not static.moving


def test_from_dict_round_trip_keeps_the_motion():
    sc = moving(PATH.format(after="reverse"))
    again = Scene.from_dict(
        {
            "dimension": 2,
            "goal": [0.9, 0.5],
            "lower": [0.0, 0.0],
            "upper": [1.0, 1.0],
            "velocity_limit": 0.5,
            "safety_distance": 0.02,
            "robot": {"box": {"center": [0.0, 0.0], "size": [0.06, 0.06]}},
            "obstacles": [
                {
                    "name": "box",
                    "box": {"center": [0.3, 0.3], "size": [0.1, 0.1]},
                    "motion": sc.obstacles[1].motion.describe(),
                }
            ],
        }
    )
    for t in (0.2, 1.1, 2.0, 4.4):
        np.testing.assert_allclose(
            again.obstacle_states(t).translations[0], sc.obstacle_states(t).translations[1]
        )


def test_moving_hallway_is_built_in():
    sc = load_scene("hallway_moving")
    assert sc.moving and [o.name for o in sc.obstacles][-1] == "box"
    assert sc.obstacles[-1].motion.max_speed(0.0) == pytest.approx(0.25)


@pytest.mark.parametrize(
    ("motion", "pattern"),
    [
        ("motion = { velocity = [0.1] }\n", r"motion\.velocity.*2 numbers.*'box'"),
        ("motion = { velocity = [nan, 0.0] }\n", r"motion\.velocity.*finite.*'box'"),
        ("motion = { speed = 1.0 }\n", r"motion\.speed.*unknown key.*'box'"),
        ("motion = 3\n", r"obstacles\[1\]\.motion.*'box'.*expected a table"),
        ("motion = { velocity = [0.1, 0.0], path = [] }\n", r"'box'.*not both"),
        ('motion = { velocity = [0.1, 0.0], after = "loop" }\n', r"motion\.after.*'box'"),
        ("motion = { path = [{ time = 0.0 }] }\n", r"motion\.path.*'box'.*2 to"),
        (
            "motion = { path = [{ time = 1.0 }, { time = 1.0, offset = [0.1, 0.0] }] }\n",
            r"path\[1\]\.time.*'box'.*increase strictly.*1\.0 after 1\.0",
        ),
        ("motion = { path = [{ time = -1.0 }, { time = 1.0 }] }\n", r"path\[0\]\.time.*>= 0"),
        (
            "motion = { path = [{ offset = [0.0, 0.0] }, { time = 1.0 }] }\n",
            r"path\[0\]\.time.*missing",
        ),
        ("motion = { path = [{ time = 0.0, rpy = [0, 0, 1] }, { time = 1.0 }] }\n", r"rpy.*angle"),
        (
            'motion = { path = [{ time = 0.0 }, { time = 1.0 }], after = "bounce" }\n',
            r"after.*hold",
        ),
        (
            "motion = { path = [{ time = 0.0 }, { time = 1.0, offset = [0.0, 0.1, 0.0] }] }\n",
            r"path\[1\]\.offset.*2 numbers",
        ),
    ],
)
def test_bad_motions_name_the_obstacle_and_the_key(motion, pattern):
    with pytest.raises(SceneError, match=pattern):
        moving(motion)


def test_an_obstacle_moving_over_the_goal_is_refused():
    with pytest.raises(
        SceneError, match=r"obstacles\[1\]\.motion.*'box' moves over the goal.*t = "
    ):
        moving("motion = { velocity = [0.2, 0.066666] }\n")
    # the same motion stopped short of the goal is fine
    path = "motion = { path = [{ time = 0.0 }, { time = 1.0, offset = [0.2, 0.0] }] }\n"
    assert moving(path).moving


def test_a_bad_time_is_refused():
    sc = moving("motion = { velocity = [0.1, 0.0] }\n")
    with pytest.raises(SceneError, match="finite"):
        sc.obstacle_states(math.nan)
