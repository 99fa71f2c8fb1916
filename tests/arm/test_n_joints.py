"""Arms other than the Meca500, named by their scene: a 3-joint toy URDF (position-only: it
cannot hold an orientation) and the Franka Panda (7 joints, redundant) of pybullet_data
through IK, the start grid, the joint-space NLP, the link guard and the tracker; and every bad
robot a scene can name, refused with a RobotError naming the scene and the file, link or
joint."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy.arm.from_scene import robot_from_scene
from lyapunov_policy.arm.ik import solve_ik
from lyapunov_policy.arm.starts import reachable_starts
from lyapunov_policy.arm.trajopt import ArmPlanner
from lyapunov_policy.errors import RobotError
from lyapunov_policy.scene.scene import load_scene

pytest.importorskip("trimesh")

TOY_URDF = """<robot name="toy3">
  <link name="base"><collision><geometry><box size="0.12 0.12 0.1"/></geometry>
    <origin xyz="0 0 0.05"/></collision></link>
  <link name="l1"><collision><origin xyz="0 0 0.1"/>
    <geometry><cylinder radius="0.035" length="0.2"/></geometry></collision></link>
  <link name="l2"><collision><origin xyz="0.15 0 0"/>
    <geometry><box size="0.3 0.05 0.05"/></geometry></collision></link>
  <link name="l3"><collision><origin xyz="0.125 0 0"/>
    <geometry><box size="0.25 0.04 0.04"/></geometry></collision></link>
  <link name="tool"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>{limit1}</joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0 0 0.2"/><axis xyz="0 -1 0"/>
    <limit lower="-0.5" upper="2.0" velocity="2.0"/></joint>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/>
    <origin xyz="0.3 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-2.5" upper="0.5" velocity="2.0"/></joint>
  <joint name="tool_joint" type="fixed"><parent link="l3"/><child link="tool"/>
    <origin xyz="0.25 0 0"/></joint>
</robot>"""
LIMIT1 = '<limit lower="-2.5" upper="2.5" velocity="2.0"/>'

TOY_SCENE = """name = "toy-post"
dimension = 3
goal = [0.3, -0.15, 0.15]
lower = [0.1, -0.35, 0.05]
upper = [0.5, 0.35, 0.5]
velocity_limit = 0.3
safety_distance = 0.01

[robot]
box = {{ center = [0.0, 0.0, 0.0], size = [0.07, 0.07, 0.07] }}
urdf = "{urdf}"
tip_link = "{tip}"
payload = {{ shape = "box", size = [0.03, 0.03, 0.03], offset = [0.25, 0.0, 0.0] }}
rest = [0.0, 0.6, -1.2]

[[obstacles]]
name = "post"
box = {{ center = [0.3, 0.05, 0.15], size = [0.06, 0.06, 0.3] }}

[[obstacles]]
name = "table"
box = {{ center = [0.2, 0.0, -0.02], size = [0.8, 0.8, 0.04] }}

[demonstrations]
grid_step = 0.08
via_points = 20

