"""Scene files: built-in scenes, every documented key, and clear errors for bad input."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest

from lyapunov_policy import SceneError, load_scene, parse_scene
from lyapunov_policy.scene.geometry import signed_distance

BASE = """
name = "t"
dimension = 2
goal = [0.9, 0.1]
lower = [0.0, 0.0]
upper = [1.0, 1.0]
velocity_limit = 0.5
safety_distance = 0.02

[robot]
vertices = [[-0.04, -0.04], [0.04, -0.04], [0.04, 0.04], [-0.04, 0.04]]

[[obstacles]]
name = "wall"
vertices = [[0.3, 0.0], [0.4, 0.0], [0.4, 0.7], [0.3, 0.7]]

[[obstacles]]
name = "pillar"
box = { center = [0.7, 0.5], size = [0.1, 0.3], angle = 0.0 }

[demonstrations]
grid_step = 0.1
via_points = 50
"""


def write(tmp_path, text, name="scene.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def test_builtin_scenes_match_the_paper_layouts():
    hallway = load_scene("hallway")
    cross = load_scene("cross")
    assert 65 <= len(hallway.valid_starts()) <= 85  # "about 75 valid start cells"
    assert 2600 <= len(cross.valid_starts()) <= 3000  # "about 2800"
    for scene in (hallway, cross):
        starts = scene.valid_starts()
        assert np.all(scene.min_distance(starts) >= scene.safety_distance)
        assert np.all(scene.within_limits(starts))
        assert len(scene.dense_starts()) > len(starts)


def test_hallway_top_corridor_must_move_away_from_goal():
    # The top corridor is closed on the right: the free gap is at the far left, so a start at the
    # top right has to travel left, increasing its distance to the goal (bottom right).
    scene = load_scene("hallway")
    upper = next(o for o in scene.obstacles if o.name == "upper_wall").hull
    assert upper.world_vertices[:, 0].max() == pytest.approx(scene.upper[0])
    lower = next(o for o in scene.obstacles if o.name == "lower_wall").hull
    assert lower.world_vertices[:, 0].min() == pytest.approx(scene.lower[0])


def test_parse_all_keys(tmp_path):
    scene = load_scene(write(tmp_path, BASE))
    assert scene.name == "t" and scene.dimension == 2
    np.testing.assert_array_equal(scene.velocity_limit, [0.5, 0.5])  # scalar broadcast
    assert [o.name for o in scene.obstacles] == ["wall", "pillar"]
    np.testing.assert_allclose(scene.obstacles[1].hull.world_vertices.min(0), [0.65, 0.35])
    assert scene.demonstrations.via_points == 50
    assert scene.source.strip().startswith('name = "t"')
    # The batched distance agrees with coal.
    x = np.array([[0.2, 0.5], [0.5, 0.5], [0.35, 0.8]])
    d, _ = scene.distances(x)
    for i, xi in enumerate(x):
        for j, o in enumerate(scene.obstacles):
            assert d[i, j] == pytest.approx(signed_distance(scene.robot.at(xi), o.hull).distance)


HEADER_3D = """
dimension = 3
goal = [0.5, 0.5, 0.1]
lower = [0, 0, 0]
upper = [1, 1, 1]
velocity_limit = [0.2, 0.2, 0.1]
safety_distance = 0.01
"""


def test_3d_scene_with_rpy_box(tmp_path):
    text = (
        HEADER_3D
        + """
[robot]
box = { center = [0, 0, 0], size = [0.05, 0.05, 0.05] }
[[obstacles]]
name = "shelf"
box = { center = [0.5, 0.5, 0.5], size = [0.6, 0.6, 0.05], rpy = [0.0, 0.0, 0.3] }
"""
    )
    scene = load_scene(write(tmp_path, text))
    assert scene.dimension == 3 and len(scene.obstacles) == 1
    assert scene.min_distance([[0.5, 0.5, 0.5]])[0] < 0


CYLINDER_3D = (
    HEADER_3D
    + """
