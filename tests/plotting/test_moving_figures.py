"""Figures of scenes with moving obstacles: the field at a chosen time and the animation with
the obstacles drawn frame by frame."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from lyapunov_policy.avoidance.modulation import avoid
from lyapunov_policy.evaluation.rollout import rollout
from lyapunov_policy.plotting.animation import animate_rollouts, rollout_frames
from lyapunov_policy.plotting.field import plot_field
from lyapunov_policy.policy import AttractorPolicy, SpeedProfile
from lyapunov_policy.scene.scene import parse_scene
from tests.scenes import block_scene

SLIDER = """
[[obstacles]]
name = "slider"
box = { center = [0.2, 0.2], size = [0.08, 0.08] }
motion = { velocity = [0.25, 0.0] }
"""


def scene_and_policy():
    sc = parse_scene(block_scene(steps=60) + SLIDER, where="slider.toml")
    inner = AttractorPolicy(sc.goal, SpeedProfile.for_scene(sc.velocity_limit, sc.scale))
    return sc, avoid(inner, sc)


def test_field_at_a_time_shows_the_moved_obstacle_and_restores_the_policy():
    sc, policy = scene_and_policy()
    before = policy.obstacle_states
    x = np.array([[0.45, 0.2]])
    ax = plot_field(policy, sc, time=1.0, resolution=24, colorbar=False, legend=False)
    assert "t = 1 s" in ax.get_title()
    patches = [p.get_xy() for p in ax.patches if hasattr(p, "get_xy")]
    slid = [xy for xy in patches if np.allclose(np.mean(xy[:-1], axis=0), [0.45, 0.2], atol=0.01)]
    assert slid, "the obstacle is drawn at its pose at t = 1 s"
    assert policy.obstacle_states is before
    # the streamlines at t = 1 s are those of the modulation relative to the moving box
    policy.set_time(1.0)
    assert np.all(np.isfinite(policy(x)))
    plt.close(ax.figure)


def test_animation_draws_the_moving_obstacle_where_it_is(tmp_path):
    sc, policy = scene_and_policy()
    ro = rollout(policy, sc, np.array([[0.1, 0.5], [0.1, 0.3]]), track_value=False)
    frames = rollout_frames(sc, ro, frames=3, width=200, resolution=20)
    assert len(frames) == 3
    # the slider moves 0.15 m right between the first and last frame: pixels change there
    diff = np.abs(frames[0].astype(int) - frames[-1].astype(int)).sum(axis=2)
    assert diff.sum() > 0
    path = animate_rollouts(sc, ro, tmp_path / "slider.gif", frames=3, width=200)
    assert path.read_bytes()[:4] == b"GIF8"
    path = animate_rollouts(sc, ro, tmp_path / "slider.mp4", frames=3, width=200)
    assert path.read_bytes()[4:8] == b"ftyp"