[evaluation]
steps = 400
"""


def _toy(tmp_path, limit1: str = LIMIT1, tip: str = "l3", urdf: str = "arm/toy.urdf"):
    (tmp_path / "arm").mkdir(exist_ok=True)
    (tmp_path / "arm" / "toy.urdf").write_text(TOY_URDF.format(limit1=limit1))
    path = tmp_path / "toy.toml"
    path.write_text(TOY_SCENE.format(urdf=urdf, tip=tip))
    return load_scene(path)


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    scene = _toy(tmp_path_factory.mktemp("toy"))
    return scene, robot_from_scene(scene)


def test_toy_arm_from_its_scene(toy) -> None:
    _, robot = toy
    assert robot.n_joints == 3 and not robot.hold_orientation
    assert robot.link_names == ("base", "l1", "l2", "l3")  # the tool link merged into l3
    # Position-only IK reaches a point in front of the arm, within the limits.
    target = np.array([[0.35, 0.1, 0.2], [0.25, -0.2, 0.3]])
    res = solve_ik(robot, target)
    assert res.success.all()
    np.testing.assert_allclose(robot.payload_position(res.q), target, atol=1e-6)
    assert np.all(res.q >= robot.lower) and np.all(res.q <= robot.upper)


def test_toy_arm_plans_round_the_post(toy) -> None:
    scene, robot = toy
    x, q = reachable_starts(scene, robot)
    assert len(x) > 5 and q.shape == (len(x), 3)
    planner = ArmPlanner(scene, robot)
    start = x[np.argmax(x[:, 1])]  # the far side of the post from the goal
    res = planner.plan(start)
    assert res.success, res.verification.message
    assert res.joints.shape == (21, 3)
    np.testing.assert_allclose(res.positions[-1], scene.goal, atol=1e-5)
    assert res.verification.min_distance >= scene.safety_distance - 1e-6


def test_toy_arm_tracks_in_mujoco(toy) -> None:
    pytest.importorskip("mujoco")
    from lyapunov_policy.arm.sim import simulator, track
    from lyapunov_policy.policy import AttractorPolicy, SpeedProfile

    scene, robot = toy
    sim = simulator(robot, scene)
    policy = AttractorPolicy(scene.goal, SpeedProfile.for_scene(scene.velocity_limit, scene.scale))
    res = track(sim, policy, [0.4, -0.2, 0.3])
    assert res.reached and not res.contacts
    assert res.joints.shape[1] == 3 and res.max_tracking_error < 1e-3
    sim.close()


@pytest.fixture(scope="module")
def panda():
    pytest.importorskip("pybullet_data")
    scene = load_scene("panda-shelf")
    return scene, robot_from_scene(scene)


def test_panda_pieces_with_seven_joints(panda) -> None:
    scene, robot = panda
    assert robot.n_joints == 7 and robot.hold_orientation and robot.name == "panda"
    ik = solve_ik(robot, scene.goal, free_yaw=False)
    assert ik.success[0]
    np.testing.assert_allclose(robot.flange(ik.q[0])[:3, :3], robot.payload_rotation, atol=1e-4)
    planner = ArmPlanner(scene, robot)
    res = planner.plan([0.475, -0.03, 0.795])
    assert res.success, res.verification.message
    assert res.joints.shape[1] == 7
    assert res.verification.min_distance >= scene.safety_distance - 1e-6


def test_panda_frames_draw_its_link_meshes(panda) -> None:
    mujoco = pytest.importorskip("mujoco")
    from lyapunov_policy.arm.mujoco import MujocoSimulator, build_mjcf

    scene, robot = panda
    assert robot.link_meshes is not None and len(robot.link_meshes) == 8
    for (v, f), hull in zip(robot.link_meshes, robot.links, strict=True):
        assert f.max() < len(v) and len(f) > 12  # real meshes, not boxes
        assert hull.contains(v, margin=1e-7).all()  # each drawn surface lies in its hull
    xml = build_mjcf(robot, scene)
    assert xml.count('group="3"') == 8 and xml.count('name="surface_') == 8
    sim = MujocoSimulator(robot, scene, width=64, height=48)
    drawn = [sim.model.geom(i) for i in range(sim.model.ngeom)]
    assert sum(g.name.startswith("surface_") and g.contype[0] == 0 for g in drawn) == 8
    q = solve_ik(robot, [0.45, 0.1, 0.85], free_yaw=False).q[0]
    sim.set_joints(q)
    assert sim.contacts() == []  # the surfaces never collide; the hulls still do
    try:
        frame = sim.render()
    except Exception as exc:  # no headless GL here
        pytest.skip(f"no rendering context: {exc}")
    assert frame.shape == (48, 64, 3) and frame.std() > 0
    sim.close()
    assert mujoco is not None


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        ({"urdf": "arm/missing.urdf"}, "missing.urdf"),
        ({"tip": "nowhere"}, "nowhere"),
        ({"limit1": ""}, "j1"),
    ],
)
def test_bad_robots_name_the_problem(tmp_path, edit, needle) -> None:
    scene = _toy(tmp_path, **edit)
    with pytest.raises(RobotError) as err:
        robot_from_scene(scene)
    msg = str(err.value)
    assert str(tmp_path / "toy.toml") in msg and needle in msg, msg


def test_bad_mesh_and_unparsable_urdf(tmp_path) -> None:
    scene = _toy(tmp_path)
    urdf = tmp_path / "arm" / "toy.urdf"
    urdf.write_text(
        TOY_URDF.format(limit1=LIMIT1).replace(
            '<box size="0.25 0.04 0.04"/>', '<mesh filename="meshes/l3.stl"/>'
        )
    )
    with pytest.raises(RobotError, match=r"'l3'.*l3\.stl"):
        robot_from_scene(scene)
    (tmp_path / "arm" / "meshes").mkdir()
    (tmp_path / "arm" / "meshes" / "l3.stl").write_text(
        "solid flat\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n"
        "vertex 0 1 0\nendloop\nendfacet\nendsolid flat\n"
    )
    with pytest.raises(RobotError, match="l3"):  # a flat mesh: no hull
        robot_from_scene(scene)
    urdf.write_text("<robot name='x'><link name='a'>")
    with pytest.raises(RobotError, match=r"toy\.urdf"):
        robot_from_scene(scene)


@pytest.mark.parametrize(
    ("rest", "needle"), [("[0.0, 0.6]", "one angle per joint"), ("[0, 0.6, -3]", "'j3'")]
)
def test_bad_rest_names_the_key(tmp_path, rest, needle) -> None:
    text = _toy(tmp_path).source.replace("rest = [0.0, 0.6, -1.2]", f"rest = {rest}")
    (tmp_path / "rest.toml").write_text(text)
    with pytest.raises(RobotError, match=r"robot\.rest") as err:
        robot_from_scene(load_scene(tmp_path / "rest.toml"))
    assert needle in str(err.value)


def test_scene_hull_must_hold_the_payload(tmp_path) -> None:
    scene = _toy(tmp_path)
    text = scene.source.replace("size = [0.07, 0.07, 0.07]", "size = [0.03, 0.03, 0.03]")
    (tmp_path / "small.toml").write_text(text)
    with pytest.raises(RobotError, match="does not contain the payload"):
        robot_from_scene(load_scene(tmp_path / "small.toml"))


def test_compiled_ik_leaves_arms_that_cannot_hold_the_tilt_to_the_library(toy) -> None:
    import copy

    from lyapunov_policy.arm.ik import IKSettings
    from lyapunov_policy.deploy.fast_ik import FastIK

    _, robot = toy
    settings = IKSettings(free_yaw=True)
    assert not FastIK.supports(robot, settings)  # 3 joints: position-only IK
    holding = copy.copy(robot)
    holding.hold_orientation = True
    assert FastIK.supports(holding, settings)
