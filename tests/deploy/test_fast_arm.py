"""The compiled arm cycle equals the library's (deploy/fast_ik.py, fast_guard.py, fast_arm.py).

Twins: :class:`FastIK` against ``solve_ik`` in the tracker's settings, :class:`FastGuard`
against ``LinkGuard``, :class:`ArmControlCycle` compiled against ``compiled=False`` along
tracked runs; all at 1e-9 (rad) on the states a tracked arm meets.
"""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy.arm.guard import LinkGuard
from lyapunov_policy.arm.ik import IKSettings, dls_step, ik_errors, solve_ik
from lyapunov_policy.arm.meca500 import meca500
from lyapunov_policy.arm.robot import RobotModel
from lyapunov_policy.arm.starts import reachable_starts
from lyapunov_policy.arm.tracker import TrackSettings
from lyapunov_policy.avoidance.modulation import avoid
from lyapunov_policy.deploy.fast_arm import ArmControlCycle
from lyapunov_policy.deploy.fast_guard import FastGuard
from lyapunov_policy.deploy.fast_ik import FastIK
from lyapunov_policy.deploy.fast_jit import HAVE_NUMBA
from lyapunov_policy.errors import ExportError, RobotError
from lyapunov_policy.scene.scene import Scene, load_scene
from tests.deploy.test_fast import network_policy

pytestmark = pytest.mark.skipif(not HAVE_NUMBA, reason="numba is not installed")

TOL = 1e-9  # rad: the compiled twins against the library, float64


def ik_settings(iterations: int) -> IKSettings:
    return IKSettings(damping=1e-3, iterations=iterations, tolerance=1e-9)


#: The tracker's IK step (TrackSettings defaults, as ArmControlCycle builds it).
TRACK_IK = ik_settings(4)


@pytest.fixture(scope="module")
def shelf() -> tuple[Scene, RobotModel]:
    return load_scene("shelf"), meca500()


@pytest.fixture(scope="module")
def starts(shelf: tuple[Scene, RobotModel]) -> tuple[np.ndarray, np.ndarray]:
    scene, robot = shelf
    x, q = reachable_starts(scene, robot, step=0.036)  # a coarse copy of the start grid
    assert len(x) > 100
    return x, q


def test_ik_equals_solve_ik(
    shelf: tuple[Scene, RobotModel], starts: tuple[np.ndarray, np.ndarray]
) -> None:
    _, robot = shelf
    x, q = starts
    rng = np.random.default_rng(0)
    ik = FastIK(robot, TRACK_IK)
    # warm starts near the start configurations, targets a few mm (a tracking step) away; half
    # of them with a joint at a limit, so that clamping locks it
    q0 = robot.clip(q + rng.normal(0.0, 0.05, q.shape))
    pinned = np.arange(len(q0)) % 2 == 0
    joint = rng.integers(0, robot.n_joints, len(q0))
    at_upper = rng.random(len(q0)) < 0.5
    rows = np.flatnonzero(pinned)
    q0[rows, joint[rows]] = np.where(
        at_upper[rows], robot.upper[joint[rows]], robot.lower[joint[rows]]
    )
    target = x + rng.normal(0.0, 0.003, x.shape)
    s = IKSettings(damping=1e-3, iterations=4, tolerance=1e-9, free_yaw=True)
    step = dls_step(robot, q0, ik_errors(robot, q0, target, True, True), s)
    locked = ((q0 <= robot.lower + 1e-9) & (step < 0)) | ((q0 >= robot.upper - 1e-9) & (step > 0))
    assert locked.any(axis=1).sum() > 20  # the re-solve with locked joints is exercised
    ref = solve_ik(robot, target, q0=q0, settings=TRACK_IK)
    err = max(float(np.abs(ik(target[i], q0[i]) - ref.q[i]).max()) for i in range(len(x)))
    assert err <= TOL


def test_ik_iterations_and_convergence(shelf: tuple[Scene, RobotModel]) -> None:
    """A target the warm start already meets stops at once, as solve_ik does."""
    _, robot = shelf
    q0 = solve_ik(robot, [0.25, 0.02, 0.2], settings=IKSettings()).q[0]
    p = robot.payload_position(q0)
    ik = FastIK(robot, ik_settings(50))
    ref = solve_ik(robot, p[None], q0=q0[None], settings=ik_settings(50))
    assert np.abs(ik(p, q0) - ref.q[0]).max() <= TOL
    assert ik.iterations == ref.iterations < 50