[robot]
cylinder = { center = [0, 0, 0], radius = 0.02, height = 0.04, sides = 16 }
[[obstacles]]
name = "post"
cylinder = { center = [0.2, 0.5, 0.5], radius = 0.1, height = 1.0 }
"""
)


def test_3d_scene_with_cylinders(tmp_path):
    scene = load_scene(write(tmp_path, CYLINDER_3D))
    assert len(scene.robot.vertices) == 32 and len(scene.obstacles[0].hull.vertices) == 64
    # The prism contains its cylinder and is the circumscribed polygon (edges touch the circle).
    ring = np.linalg.norm(scene.robot.vertices[:, :2], axis=1)
    np.testing.assert_allclose(ring, 0.02 / np.cos(np.pi / 16))
    # Along +x the robot's edge touches the circle: 0.1 + 0.02 from the post's axis.
    np.testing.assert_allclose(scene.min_distance([[0.2 + 0.12 + 0.05, 0.5, 0.5]]), 0.05, atol=1e-9)


@pytest.mark.parametrize(
    ("edit", "pattern"),
    [
        (lambda t: t.replace("radius = 0.1,", "radius = -0.1,"), "radius.*> 0"),
        (lambda t: t.replace("sides = 16", "sides = 2"), "sides.*integer >= 3"),
        (lambda t: t.replace("height = 1.0 }", "height = 1.0, axis = 1 }"), "unknown key"),
        (lambda t: t.replace("radius = 0.1, ", ""), "cylinder.radius.*missing"),
        (
            lambda t: t.replace('name = "post"', 'name = "post"\nbox = { center = [0, 0, 0] }'),
            "exactly one of",
        ),
    ],
)
def test_bad_cylinders_are_named(tmp_path, edit, pattern):
    path = write(tmp_path, edit(CYLINDER_3D), name="broken.toml")
    with pytest.raises(SceneError, match=pattern):
        load_scene(path)


def test_cylinder_is_3d_only(tmp_path):
    text = BASE.replace(
        "box = { center = [0.7, 0.5], size = [0.1, 0.3], angle = 0.0 }",
        "cylinder = { center = [0.7, 0.5], radius = 0.1, height = 0.3 }",
    )
    with pytest.raises(SceneError, match="cylinders are 3D"):
        load_scene(write(tmp_path, text, name="flat.toml"))


@pytest.mark.parametrize(
    ("edit", "pattern"),
    [
        (lambda t: "colour = 1\n" + t, "key 'colour': unknown key"),
        (lambda t: t.replace("dimension = 2", "dimension = 4"), "key 'dimension'"),
        (lambda t: t.replace("goal = [0.9, 0.1]", "goal = [0.9, 0.1, 0.0]"), "key 'goal'"),
        (lambda t: t.replace("goal = [0.9, 0.1]", "goal = [0.9, nan]"), "key 'goal'.*finite"),
        (lambda t: t.replace("lower = [0.0, 0.0]", "lower = [0.0, 1.0]"), "key 'lower'"),
        (lambda t: t.replace("goal = [0.9, 0.1]", "goal = [1.5, 0.1]"), "outside the limits"),
        (lambda t: t.replace("goal = [0.9, 0.1]", "goal = [0.35, 0.5]"), "closer than"),
        (lambda t: t.replace("velocity_limit = 0.5", "velocity_limit = -1"), "velocity_limit"),
        (
            lambda t: t.replace("[0.4, 0.7], [0.3, 0.7]]", "[0.4, 0.7], [0.35, 0.3], [0.3, 0.7]]"),
            "obstacles\\[0\\]'.*not convex",
        ),
        (
            lambda t: t.replace(
                "[[0.3, 0.0], [0.4, 0.0], [0.4, 0.7], [0.3, 0.7]]",
                "[[0.3, 0.0], [0.4, 0.1], [0.5, 0.2]]",
            ),
            "obstacles\\[0\\]'.*degenerate",
        ),
        (lambda t: t.replace("size = [0.1, 0.3]", "size = [0.1, 0.0]"), "side length"),
        (lambda t: t.replace("angle = 0.0", "rpy = [0, 0, 0]"), "angle"),
        (lambda t: t.replace("via_points = 50", "via_points = 0"), "via_points"),
        (lambda t: t.replace("grid_step = 0.1", "grid_step = 0.1\nsteps_per = 2"), "steps_per"),
        (lambda t: t.replace('name = "pillar"', 'name = "wall"'), "duplicate"),
        (lambda t: t.replace("safety_distance = 0.02\n", ""), "safety_distance.*missing"),
        (lambda t: t + "\n[robot2\n", "not valid TOML"),
        (
            lambda t: t.replace("[[-0.04, -0.04], [0.04, -0.04]", "[[0.01, 0.01], [0.04, 0.01]"),
            "reference point",
        ),
    ],
)
def test_bad_scene_files_name_file_key_and_problem(tmp_path, edit, pattern):
    path = write(tmp_path, edit(BASE), name="broken.toml")
    with pytest.raises(SceneError, match=pattern) as err:
        load_scene(path)
    assert "broken.toml" in str(err.value)


def test_missing_file_and_unknown_builtin():
    with pytest.raises(SceneError, match=r"no such scene file.*hallway"):
        load_scene("no_such_scene")


def test_parse_scene_from_string_and_grid():
    scene = parse_scene(BASE, where="inline")
    g = scene.grid(0.25)
    assert g.shape == (25, 2)
    assert scene.is_free([[0.1, 0.9]])[0] and not scene.is_free([[0.35, 0.3]])[0]
