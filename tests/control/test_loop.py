"""The control loop with the dry-run robot: reaching, logs, deadlines, the zero-velocity exit."""

from __future__ import annotations

import time

import numpy as np
import pytest

from lyapunov_policy.control.loop import run_policy
from lyapunov_policy.control.robot import DryRunRobot
from lyapunov_policy.control.supervisor import StopReason, SupervisorSettings
from lyapunov_policy.errors import SettingsError
from tests.control.conftest import start_joints

START = (0.2, 0.05, 0.25)


def test_dry_run_reaches_the_goal_and_logs(shelf, arm, policy, tmp_path):
    q0 = start_joints(arm, START)
    log = tmp_path / "run.csv"
    res = run_policy(
        policy, shelf, arm, rate_hz=100, duration_s=5, dry_run=True, start=q0,
        log_path=str(log), realtime=False,
    )  # fmt: skip
    assert res.status == "reached" and res.stop is None and res.dry_run
    assert res.distance_to(res.payload[-1]) <= shelf.evaluation.tolerance
    assert res.min_clearance > 0.0
    assert np.all(np.abs(res.dq_cmd) <= arm.max_speed + 1e-9)
    assert np.allclose(res.q[0], q0)
    data = np.load(tmp_path / "run.npz")
    assert data["q"].shape == (res.cycles, 6) and str(data["status"]) == "reached"
    lines = log.read_text().splitlines()
    assert len(lines) == res.cycles + 1 and lines[0].startswith("t,lateness,q1")
    assert not list(tmp_path.glob(".*"))  # no temporary files left behind


def test_realtime_loop_keeps_its_deadlines_and_reports_jitter(shelf, arm, policy):
    q0 = start_joints(arm, START)
    t = time.perf_counter()
    res = run_policy(policy, shelf, arm, rate_hz=50, duration_s=0.4, dry_run=True, start=q0)
    wall = time.perf_counter() - t
    assert res.realtime and res.status in ("duration", "reached")
    assert wall >= 0.9 * res.t[-1]  # it slept: loop time is wall time
    jitter = res.jitter()
    assert 0.0 <= jitter["p50"] <= jitter["p99"] <= jitter["max"]
    assert abs(res.achieved_rate() - 50.0) < 5.0 or res.missed_deadlines > 0


def test_a_rate_the_machine_cannot_hold_stops_the_run(shelf, arm, policy):
    q0 = start_joints(arm, START)

    def slow(k, t):
        time.sleep(0.004)  # every cycle overruns a 1 ms period

    res = run_policy(
        policy, shelf, DryRunRobot(arm, q0), rate_hz=1000, duration_s=1.0, on_cycle=slow,
        supervisor=SupervisorSettings(missed_deadline_budget=3),
    )  # fmt: skip
    assert res.stop is not None and res.stop.reason is StopReason.MISSED_DEADLINES
    assert res.missed_deadlines > 3 and "cannot hold" in res.stop.message


@pytest.mark.parametrize("rate", [0.5, 2000.0])
def test_bad_rates_raise(shelf, arm, policy, rate):
    with pytest.raises(SettingsError, match="rate_hz"):
        run_policy(policy, shelf, arm, rate_hz=rate, dry_run=True)


def test_compiled_control_law_equals_the_plain_one() -> None:
    """The loop runs its law through deploy.fast_arm where Numba is; same commands to 1e-9."""
    import pytest

    from lyapunov_policy.arm.meca500 import meca500
    from lyapunov_policy.avoidance.modulation import avoid
    from lyapunov_policy.control.loop import Controller, LoopSettings
    from lyapunov_policy.deploy.fast_jit import HAVE_NUMBA
    from lyapunov_policy.scene.scene import load_scene
    from tests.control.conftest import start_joints
    from tests.deploy.test_fast import network_policy

    if not HAVE_NUMBA:
        pytest.skip("numba is not installed: the loop runs the plain law only")
    scene, arm = load_scene("shelf"), meca500()
    policy = avoid(network_policy(scene), scene)
    plain = Controller(policy, scene, arm, 0.01, LoopSettings(compiled=False))
    fast = Controller(policy, scene, arm, 0.01, LoopSettings())
    assert plain.cycle is None and fast.cycle is not None
    q = start_joints(arm, (0.25, 0.05, 0.25))
    for _ in range(60):
        p0, dq0, v0 = plain(q)
        p1, dq1, v1 = fast(q)
        assert np.abs(p1 - p0).max() < 1e-12 and abs(v1 - v0) < 1e-9 * max(1.0, abs(v0))
        assert np.abs(dq1 - dq0).max() * 0.01 < 1e-9  # rad per cycle
        q = q + dq0 * 0.01
