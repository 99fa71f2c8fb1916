"""Joint-space trajectory optimization for the Meca500 on the shelf: feasibility, the link
clearance constraints (a planted case where only a link would collide), storage, and the speed
machinery checked against its references: assembled block derivatives against CasADi's AD and
finite differences, the screened verification against coal at every sample, the clearance lower
bounds against coal, the batched IK lift against point-by-point IK."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from lyapunov_policy import SceneError, load_demonstrations, load_scene, parse_scene
from lyapunov_policy.arm.ik import solve_ik
from lyapunov_policy.arm.meca500 import meca500
from lyapunov_policy.arm.trajopt import (
    ArmPlanner,
    arm_demonstrations,
    arm_trajopt_settings,
    save_arm_demonstrations,
)
from lyapunov_policy.demos.trajopt import StartError, TrajOptError
from lyapunov_policy.errors import SettingsError

N = 20  # via points: small problems keep the tests fast
# A small lamp that link 3 (the elbow) sweeps through on the payload-only path from START.
LAMP = """
[[obstacles]]
name = "lamp"
box = { center = [0.16, -0.02, 0.29], size = [0.02, 0.02, 0.02] }
"""
START = np.array([0.2, -0.1, 0.28])


@pytest.fixture(scope="module")
def planner() -> ArmPlanner:
    return ArmPlanner(load_scene("shelf"), meca500(), arm_trajopt_settings(via_points=N))


@pytest.fixture(scope="module")
def lamp_planner() -> ArmPlanner:
    # The optimized payload path is the guess that drives the elbow into the lamp.
    scene = parse_scene(load_scene("shelf").source + LAMP, "shelf+lamp")
    settings = arm_trajopt_settings(via_points=N, guesses=("trajopt",))
    return ArmPlanner(scene, meca500(), settings)


def _coal_verification(planner, joints):
    """Brute force: coal for every pair at the samples verify() uses, (min, close pairs)."""
    m = planner.settings.verify_samples + 1
    t = np.arange(m) / m
    steps = np.diff(joints, axis=0)
    dense = (joints[:-1, None, :] + t[None, :, None] * steps[:, None, :]).reshape(-1, 6)
    dense = np.vstack([dense, joints[-1]])
    d = planner.clearance(dense)
    seg = np.minimum(np.arange(len(dense)) // m, len(joints) - 2)
    bad = np.nonzero(d < planner.scene.safety_distance - 1e-6)
    close = {(int(seg[i]), int(k), int(j)) for i, k, j in zip(*bad, strict=True)}
    return float(d.min()), tuple(sorted(close))


def _sim_contacts(scene, robot, joints, samples=3):
    from lyapunov_policy.arm.sim import MujocoSimulator

    sim = MujocoSimulator(robot, scene)
    t = np.linspace(0.0, 1.0, samples + 1)[:-1]
    found = set()
    for a, b in itertools.pairwise(joints):
        for ti in t:
            sim.set_joints(robot.clip(a + ti * (b - a)))
            found |= {(c.robot_part, c.obstacle) for c in sim.contacts()}
    return found


def test_plans_reach_the_goal_within_limits(planner, tmp_path) -> None:
    scene, robot = planner.scene, planner.robot
    starts = [START, np.array([0.3, 0.06, 0.26])]
    results = [planner.plan(x) for x in starts]
    for x, res in zip(starts, results, strict=True):
        assert res.success, (res.status, res.verification.message)
        q = res.joints
        assert q.shape == (N + 1, 6)
        np.testing.assert_allclose(res.positions, robot.payload_position(q), atol=1e-12)
        np.testing.assert_allclose(res.positions[0], x, atol=1e-6)
        np.testing.assert_allclose(res.positions[-1], scene.goal, atol=1e-5)
        assert np.all(q >= robot.lower - 1e-9) and np.all(q <= robot.upper + 1e-9)
        assert np.all(np.abs(res.joint_velocities) <= robot.max_speed * (1 + 1e-6))
        rot = robot.flange(q)[:, :3, :3]
        np.testing.assert_allclose(rot, np.broadcast_to(np.eye(3), rot.shape), atol=1e-4)
        np.testing.assert_allclose(res.velocities[:-1], np.diff(res.positions, axis=0) / res.dt)
        # Every link and the payload keep d_safe (coal, via points and sub-samples).
        assert res.verification.min_distance >= scene.safety_distance - 1e-6
    # MuJoCo's own collision detection agrees: no contact anywhere along the first plan.
    assert _sim_contacts(scene, robot, results[0].joints) == set()
    demos, joints = arm_demonstrations(results, scene, robot)
    assert demos.n_trajectories == 2 and joints.shape == (2 * (N + 1), 6)
    assert demos.metadata["robot"] == "meca500" and demos.metadata["failed_starts"] == []
    path = save_arm_demonstrations(tmp_path / "shelf.npz", demos, joints)
    loaded = load_demonstrations(path)
    np.testing.assert_array_equal(loaded.positions, demos.positions)
    with np.load(path) as f:
        np.testing.assert_array_equal(f["joints"], joints)


def test_link_clearance_is_enforced_where_only_a_link_would_collide(lamp_planner) -> None:
    planner = lamp_planner
    scene, robot = planner.scene, planner.robot
    lamp = len(scene.obstacles) - 1
    init = planner.initial_guess(START)
    assert init is not None
    guess = init[0]
    d_guess = planner.clearance(guess)[:, :, lamp]  # (N+1, hulls)
    # The payload-only path is clear for the payload but drives the elbow into the lamp.
    assert d_guess[:, -1].min() > scene.safety_distance
    assert d_guess.min() < 0.0
    assert ("link3", "lamp") in _sim_contacts(scene, robot, guess)
    res = planner.plan(START)
    assert res.success, (res.status, res.verification.message)
    assert planner.clearance(res.joints).min() >= scene.safety_distance - 1e-6
    assert _sim_contacts(scene, robot, res.joints) == set()


def test_bad_input(planner) -> None:
    with pytest.raises(SceneError, match="3D"):
        ArmPlanner(load_scene("hallway"), meca500())
    with pytest.raises(StartError, match="reach"):
        planner.plan([0.09, 0.0, 0.07])
    with pytest.raises(StartError):
        planner.plan([0.3, 0.0, 0.17])  # inside the top board
    with pytest.raises(SettingsError, match="unknown"):
        arm_trajopt_settings(via_point=3)
    with pytest.raises(SettingsError, match="max_rounds"):
        arm_trajopt_settings(max_rounds=0)
    with pytest.raises(SettingsError, match="sweep_margin"):
        arm_trajopt_settings(sweep_margin=-1e-3)
    with pytest.raises(SceneError, match="joints"):
        save_arm_demonstrations("unused.npz", _tiny_demos(), np.zeros((3, 6)))


def _tiny_demos():
    from lyapunov_policy import Demonstrations

    p = np.array([[0.2, 0.0, 0.2], [0.3, 0.0, 0.1]])
    return Demonstrations.from_trajectories([(p, np.zeros_like(p))], p[-1], 0.1)


def test_parallel_collection_matches_serial() -> None:
    from lyapunov_policy.arm.collect import collect_arm

    scene, robot = load_scene("shelf"), meca500()
    starts = np.array([[0.14, 0.14, 0.2], [0.22, 0.06, 0.22]])
    serial = collect_arm(scene, robot, starts, workers=1, via_points=10)
    parallel = collect_arm(scene, robot, starts, workers=2, via_points=10)
    assert serial.n_success == parallel.n_success == 2
    assert serial.demonstrations is not None and parallel.demonstrations is not None
    np.testing.assert_allclose(
        parallel.demonstrations.positions, serial.demonstrations.positions, atol=1e-9
    )
    np.testing.assert_allclose(parallel.joints, serial.joints, atol=1e-9)


def test_screened_verification_equals_coal_at_every_sample(lamp_planner) -> None:
    # Coal runs only where the cheap lower bound cannot clear a pair; the verdict, the close
    # pairs and the smallest distance must still be those of coal at every sample.
    planner = lamp_planner
    init = planner.initial_guess(START)
    assert init is not None
    guess, dt = init
    res = planner.plan(START)
    assert res.success
    for joints in (guess, res.joints):  # a planted collision (the elbow in the lamp), a plan
        v = planner.verify(joints, dt)
        d_min, close = _coal_verification(planner, joints)
        assert v.min_distance == pytest.approx(d_min, abs=1e-12)
        assert v.close_pairs == close
    lamp = len(planner.scene.obstacles) - 1
    bad = planner.verify(guess, dt)
    assert not bad.ok and bad.min_distance < 0.0
    assert any(k == planner.hull_names.index("link3") and j == lamp for _, k, j in bad.close_pairs)
    assert planner.verify(res.joints, dt).ok


def test_lower_bounds_never_exceed_coal(planner) -> None:
    robot, scene = planner.robot, planner.scene
    rng = np.random.default_rng(3)
    res = planner.plan(START)
    q = np.vstack([rng.uniform(robot.lower, robot.upper, (40, 6)), res.joints])
    _, verts, rot = planner.hull_clearance.placements(q)
    lb = planner.hull_clearance.lower_bounds(verts, rot)
    exact = planner.clearance(q)
    counted = np.isfinite(exact)
    assert np.array_equal(np.isfinite(lb), counted)
    assert (exact[counted] < 0).any()  # penetrating pairs are covered too
    assert np.all(lb[counted] <= exact[counted] + 1e-9)
    # Face to face (the payload d_safe above the top board, held level): the bound is exact.
    top = [o.name for o in scene.obstacles].index("shelf_top")
    ik = solve_ik(robot, [0.31, 0.0, 0.175 + 0.015 + scene.safety_distance])
    assert ik.success[0]
    _, verts, rot = planner.hull_clearance.placements(ik.q)
    k = planner.hull_names.index("payload")
    d = planner.clearance(ik.q)[0, k, top]
    assert d == pytest.approx(scene.safety_distance, abs=1e-6)
    assert planner.hull_clearance.lower_bounds(verts, rot)[0, k, top] == pytest.approx(d, abs=1e-9)


def test_assembled_derivatives_match_casadi_ad_and_finite_differences(planner) -> None:
    import casadi as ca

    init = planner.initial_guess(START)
    assert init is not None
    guess, dt = init
    d = planner.clearance(guess)
    near = np.nonzero(np.minimum(d[:-1], d[1:]) < planner.scene.safety_distance + 0.03)
    pairs = sorted({(int(a), int(b), int(c)) for a, b, c in zip(*near, strict=True)})
    assert len({k for _, k, _ in pairs}) >= 2  # several hulls: several block kinds
    nlp = planner._nlp(guess, dt, pairs, planner._plane_guesses(guess, pairs))
    x, p, f, g = (nlp.problem[key] for key in ("x", "p", "f", "g"))
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.shape[0])
    lagrangian = lam_f * f + ca.dot(lam_g, g)
    ref = ca.Function(
        "ref",
        [x, p, lam_f, lam_g],
        [ca.gradient(f, x), ca.jacobian(g, x), ca.triu(ca.hessian(lagrangian, x)[0])],
    ).expand()
    rng = np.random.default_rng(0)
    w = nlp.x0 + 1e-2 * rng.standard_normal(nlp.x0.shape)
    lf, lg = 0.7, rng.standard_normal(g.shape[0])
    grad_ref, jac_ref, hess_ref = (np.array(v) for v in ref(w, nlp.p, lf, lg))
    f_val, grad = nlp.derivatives["grad_f"](w, nlp.p)
    g_val, jac = nlp.derivatives["jac_g"](w, nlp.p)
    hess = nlp.derivatives["hess_lag"](w, nlp.p, lf, lg)
    assert hess.sparsity().is_triu()
    np.testing.assert_allclose(np.array(grad).ravel(), grad_ref.ravel(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.array(jac), jac_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.array(hess), hess_ref, rtol=1e-10, atol=1e-10)
    # Central differences (float64) of g and of the Lagrangian's gradient along a direction.
    fg = ca.Function("fg", [x, p], [f, g])
    assert float(f_val) == pytest.approx(float(fg(w, nlp.p)[0]), rel=1e-14)
    step, eps = rng.standard_normal(w.shape), 1e-6
    g_plus, g_minus = (np.array(fg(w + s * eps * step, nlp.p)[1]).ravel() for s in (1, -1))
    fd = (g_plus - g_minus) / (2 * eps)
    np.testing.assert_allclose(np.array(jac) @ step, fd, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(np.array(g_val).ravel(), np.array(fg(w, nlp.p)[1]).ravel())
    full = np.array(hess)
    full = full + np.triu(full, 1).T
    grad_l = ca.Function("gl", [x, p, lam_f, lam_g], [ca.gradient(lagrangian, x)]).expand()
    gl_plus, gl_minus = (
        np.array(grad_l(w + s * eps * step, nlp.p, lf, lg)).ravel() for s in (1, -1)
    )
    np.testing.assert_allclose(full @ step, (gl_plus - gl_minus) / (2 * eps), rtol=1e-4, atol=1e-6)


def test_reused_blocks_and_casadi_reference_give_the_same_plan(planner) -> None:
    start = np.array([0.3, 0.06, 0.26])
    reused = planner.plan(start)  # this planner's blocks already served other solves
    scene, robot = planner.scene, planner.robot
    fresh = ArmPlanner(scene, robot, arm_trajopt_settings(via_points=N)).plan(start)
    ref_planner = ArmPlanner(scene, robot, arm_trajopt_settings(via_points=N, derivatives="casadi"))
    ref = ref_planner.plan(start)
    assert reused.success and fresh.success and ref.success
    np.testing.assert_allclose(reused.joints, fresh.joints, atol=1e-12)
    np.testing.assert_allclose(ref.joints, fresh.joints, atol=1e-6)
    assert ref.pairs == fresh.pairs and ref.rounds == fresh.rounds
    with pytest.raises(SettingsError, match="derivatives"):
        ArmPlanner(scene, robot, arm_trajopt_settings(derivatives="finite"))
    with pytest.raises(SettingsError, match="guesses"):
        ArmPlanner(scene, robot, arm_trajopt_settings(guesses=("straight",)))
    with pytest.raises(SettingsError, match="guesses"):
        ArmPlanner(scene, robot, arm_trajopt_settings(guesses=()))
    with pytest.raises(TrajOptError, match="guess"):
        planner.payload_path(START, guess="straight")  # not a setting: the planner's error


def test_batched_ik_lift_matches_sequential_and_falls_back(planner, monkeypatch) -> None:
    import lyapunov_policy.arm.trajopt as at

    robot = planner.robot
    init = planner.initial_guess(START)
    assert init is not None
    batched = init[0]
    found = planner.payload_path(START)
    assert found is not None
    path = found[0]
    assert path.shape == (N + 1, 3)
    seq = [solve_ik(robot, path[0], free_yaw=False).q[0]]  # the optimizer holds the yaw
    for p in path[1:]:
        seq.append(solve_ik(robot, p, q0=seq[-1], free_yaw=False).q[0])
    np.testing.assert_allclose(batched, np.array(seq), atol=1e-4)
    np.testing.assert_allclose(robot.payload_position(batched), path, atol=1e-6)
    # A batch that does not solve every point falls back to one point after the other.
    calls = []

    def failing_batches(robot_, target, q0=None, settings=None):
        res = solve_ik(robot_, target, q0=q0, settings=settings)
        calls.append(len(res.q))
        if len(res.q) > 1:
            return dataclasses.replace(res, success=np.zeros(len(res.q), dtype=bool))
        return res

    monkeypatch.setattr(at, "solve_ik", failing_batches)
    fallback = planner.initial_guess(START)
    assert fallback is not None
    assert calls.count(1) == N + 1 and calls.count(N) == 1
    np.testing.assert_allclose(fallback[0], np.array(seq), atol=1e-12)


def test_a_failed_grid_guess_falls_back_to_the_optimized_payload_path() -> None:
    # A bigger lamp, 10 via points: from the grid path's guess no verified plan comes out,
    # from the optimized payload path one does.
    lamp = LAMP.replace("[0.02, 0.02, 0.02]", "[0.025, 0.025, 0.025]")
    scene, robot = parse_scene(load_scene("shelf").source + lamp, "shelf+lamp"), meca500()
    settings = arm_trajopt_settings(via_points=10, guesses=("grid",))
    grid_only = ArmPlanner(scene, robot, settings).plan(START)
    both = ArmPlanner(scene, robot, arm_trajopt_settings(via_points=10)).plan(START)
    assert not grid_only.success and grid_only.info["guess"] == "grid"
    assert both.success and both.info["guess"] == "trajopt"
    assert both.rounds > grid_only.rounds >= 1  # the grid attempt's solves count too
