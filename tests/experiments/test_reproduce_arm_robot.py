"""``reproduce`` with the arm a scene names (``[robot] urdf``): a 3-joint toy URDF end to end on
a tiny budget, the robot each scene gets, and ``--robot`` refused for 2D scenes."""

from __future__ import annotations

import json

import pytest

from lyapunov_policy.arm.from_scene import robot_from_scene
from lyapunov_policy.scene.scene import load_scene

pytest.importorskip("mujoco")
pytest.importorskip("trimesh")

from lyapunov_policy.experiments.reproduce_arm import reproduce_arm
from tests.arm.test_n_joints import _toy


def test_each_scene_gets_its_robot(tmp_path) -> None:
    assert robot_from_scene(load_scene("shelf")).name == "meca500"  # the default stays
    toy = _toy(tmp_path)
    assert robot_from_scene(toy).n_joints == 3
    # --robot: a URDF in place of the scene's, relative to the working directory.
    other = tmp_path / "other.urdf"
    other.write_text((tmp_path / "arm" / "toy.urdf").read_text().replace("toy3", "toy3b"))
    assert robot_from_scene(toy, str(other)).name == "toy3b"


def test_tiny_reproduce_with_a_three_joint_arm(tmp_path) -> None:
    scene = _toy(tmp_path)
    out = tmp_path / "out"
    reproduce_arm(
        scene,
        out,
        demos=4,
        workers=1,
        methods=("lyapunov",),
        lyapunov={"time_budget": 3.0, "hidden": (16, 16), "guide_points": 0, "epochs": 3},
        evaluation={"max_grid_starts": 4},
        random_starts=3,
        perturb_runs=1,
        sim_grid=False,
        animation=False,
        progress=False,
    )
    m = json.loads((out / "metrics.json").read_text())
    assert m["robot"] == "toy3" and m["joints"] == 3
    assert m["demonstrations"]["trajectories"] >= 3
    assert m["simulation"]["lyapunov"]["avoid_random"]["runs"] == 3
    assert "toy3, 3 joints" in (out / "report.md").read_text()


def test_robot_flag_is_for_arm_scenes(tmp_path, capsys) -> None:
    from lyapunov_policy.cli.main import main

    argv = ["reproduce", "hallway", "--outdir", str(tmp_path / "h"), "--robot", "arm.urdf"]
    assert main(argv) == 2
    assert "--robot" in capsys.readouterr().err
