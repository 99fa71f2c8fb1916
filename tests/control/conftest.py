"""Shared fixtures of the control tests: the shelf scene, the Meca500 model, a cheap policy."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy.arm.ik import IKSettings, solve_ik
from lyapunov_policy.arm.meca500 import meca500
from lyapunov_policy.avoidance.modulation import avoid
from lyapunov_policy.policy import AttractorPolicy, SpeedProfile
from lyapunov_policy.scene.scene import load_scene


@pytest.fixture(scope="session")
def shelf():
    return load_scene("shelf")


@pytest.fixture(scope="session")
def arm():
    return meca500()


@pytest.fixture(scope="session")
def policy(shelf):
    """A stable policy on the shelf: straight to the goal, modulated around the boards."""
    nominal = AttractorPolicy(shelf.goal, SpeedProfile.for_scene(shelf.velocity_limit, shelf.scale))
    return avoid(nominal, shelf)


def start_joints(arm, x):
    """Joints (n,) that put the payload at x (3,) with its held orientation."""
    res = solve_ik(arm, np.asarray(x, dtype=np.float64)[None], settings=IKSettings(free_yaw=False))
    assert res.success[0], f"start {x} out of reach"
    return res.q[0]