def near_shelf(robot: RobotModel, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Joints (count, n) that put the payload in and around the shelf's compartment, jittered,
    and joint steps (count, n) up to the joint speeds over 10 ms."""
    rng = np.random.default_rng(seed)
    x = rng.uniform([0.2, -0.1, 0.07], [0.36, 0.1, 0.24], (count, 3))
    q = solve_ik(robot, x, settings=IKSettings()).q
    q = robot.clip(q + rng.normal(0.0, 0.05, q.shape))
    dq = rng.uniform(-1.0, 1.0, q.shape) * robot.max_speed * 0.01
    return q, dq


def test_guard_equals_link_guard(shelf: tuple[Scene, RobotModel]) -> None:
    scene, robot = shelf
    lg = LinkGuard(robot, scene)
    fg = FastGuard(lg)
    q, dq = near_shelf(robot, 300, seed=3)
    k = robot.n_joints
    exact = lg.clearance.exact(q)[:, :k][:, :, lg.keep]  # (B, n, J) coal, every pair
    clear = exact.min(axis=(1, 2)) >= 0.0
    changed = sent = asked = 0
    for i in range(len(q)):
        ref, ref_changed = lg(q[i : i + 1], dq[i : i + 1])
        tf = robot.forward_kinematics(q[i : i + 1])
        asked += int(lg._near(q[i : i + 1], tf).sum())  # pairs the library sends to coal
        got, got_changed = fg(q[i], dq[i])
        sent += fg.coal_pairs
        # the screen is conservative: every pair within the activation distance reaches coal
        assert np.all(fg.cand[exact[i] < lg.activation])
        assert got_changed == bool(ref_changed[0])
        changed += got_changed
        err = float(np.abs(got - ref[0]).max())
        # a link deep inside an obstacle: coal's EPA and the near-singular projection of many
        # pairs amplify the last bit of the frames, so only there the twins part at ~1e-8
        assert err <= (TOL if clear[i] else 1e-6), (i, err)
    assert changed > 50 and clear.sum() > 150
    # the screen is tight: about only the pairs within the activation distance reach coal
    within = int((exact < lg.activation).sum())
    assert within <= sent <= min(asked, 1.02 * within)


def test_guard_without_obstacles_near(shelf: tuple[Scene, RobotModel]) -> None:
    """The arm high above the shelf: no pair reaches coal and the step passes unchanged."""
    scene, robot = shelf
    fg = FastGuard(LinkGuard(robot, scene))
    q = solve_ik(robot, [0.2, 0.0, 0.28], settings=IKSettings()).q[0]
    dq = np.full(robot.n_joints, 0.01)
    got, changed = fg(q, dq)
    assert not changed and fg.coal_pairs == 0 and np.array_equal(got, dq)


def test_cycle_equals_library_cycle(
    shelf: tuple[Scene, RobotModel], starts: tuple[np.ndarray, np.ndarray]
) -> None:
    scene, robot = shelf
    mp = avoid(network_policy(scene), scene)
    base = ArmControlCycle(robot, scene, mp, compiled=False)
    fast = ArmControlCycle(robot, scene, mp)
    assert fast.fast_ik is not None and fast.fast_guard is not None
    assert base.fast_ik is None and base.fast_guard is None
    x, q0 = starts
    over = np.flatnonzero(x[:, 0] >= 0.25)  # starts above the shelf: the links come close
    guarded = coal = steps = 0
    for i in over[np.linspace(0, len(over) - 1, 3).astype(int)]:
        p, q = x[i], q0[i]
        for _ in range(100):
            want = base(p, q)
            got = fast(p, q)
            assert np.abs(got - want).max() <= TOL
            assert fast.guarded == base.guarded
            assert np.abs(fast.last_velocity - base.last_velocity).max() <= 1e-12
            guarded += fast.guarded
            coal += fast.fast_guard.coal_pairs > 0
            steps += 1
            q = want
            p = robot.payload_position(q)
    assert steps == 300 and guarded > 10 and coal > guarded


def test_payload_position(
    shelf: tuple[Scene, RobotModel], starts: tuple[np.ndarray, np.ndarray]
) -> None:
    scene, robot = shelf
    cycle = ArmControlCycle(robot, scene, avoid(network_policy(scene), scene))
    _, q = starts
    got = np.array([cycle.payload_position(qi) for qi in q])
    assert np.abs(got - robot.payload_position(q)).max() <= 1e-15


def test_cycle_without_guard_and_bad_joints(shelf: tuple[Scene, RobotModel]) -> None:
    scene, robot = shelf
    mp = avoid(network_policy(scene), scene)
    s = TrackSettings(link_guard=False)
    base = ArmControlCycle(robot, scene, mp, s, compiled=False)
    fast = ArmControlCycle(robot, scene, mp, s)
    assert fast.fast_guard is None
    q = solve_ik(robot, [0.25, 0.0, 0.2], settings=IKSettings()).q[0]
    p = robot.payload_position(q)
    assert np.abs(fast(p, q) - base(p, q)).max() <= TOL
    with pytest.raises(RobotError, match="NaN"):
        fast(p, np.full(robot.n_joints, np.nan))  # the library's error, not a silent NaN


def test_cycle_with_a_held_yaw_takes_solve_ik(shelf: tuple[Scene, RobotModel]) -> None:
    """A box payload holds its yaw: FastIK does not cover that mode, the cycle uses solve_ik
    (and the compiled guard) and still equals the library's."""
    scene, _ = shelf
    robot = meca500(payload_shape="box")
    mp = avoid(network_policy(scene), scene)
    base = ArmControlCycle(robot, scene, mp, compiled=False)
    fast = ArmControlCycle(robot, scene, mp)
    assert fast.fast_ik is None and fast.fast_guard is not None
    q = solve_ik(robot, [0.27, 0.0, 0.2], settings=IKSettings()).q[0]
    p = robot.payload_position(q)
    for _ in range(20):
        want = base(p, q)
        assert np.abs(fast(p, q) - want).max() <= TOL
        q = want
        p = robot.payload_position(q)


@pytest.mark.parametrize("ik", ["mink", "pink"])
def test_cycle_refuses_other_ik_back_ends(shelf: tuple[Scene, RobotModel], ik: str) -> None:
    """The compiled cycle runs the builtin IK law only: another back end is refused by name
    rather than silently ignored."""
    scene, robot = shelf
    with pytest.raises(ExportError, match=f"ik = '{ik}'.*builtin"):
        ArmControlCycle(robot, scene, avoid(network_policy(scene), scene), TrackSettings(ik=ik))
