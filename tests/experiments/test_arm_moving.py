"""The arm among moving obstacles: the MuJoCo mocap box moves and its contacts count (cross-
checked by coal), tracking in time, the experiment's table on a tiny budget, bad input."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from lyapunov_policy import load_scene
from lyapunov_policy.arm.clearance import robot_clearance
from lyapunov_policy.arm.ik import solve_ik
from lyapunov_policy.arm.meca500 import meca500
from lyapunov_policy.avoidance.modulation import ModulatedPolicy
from lyapunov_policy.errors import (
    ExportError,
    GeometryError,
    SceneError,
    SettingsError,
    SimulationError,
)
from lyapunov_policy.policy.attractor import AttractorPolicy
from lyapunov_policy.policy.speed import SpeedProfile
from lyapunov_policy.scene.parse import tomllib
from lyapunov_policy.scene.scene import Scene

pytest.importorskip("mujoco")

from lyapunov_policy.arm.mujoco import build_mjcf
from lyapunov_policy.arm.sim import simulator, track_batch, track_batch_moving
from lyapunov_policy.experiments.arm_moving import (
    ArmMovingSettings,
    compare_arm,
    render_arm_moving_report,
    reproduce_arm_moving,
)


@pytest.fixture(scope="module")
def robot():
    return meca500()


@pytest.fixture(scope="module")
def scene():
    return load_scene("shelf_moving")


def short(name: str, steps: int) -> Scene:
    """Built-in scene ``name`` with ``steps`` evaluation steps (a quick run)."""
    data = tomllib.loads(load_scene(name).source)
    data["evaluation"]["steps"] = steps
    return Scene.from_dict(data, where=f"<{name}, {steps} steps>")


def attractor(scene: Scene) -> AttractorPolicy:
    return AttractorPolicy(scene.goal, SpeedProfile.for_scene(scene.velocity_limit, scene.scale))


def modulated(scene: Scene) -> ModulatedPolicy:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ModulatedPolicy(attractor(scene), scene, influence=0.1 * scene.scale)


def test_the_mocap_box_moves_and_its_contacts_count(robot, scene) -> None:
    """The payload held where the box is at t = 0.9 s: MuJoCo reports payload/box contacts
    then and none at t = 0 (box near the table), as coal says at the poses then."""
    assert "mocap" not in build_mjcf(robot, load_scene("shelf"))  # static scenes: as before
    sim = simulator(robot, scene)
    box = [o.name for o in scene.obstacles].index("box")
    q = solve_ik(robot, np.array([[0.19, 0.095, 0.17]])).q[0]
    for t, touching in ((0.0, False), (0.9, True), (2.7, True), (3.6, False)):
        sim.set_time(t)
        sim.set_joints(q)
        assert sim.time == t
        np.testing.assert_allclose(sim.data.mocap_pos[0], scene.obstacle_states(t).pivots[box])
        parts = {c.robot_part for c in sim.contacts() if c.obstacle == "box" and c.distance <= 0}
        coal = robot_clearance(robot, scene.at(t), q[None])[0, :, box]
        assert ("payload" in parts) == touching
        assert parts == {robot.hull_names[1 + k] for k in np.flatnonzero(coal < 0.0)}
    sim.close()


def test_track_batch_moving_runs_in_time(robot) -> None:
    sc = short("shelf_moving", 60)
    sim = simulator(robot, sc)
    policy = modulated(sc)
    starts = np.array([[0.2, 0.1, 0.22], [0.15, -0.05, 0.25]])
    res = track_batch_moving(sim, policy, starts, record=True)
    assert len(res) == 2 and res.joints is not None and res.joints.shape[0] == 61
    assert sim.time == pytest.approx(60 * sc.evaluation.dt)
    assert policy.obstacle_states.time == 0.0  # given its state back
    assert not res.collided.any()
    # A static scene: track_batch exactly.
    static = short("shelf", 60)
    sim2 = simulator(robot, static)
    p = modulated(static)
    a = track_batch_moving(sim2, p, starts, record=True)
    b = track_batch(sim2, p, starts, record=True)
    np.testing.assert_array_equal(a.payload, b.payload)
    np.testing.assert_array_equal(a.joints, b.joints)


def test_compare_arm_tiny(robot, tmp_path) -> None:
    sc = short("shelf_moving", 40)
    s = ArmMovingSettings(random_starts=2, speeds=(0.5, 1.5), as_written=False)
    m = compare_arm(attractor(sc), sc, robot, s)
    assert [r["scene"] for r in m["rows"]] == ["static", "0.5x limit", "1.5x limit"]
    assert [r["speed_share"] for r in m["rows"]] == pytest.approx([0.0, 0.5, 1.5])
    for r in m["rows"]:
        assert r["runs"] == 2 and 0 <= r["reached"] <= 2 and 0 <= r["collided"] <= 2
        assert r["collided"] == 0 or r["contacts"]
        assert r["min_clearance_m"] <= 0.05
    report = render_arm_moving_report(m)
    assert "| 1.5x limit | 0.3 | 1.50 | " in report
    json.dumps(m)


def test_bad_input(robot, scene, tmp_path) -> None:
    with pytest.raises(SimulationError, match="pybullet backend knows static scenes only"):
        simulator(robot, scene, "pybullet")
    policy = modulated(scene)
    with pytest.raises(GeometryError, match="unknown obstacle 'crate'"):
        policy.update(poses={"crate": [0.2, 0.1, 0.1, 0.0, 0.0, 0.0]})
    from lyapunov_policy.deploy.bundle import write_bundle

    with pytest.raises(ExportError, match="box"):
        write_bundle(policy, tmp_path / "b.safetensors")
    with pytest.raises(ExportError, match="compiled control step"):
        policy.require_static("the compiled control step (ControlStep)")
    sim = simulator(robot, scene)
    starts = np.array([[0.2, 0.1, 0.22]])
    with pytest.raises(SimulationError, match="pushes"):
        track_batch_moving(sim, policy, starts, perturb_step=3)
    with pytest.raises(SimulationError, match="another scene"):
        track_batch_moving(sim, modulated(load_scene("shelf")), starts)
    with pytest.raises(SimulationError, match="finite"):
        sim.set_time(float("nan"))
    with pytest.raises(SettingsError, match="speeds"):
        ArmMovingSettings(speeds=(0.0,))
    with pytest.raises(SceneError, match="not a 3D scene with moving obstacles"):
        reproduce_arm_moving("shelf", tmp_path / "x")
    with pytest.raises(SceneError, match="no moving obstacle"):
        compare_arm(attractor(scene), load_scene("shelf"), robot)


def test_cli_refuses_what_the_moving_arm_run_cannot_honour(tmp_path, capsys) -> None:
    from lyapunov_policy.cli.main import main

    status = main(["reproduce", "shelf_moving", "--outdir", str(tmp_path / "o"), "--guarantees"])
    assert status == 2
    assert "--guarantees, --mse-from: not available for scene 'shelf_moving'" in (
        capsys.readouterr().err
    )


def test_reproduce_arm_moving_trains_on_the_static_part(tmp_path, monkeypatch) -> None:
    """Training goes to reproduce_arm on the static part (Lyapunov only, its own simulation
    cut down, the caller's overrides passed on; here a stand-in that saves an attractor, the
    real one is tests/experiments/test_reproduce_arm.py's), then the table from its model."""
    import lyapunov_policy.experiments.reproduce_arm as arm

    calls = []

    def fake(scene, outdir, **kwargs):
        calls.append((scene, kwargs))
        outdir.mkdir(parents=True)
        attractor(scene).save(outdir / "lyapunov.lp")

    monkeypatch.setattr(arm, "reproduce_arm", fake)
    out = tmp_path / "moving"
    sc = short("shelf_moving", 40)
    m = reproduce_arm_moving(
        sc, out, progress=False, settings=ArmMovingSettings(random_starts=2, speeds=(0.5,)), demos=3
    )
    ((static, kwargs),) = calls
    assert [o.name for o in static.obstacles] == [o.name for o in sc.obstacles if o.motion is None]
    assert kwargs["methods"] == ("lyapunov",) and kwargs["demos"] == 3
    assert not kwargs["sim_grid"] and not kwargs["animation"]
    assert m["model"] == str(out / "static" / "lyapunov.lp")
    saved = json.loads((out / "metrics_arm_moving.json").read_text())
    assert [r["scene"] for r in saved["rows"]] == ["static", "as written", "0.5x limit"]
    assert saved["rows"][1]["obstacle_speed_m_s"] == pytest.approx(0.1)
    assert "| as written | 0.1 | 0.50 | " in (out / "report_arm_moving.md").read_text()
    with pytest.raises(SettingsError, match="lack it"):
        reproduce_arm_moving(sc, tmp_path / "y", progress=False, methods=("seds",))
