"""The consumers of an ellipse obstacle: modulated rollouts stay clear of the exact ellipse
(moving ellipse too), the B = 1 modulation path equals the batched one, and the control step
falls back to the library's exact path."""

from __future__ import annotations

import numpy as np

from lyapunov_policy import parse_scene
from lyapunov_policy.avoidance.modulation import avoid
from lyapunov_policy.deploy.fast import ControlStep
from lyapunov_policy.evaluation.rollout import rollout
from lyapunov_policy.policy.attractor import AttractorPolicy
from lyapunov_policy.policy.speed import SpeedProfile

SCENE = """
dimension = 2
goal = [0.9, 0.1]
lower = [0.0, 0.0]
upper = [1.0, 1.0]
velocity_limit = 0.5
safety_distance = 0.02
[robot]
box = { center = [0.0, 0.0], size = [0.05, 0.04], angle = 0.2 }
[[obstacles]]
name = "egg"
ellipse = { center = [0.5, 0.5], semi_axes = [0.25, 0.08], angle = -0.6 }
MOTION
[evaluation]
steps = 300
"""


def _policy(scene):  # type: ignore[no-untyped-def]
    speed = SpeedProfile.for_scene(scene.velocity_limit, scene.scale)
    return avoid(AttractorPolicy(scene.goal, speed), scene)


def test_modulated_rollouts_pass_the_ellipse_and_the_single_path_matches() -> None:
    scene = parse_scene(SCENE.replace("MOTION", ""))
    policy = _policy(scene)
    starts = np.array([[0.2, 0.8], [0.1, 0.6], [0.45, 0.9]])
    result = rollout(policy, scene, starts)
    x = result.positions.reshape(-1, 2)
    x = x[np.all(np.isfinite(x), axis=1)]
    sd = scene.clearance(x)[0]
    assert sd.min() > 0.0 and not result.collided().any()  # the exact ellipse, never touched
    pts = np.random.default_rng(0).uniform(0.2, 0.8, (30, 2))
    pts = pts[scene.clearance(pts)[0][:, 0] > 0.005]
    batch = policy(pts)
    for p, v in zip(pts, batch, strict=True):
        np.testing.assert_allclose(policy(p[None])[0], v, atol=1e-12)
    step = ControlStep(policy)
    assert not step.compiled
    np.testing.assert_allclose(step(pts[0]), batch[0], atol=1e-12)


def test_a_moving_ellipse_is_avoided() -> None:
    motion = "motion = { velocity = [0.0, -0.05], angular_velocity = 0.5 }"
    scene = parse_scene(SCENE.replace("MOTION", motion))
    result = rollout(_policy(scene), scene, np.array([[0.2, 0.8]]), steps=200)
    assert not result.collided().any()
    assert result.min_distance.min() > 0.0
