"""MuJoCo simulation: the MJCF matches the robot model, contacts match coal, IK tracking of a
task-space policy (limits, speeds, perturbation), rendering and the GIF."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy import load_scene
from lyapunov_policy.arm.ik import solve_ik, tilt_and_yaw
from lyapunov_policy.arm.meca500 import meca500
from lyapunov_policy.arm.sim import (
    LinkGuard,
    MujocoSimulator,
    SimulationError,
    TrackSettings,
    render_rollout,
    robot_clearance,
    simulator,
    track,
    track_batch,
)
from lyapunov_policy.avoidance.modulation import avoid
from lyapunov_policy.errors import SettingsError
from lyapunov_policy.policy import AttractorPolicy, SpeedProfile

pytest.importorskip("mujoco")


@pytest.fixture(scope="module")
def setup():
    scene = load_scene("shelf")
    robot = meca500()
    return scene, robot, MujocoSimulator(robot, scene, width=160, height=120)


def _attractor(scene):
    return AttractorPolicy(scene.goal, SpeedProfile.for_scene(scene.velocity_limit, scene.scale))


def test_simulator_kinematics_match_the_model(setup) -> None:
    _scene, robot, sim = setup
    rng = np.random.default_rng(0)
    for q in rng.uniform(robot.lower, robot.upper, size=(10, 6)):
        sim.set_joints(q)
        np.testing.assert_allclose(sim.joints, q)
        np.testing.assert_allclose(sim.payload_position(), robot.payload_position(q), atol=1e-9)
    with pytest.raises(SimulationError, match="joint limits"):
        sim.set_joints(robot.upper + 0.1)


def test_contacts_agree_with_coal(setup) -> None:
    scene, robot, sim = setup
    rng = np.random.default_rng(1)
    # Payload positions around the shelf's top board and front edge: many touch, many do not.
    targets = rng.uniform([0.2, -0.14, 0.1], [0.34, 0.14, 0.22], size=(40, 3))
    res = solve_ik(robot, targets)
    q = res.q[res.success]
    d = robot_clearance(robot, scene, q)  # (B, hulls, obstacles)
    names = robot.hull_names[1:]
    obstacles = [o.name for o in scene.obstacles]
    hits = misses = 0
    for b in range(len(q)):
        sim.set_joints(q[b])
        reported = {(c.robot_part, c.obstacle) for c in sim.contacts()}
        for k, part in enumerate(names):
            for j, obs in enumerate(obstacles):
                if abs(d[b, k, j]) < 1e-4:
                    continue  # grazing: either answer is right
                if d[b, k, j] < 0:
                    assert (part, obs) in reported, (b, part, obs, d[b, k, j])
                    hits += 1
                else:
                    assert (part, obs) not in reported, (b, part, obs, d[b, k, j])
                    misses += 1
    assert hits >= 10 and misses >= 100


def test_track_reaches_goal_within_limits_without_contact(setup) -> None:
    scene, robot, sim = setup
    res = track(sim, _attractor(scene), [0.2, 0.05, 0.12])
    assert res.reached and not res.contacts
    assert np.linalg.norm(res.payload[-1] - scene.goal) <= scene.evaluation.tolerance
    assert np.all(res.joints >= robot.lower) and np.all(res.joints <= robot.upper)
    dq = np.abs(np.diff(res.joints, axis=0))
    assert np.all(dq <= robot.max_speed * res.dt + 1e-12)
    assert res.max_tracking_error < 1e-4
    # The payload stays upright all along and, on this easy path, barely turns (its yaw is free).
    tilt, yaw = tilt_and_yaw(robot.flange(res.joints)[:, :3, :3], robot.payload_rotation)
    assert np.linalg.norm(tilt, axis=1).max() < 1e-4 and np.abs(yaw).max() < 0.01


def test_straight_line_through_the_shelf_is_reported(setup) -> None:
    scene, _robot, sim = setup
    # Without the link guard (which would stop the wrist above the board, and the payload
    # with it), the attractor drives the payload straight down through the top board.
    res = track(sim, _attractor(scene), [0.3, 0.0, 0.25], link_guard=False)
    assert res.collided
    parts = {c.robot_part for c in res.contacts if c.obstacle == "shelf_top"}
    assert "payload" in parts
    # The payload contacts are where the scene's own signed distance says it penetrates.
    steps = sorted({c.step for c in res.contacts if c.robot_part == "payload"})
    assert np.all(scene.min_distance(res.payload[steps]) <= 1e-6)
    clear = np.setdiff1d(np.arange(len(res.payload)), steps)
    assert np.all(scene.min_distance(res.payload[clear]) > -1e-6)  # grazing: either


def test_perturbation_is_applied_and_recovered(setup) -> None:
    scene, _robot, sim = setup
    push = (0.0, 0.03, 0.02)
    pol = avoid(_attractor(scene), scene)
    res = track(sim, pol, [0.2, 0.0, 0.1], perturb_step=10, perturbation=push)
    np.testing.assert_allclose(res.payload[11] - res.payload[10], push, atol=1e-6)
    assert res.reached and not res.contacts
    ref = track(sim, pol, [0.2, 0.0, 0.1])
    assert res.steps > ref.steps  # the push cost time


def test_link_guard_keeps_every_link_off_the_shelf(setup) -> None:
    # The obstacle module guards the payload only: with a plain attractor, the wrist rubs the
    # top board's front edge from these starts unless the tracker's link guard holds it off.
    scene, robot, sim = setup
    pol = avoid(_attractor(scene), scene)
    starts = np.array([[0.271, 0.102, 0.243], [0.255, 0.034, 0.297], [0.267, -0.03, 0.227]])
    bare = track_batch(sim, pol, starts, link_guard=False)
    assert all(any(c.robot_part.startswith("link") for c in cs) for cs in bare.contacts)
    guarded = track_batch(sim, pol, starts, record=True)
    assert not guarded.collided.any() and guarded.reached.all()
    assert guarded.guarded_steps is not None and np.all(guarded.guarded_steps > 0)
    assert guarded.summary()["runs_guarded"] == 3
    # coal agrees: every link keeps about the guard's 2 mm all along.
    assert guarded.joints is not None
    q = guarded.joints[::3].reshape(-1, robot.n_joints)
    d = robot_clearance(robot, scene, q)[:, :-1]  # links only
    assert d.min() > 0.001, d.min()


def test_track_batch_runs_do_not_couple(setup) -> None:
    # Three runs in lockstep give what each gives alone (track = track_batch of one start).
    scene, _robot, sim = setup
    pol = avoid(_attractor(scene), scene)
    starts = np.array([[0.2, 0.05, 0.12], [0.3, 0.0, 0.25], [0.15, -0.1, 0.2]])
    batch = track_batch(sim, pol, starts)
    for b, x0 in enumerate(starts):
        one = track(sim, pol, x0)
        assert batch.steps[b] == one.steps and batch.reached[b] == one.reached
        np.testing.assert_allclose(batch.payload[: one.steps + 1, b], one.payload, atol=1e-9)
        np.testing.assert_allclose(batch.final_joints[b], one.joints[-1], atol=1e-9)
        assert len(batch.contacts[b]) == len(one.contacts)
    # Finished runs stay where they ended.
    b = int(np.argmin(batch.steps))
    np.testing.assert_allclose(batch.payload[-1, b], batch.payload[batch.steps[b], b])
    assert batch.summary()["reached"] == int(batch.reached.sum())


def test_track_batch_reports_contacts_and_per_run_pushes(setup) -> None:
    scene, _robot, sim = setup
    starts = np.array([[0.3, 0.0, 0.25], [0.2, 0.0, 0.1]])
    nominal = track_batch(sim, _attractor(scene), starts, link_guard=False)
    assert nominal.collided.tolist() == [True, False]  # straight down through the top board
    assert nominal.contact_counts().get("payload") == 1
    pushes = np.array([[0.0, 0.03, 0.02], [0.0, -0.03, 0.02]])
    starts = np.array([[0.2, 0.05, 0.12], [0.2, 0.0, 0.1]])
    pushed = track_batch(
        sim, avoid(_attractor(scene), scene), starts, perturbations=pushes, perturb_step=10
    )
    for b in range(2):
        np.testing.assert_allclose(
            pushed.payload[11, b] - pushed.payload[10, b], pushes[b], atol=1e-6
        )
    assert pushed.reached.all() and not pushed.collided.any()
    # A push straight down into the shelf's top board is turned until it lands in free space.
    over = np.array([[0.3, 0.0, 0.21]])
    into = np.array([[0.0, 0.0, -0.04]])  # into the board; turning about z cannot free it
    res = track_batch(
        sim,
        avoid(_attractor(scene), scene),
        over,
        perturbations=into,
        perturb_step=0,
        free_pushes=True,
    )
    assert res.pushes is not None and np.isnan(res.pushes).all()  # not pushed at all
    side = np.array([[0.3, 0.0, 0.21]]), np.array([[0.1, 0.0, 0.0]])  # +x: out of the limits
    res = track_batch(
        sim,
        avoid(_attractor(scene), scene),
        side[0],
        perturbations=side[1],
        perturb_step=0,
        free_pushes=True,
    )
    assert res.pushes is not None and np.all(np.isfinite(res.pushes))
    assert scene.is_free(side[0] + res.pushes)[0]
    np.testing.assert_allclose(np.linalg.norm(res.pushes), 0.1)
    np.testing.assert_allclose(res.pushes, [[0.0, 0.1, 0.0]], atol=1e-12)  # turned by 90°
    with pytest.raises(SimulationError, match="perturbations"):
        track_batch(sim, _attractor(scene), starts, perturbations=np.zeros((3, 3)))
    with pytest.raises(SimulationError, match="reach"):
        track_batch(sim, _attractor(scene), [[0.09, 0.0, 0.07]])


def test_rendering_and_gif(setup, tmp_path) -> None:
    scene, _robot, sim = setup
    res = track(sim, _attractor(scene), [0.2, 0.05, 0.12], steps=20)
    try:
        sim.render()
    except SimulationError as exc:
        pytest.skip(f"no headless OpenGL backend here: {exc}")
    path = tmp_path / "rollout.gif"
    frames = render_rollout(sim, res, path, frames=5, size=None)  # the simulator's own size
    assert len(frames) == 5 and frames[0].shape == (120, 160, 3)
    assert frames[0].std() > 5  # not a blank image
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).max() > 0  # the arm moved
    from PIL import Image

    with Image.open(path) as gif:
        assert gif.n_frames == 5


def test_bad_input() -> None:
    scene = load_scene("shelf")
    robot = meca500()
    with pytest.raises(SimulationError, match="2D"):
        MujocoSimulator(robot, load_scene("hallway"))
    with pytest.raises(SimulationError, match="backend"):
        simulator(robot, scene, backend="gazebo")
    sim = simulator(robot, scene)
    with pytest.raises(SimulationError, match="reach"):
        track(sim, _attractor(scene), [0.09, 0.0, 0.07])
    # Bad settings are SettingsErrors (a LinkGuard built by hand keeps its SimulationError).
    with pytest.raises(SettingsError, match="guard"):
        track(sim, _attractor(scene), [0.2, 0.05, 0.12], guard_gain=1.5)
    with pytest.raises(SettingsError, match="steps"):
        TrackSettings(steps=-1)
    with pytest.raises(SettingsError, match="perturbation"):
        TrackSettings(perturbation=(0.0, 0.1))
    with pytest.raises(SimulationError, match="link guard"):
        LinkGuard(robot, scene, gain=1.5)


def test_pybullet_backend_agrees_with_the_model_and_coal() -> None:
    pytest.importorskip("pybullet")
    scene, robot = load_scene("shelf"), meca500()
    sim = simulator(robot, scene, backend="pybullet", width=160, height=120)
    try:
        rng = np.random.default_rng(2)
        for q in rng.uniform(robot.lower, robot.upper, size=(5, 6)):
            sim.set_joints(q)
            np.testing.assert_allclose(sim.payload_position(), robot.payload_position(q), atol=1e-9)
        targets = rng.uniform([0.2, -0.14, 0.1], [0.34, 0.14, 0.22], size=(25, 3))
        res = solve_ik(robot, targets)
        q = res.q[res.success]
        d = robot_clearance(robot, scene, q)
        names = robot.hull_names[1:]
        obstacles = [o.name for o in scene.obstacles]
        hits = 0
        for b in range(len(q)):
            sim.set_joints(q[b])
            reported = {(c.robot_part, c.obstacle) for c in sim.contacts()}
            for k, part in enumerate(names):
                for j, obs in enumerate(obstacles):
                    if d[b, k, j] < -1e-4:  # every penetration is reported ...
                        assert (part, obs) in reported, (b, part, obs, d[b, k, j])
                        hits += 1
                    if (part, obs) in reported:  # ... and nothing beyond Bullet's 2 mm margin
                        assert d[b, k, j] <= 2.5e-3, (b, part, obs, d[b, k, j])
        assert hits >= 5
        ok = track(sim, _attractor(scene), [0.2, 0.05, 0.12])
        assert ok.reached and not ok.contacts
        bad = track(sim, _attractor(scene), [0.3, 0.0, 0.25], link_guard=False)
        assert any(c.robot_part == "payload" and c.obstacle == "shelf_top" for c in bad.contacts)
        frame = sim.render([(ok.payload[0], "start"), (scene.goal, "goal")])
        assert frame.shape == (120, 160, 3) and frame.std() > 5
    finally:
        sim.close()
