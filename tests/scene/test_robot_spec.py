"""``[robot] urdf = ...``: the arm a scene names, read and checked with the scene (no file
access at this stage), every bad key refused with a SceneError naming it."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy.errors import SceneError
from lyapunov_policy.scene.robot_spec import RobotSpec
from lyapunov_policy.scene.scene import BUILTIN_SCENES, load_scene, parse_scene

SCENE = """
dimension = 3
goal = [0.5, 0.0, 0.3]
lower = [0.0, -0.5, 0.0]
upper = [1.0, 0.5, 1.0]
velocity_limit = 0.4
safety_distance = 0.01

[robot]
box = {{ center = [0.0, 0.0, 0.0], size = [0.05, 0.05, 0.05] }}
{arm}

[[obstacles]]
name = "post"
box = {{ center = [0.5, 0.3, 0.3], size = [0.1, 0.1, 0.6] }}
"""

FULL = """urdf = "arms/toy.urdf"
base_link = "base"
tip_link = "tool"
base_pose = { position = [0.1, 0.0, 0.0], rpy = [0.0, 0.0, 1.5707963267948966] }
payload = { shape = "cylinder", size = [0.04, 0.04, 0.06], offset = [0.0, 0.0, 0.1], sides = 8 }
rest = [0.0, 0.5, -0.5]
mesh_margin = 0.004
max_hull_vertices = 24
free_yaw = false
package_dirs = ["ws/src"]"""


def test_full_spec_is_read(tmp_path) -> None:
    path = tmp_path / "scene.toml"
    path.write_text(SCENE.format(arm=FULL))
    spec = load_scene(path).arm
    assert isinstance(spec, RobotSpec)
    assert (spec.urdf, spec.base_link, spec.tip_link) == ("arms/toy.urdf", "base", "tool")
    assert spec.payload is not None and spec.payload.shape == "cylinder"
    assert spec.payload.sides == 8 and spec.payload.offset.tolist() == [0.0, 0.0, 0.1]
    assert spec.rest == (0.0, 0.5, -0.5) and spec.mesh_margin == 0.004
    assert spec.max_hull_vertices == 24 and spec.free_yaw is False
    # Relative paths resolve against the scene file's folder.
    assert spec.resolve(spec.urdf) == tmp_path / "arms" / "toy.urdf"
    assert spec.resolve("/abs/arm.urdf").as_posix() == "/abs/arm.urdf"
    pose = spec.base_pose
    np.testing.assert_allclose(pose[:3, 3], [0.1, 0.0, 0.0])
    np.testing.assert_allclose(pose[:3, :3] @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)


def test_defaults_and_scenes_without_an_arm() -> None:
    spec = parse_scene(SCENE.format(arm='urdf = "/x/arm.urdf"')).arm
    assert spec is not None and spec.base_dir == ""  # not read from a file: the cwd
    assert spec.base_link is None and spec.payload is None and spec.rest is None
    np.testing.assert_array_equal(spec.base_pose, np.eye(4))
    assert parse_scene(SCENE.format(arm="")).arm is None
    assert load_scene("shelf").arm is None  # the Meca500 scene stays as it was


def test_builtin_panda_shelf() -> None:
    assert "panda-shelf" in BUILTIN_SCENES
    scene = load_scene("panda-shelf")
    assert scene.arm is not None and scene.arm.urdf == "pybullet_data:franka_panda/panda.urdf"
    assert scene.arm.tip_link == "panda_hand" and len(scene.arm.rest or ()) == 7


BAD = [
    ('urdff = "a.urdf"', "robot.urdff", "unknown key"),
    ("urdf = 3", "robot.urdf", "non-empty string"),
    ('tip_link = "tool"', "robot.tip_link", "needs 'urdf'"),
    ('urdf = "pybullet_data:"', "robot.urdf", "names no file"),
    ('urdf = "a.urdf"\nbase_link = ""', "robot.base_link", "non-empty string"),
    ('urdf = "a.urdf"\nbase_pose = [0, 0, 0]', "robot.base_pose", "expected a table"),
    ('urdf = "a.urdf"\nbase_pose = { pos = [0, 0, 0] }', "robot.base_pose.pos", "unknown key"),
    ('urdf = "a.urdf"\nbase_pose = { rpy = [0, 0] }', "robot.base_pose.rpy", "expected 3"),
    ('urdf = "a.urdf"\nbase_pose = { rpy = [0, 0, 9] }', "robot.base_pose.rpy", "within ±2π"),
    ('urdf = "a.urdf"\npayload = { size = [0.1, 0.1, 0.1] }', "robot.payload.offset", "missing"),
    (
        'urdf = "a.urdf"\npayload = { shape = "sphere", size = [1, 1, 1], offset = [0, 0, 0] }',
        "robot.payload.shape",
        "one of box, cylinder",
    ),
    (
        'urdf = "a.urdf"\npayload = { size = [0.1, -0.1, 0.1], offset = [0, 0, 0] }',
        "robot.payload.size",
        "> 0",
    ),
    (
        'urdf = "a.urdf"\npayload = { size = [0.1, 0.2, 0.1], offset = [0, 0, 0] }',
        "robot.payload.size",
        "one diameter",
    ),
    ('urdf = "a.urdf"\nrest = []', "robot.rest", "list of joint angles"),
    ('urdf = "a.urdf"\nrest = [0, "a"]', "robot.rest", "numbers"),
    ('urdf = "a.urdf"\nmesh_margin = -0.01', "robot.mesh_margin", "[0, 0.1]"),
    ('urdf = "a.urdf"\nmax_hull_vertices = 4', "robot.max_hull_vertices", "[8, 256]"),
    ('urdf = "a.urdf"\nfree_yaw = 1', "robot.free_yaw", "true or false"),
    ('urdf = "a.urdf"\npackage_dirs = "src"', "robot.package_dirs", "list of folders"),
]


@pytest.mark.parametrize(("arm", "key", "problem"), BAD)
def test_bad_arm_keys(arm: str, key: str, problem: str) -> None:
    with pytest.raises(SceneError, match="key") as err:
        parse_scene(SCENE.format(arm=arm), where="bad.toml")
    msg = str(err.value)
    assert "bad.toml" in msg and f"'{key}'" in msg and problem in msg, msg


def test_an_arm_needs_a_3d_scene() -> None:
    text = """
dimension = 2
goal = [0.5, 0.5]
lower = [0.0, 0.0]
upper = [1.0, 1.0]
velocity_limit = 0.4
safety_distance = 0.01
[robot]
box = { center = [0.0, 0.0], size = [0.05, 0.05] }
urdf = "a.urdf"
"""
    with pytest.raises(SceneError, match="3D"):
        parse_scene(text)
