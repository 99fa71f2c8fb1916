"""Scenes in code: scene_from_dict, SceneBuilder and planar_scene go through the TOML reader.

Planted equalities: a dict equal to a scene file's tables gives the same scene as the file
(hulls, limits, settings); the builder's scene equals the dict's; every error is the
TOML reader's, naming the key.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

from lyapunov_policy.errors import SceneError
from lyapunov_policy.scene.builder import SceneBuilder, planar_scene, scene_from_dict, scene_toml
from lyapunov_policy.scene.scene import Scene, load_scene, parse_scene
from tests.scenes import block_scene

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def same_scene(a: Scene, b: Scene) -> None:
    assert (a.name, a.dimension, a.safety_distance) == (b.name, b.dimension, b.safety_distance)
    for f in ("goal", "lower", "upper", "velocity_limit"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    np.testing.assert_array_equal(a.robot.vertices, b.robot.vertices)
    assert [o.name for o in a.obstacles] == [o.name for o in b.obstacles]
    for oa, ob in zip(a.obstacles, b.obstacles, strict=True):
        np.testing.assert_array_equal(oa.hull.vertices, ob.hull.vertices)
        np.testing.assert_array_equal(oa.hull.reference, ob.hull.reference)
    assert a.demonstrations == b.demonstrations and a.evaluation == b.evaluation
    assert a.seds_components == b.seds_components


@pytest.mark.parametrize("name", ["hallway", "cross", "shelf"])
def test_a_builtin_scene_as_a_dict_gives_the_same_scene(name: str) -> None:
    scene = load_scene(name)
    same_scene(scene_from_dict(tomllib.loads(scene.source), where=name), scene)


def test_numpy_values_and_the_source_text_round_trip() -> None:
    data = tomllib.loads(block_scene())
    data["goal"] = np.array(data["goal"])
    data["safety_distance"] = np.float64(0.02)
    data["demonstrations"]["via_points"] = np.int64(20)
    scene = scene_from_dict(data)
    same_scene(scene, parse_scene(block_scene(), "<block>"))
    same_scene(parse_scene(scene.source, "<again>"), scene)  # source is TOML text


def test_quoted_keys_and_strings_are_escaped() -> None:
    text = scene_toml({"name": 'a "quoted"\nname', "odd key": 1})
    assert tomllib.loads(text) == {"name": 'a "quoted"\nname', "odd key": 1}


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"goal": [0.5, 0.75]}, r"key 'goal': the robot at the goal"),
        ({"colour": "red"}, r"key 'colour': unknown key"),
        ({"lower": [0.0]}, r"key 'lower': expected 2 numbers"),
        ({"safety_distance": float("nan")}, r"key 'safety_distance': must be finite"),
        ({"demonstrations": {"grid_step": -1.0}}, r"key 'demonstrations.grid_step'"),
        ({"velocity_limit": None}, r"key 'velocity_limit': a scene value cannot be None"),
        ({"goal": [object(), 1.0]}, r"key 'goal\[0\]': a scene value cannot be object"),
    ],
)
def test_errors_are_the_toml_readers_naming_the_key(change, match) -> None:
    data = {**tomllib.loads(block_scene()), **change}
    with pytest.raises(SceneError, match=match) as info:
        scene_from_dict(data, where="mine")
    assert str(info.value).startswith("mine: ")


def test_not_a_dict() -> None:
    with pytest.raises(SceneError, match="a scene must be a dict"):
        scene_from_dict([1, 2])  # type: ignore[arg-type]


def builder() -> SceneBuilder:
    return (
        SceneBuilder(dimension=2, name="block")
        .limits([0.0, 0.0], [1.0, 1.0])
        .goal([0.9, 0.5])
        .velocity_limit(0.5)
        .safety_distance(0.02)
        .robot_vertices([[-0.03, -0.03], [0.03, -0.03], [0.03, 0.03], [-0.03, 0.03]])
        .box_obstacle("block", center=[0.5, 0.75], size=[0.2, 0.2])
        .demonstrations(grid_step=0.1, via_points=20)
        .evaluation(dt=0.01, steps=400, tolerance=0.02)
    )


def test_the_builder_equals_the_scene_file(tmp_path) -> None:
    scene = builder().build()
    same_scene(scene, parse_scene(block_scene(), "<block>"))
    path = builder().save(tmp_path / "block.toml")
    same_scene(load_scene(path), scene)


def test_builder_shapes_and_references() -> None:
    b = (
        SceneBuilder(2, "shapes")
        .limits([0, 0], [2, 1])
        .goal([1.9, 0.5])
        .velocity_limit([0.5, 0.3])
        .safety_distance(0.0)
        .robot_box([0.1, 0.05], angle=0.2)
        .polygon_obstacle("tri", [[0.5, 0.1], [0.8, 0.1], [0.6, 0.4]], reference=[0.6, 0.2])
        .box_obstacle("bar", [1.2, 0.7], [0.4, 0.1], angle=np.pi / 4)
        .seds(3)
    )
    s = b.build()
    assert s.seds_components == 3 and s.obstacles[0].hull.reference.tolist() == [0.6, 0.2]
    np.testing.assert_array_equal(s.velocity_limit, [0.5, 0.3])
    assert b.to_dict()["obstacles"][1]["box"]["angle"] == pytest.approx(np.pi / 4)


def test_builder_3d_boxes_and_cylinders() -> None:
    s = (
        SceneBuilder(3, "tall")
        .limits([0, 0, 0], [1, 1, 1])
        .goal([0.9, 0.9, 0.5])
        .velocity_limit(0.3)
        .safety_distance(0.01)
        .robot_cylinder(0.03, 0.1, sides=8)
        .box_obstacle("crate", [0.5, 0.5, 0.2], [0.2, 0.2, 0.4], rpy=[0, 0, 0.3])
        .cylinder_obstacle("post", [0.2, 0.8, 0.5], 0.05, 1.0, sides=12)
        .build()
    )
    assert s.dimension == 3 and len(s.robot.vertices) == 16
    assert [len(o.hull.vertices) for o in s.obstacles] == [8, 24]


def test_the_builder_reports_a_missing_key_and_a_bad_hull() -> None:
    with pytest.raises(SceneError, match="key 'safety_distance': missing"):
        SceneBuilder().limits([0, 0], [1, 1]).goal([0.5, 0.5]).velocity_limit(1).robot_box(
            [0.1, 0.1]
        ).build()
    bad = builder().polygon_obstacle("flat", [[0.1, 0.1], [0.2, 0.2], [0.3, 0.3]])
    with pytest.raises(SceneError, match=r"key 'obstacles\[1\]'"):
        bad.build()
    with pytest.raises(SceneError, match="duplicate obstacle name 'block'"):
        builder().box_obstacle("block", [0.2, 0.2], [0.1, 0.1]).build()


def test_planar_scene() -> None:
    s = planar_scene(
        limits=([0.0, 0.0], [1.0, 1.0]),
        goal=[0.9, 0.5],
        robot_size=0.06,
        obstacles=[
            {"name": "block", "box": {"center": [0.5, 0.75], "size": [0.2, 0.2]}},
            [[0.2, 0.1], [0.4, 0.1], [0.3, 0.3]],
        ],
        demonstrations={"grid_step": 0.1, "via_points": 20},
        evaluation={"steps": 400, "tolerance": 0.02},
        name="block",
    )
    ref = parse_scene(block_scene(), "<block>")
    np.testing.assert_array_equal(s.robot.vertices, ref.robot.vertices)
    np.testing.assert_array_equal(s.obstacles[0].hull.vertices, ref.obstacles[0].hull.vertices)
    assert [o.name for o in s.obstacles] == ["block", "obstacle1"]
    assert s.demonstrations == ref.demonstrations and s.evaluation == ref.evaluation
    assert planar_scene(([0, 0], [1, 1]), [0.5, 0.5], [0.1, 0.05]).obstacles == ()
    with pytest.raises(SceneError, match="closer than safety_distance"):
        planar_scene(([0, 0], [1, 1]), [0.5, 0.5], 0.1, [[[0.4, 0.4], [0.6, 0.4], [0.5, 0.6]]])
