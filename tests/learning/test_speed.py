"""The one default speed profile of both learners."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.errors import SettingsError
from lyapunov_policy.learning.lyapunov.fit import fit_lyapunov
from lyapunov_policy.learning.seds.fit import fit_seds
from lyapunov_policy.learning.speed import SpeedSettings, default_speed
from lyapunov_policy.policy import SpeedProfile
from lyapunov_policy.scene.scene import load_scene


def _line_demos(goal: np.ndarray, speeds: tuple[float, ...] = (0.2, 0.4, 1.0)) -> Demonstrations:
    trajs = []
    for k, sp in enumerate(speeds):
        start = goal + np.array([1.0 + k, 0.5 * k])
        pos = start + np.linspace(0.0, 1.0, 12)[:, None] * (goal - start)
        vel = np.vstack([np.diff(pos, axis=0), np.zeros((1, 2))])
        vel[:-1] *= sp / np.linalg.norm(vel[:-1], axis=1, keepdims=True)
        trajs.append((pos, vel))
    return Demonstrations.from_trajectories(trajs, goal, 0.1)


def test_default_without_a_scene_is_the_90th_percentile_and_5_percent_of_the_extent() -> None:
    d = _line_demos(np.zeros(2))
    sp = default_speed(d)
    speeds = np.linalg.norm(d.velocities, axis=1)
    assert sp.max_speed == pytest.approx(np.percentile(speeds[speeds > 0], 90))
    assert sp.taper_radius == pytest.approx(0.05 * 3.0)  # the x extent 0..3 is the largest side
    assert sp.velocity_limit is None
    assert default_speed(d, max_speed=0.3, taper_radius=0.01) == SpeedProfile(0.3, 0.01, None)


def test_default_with_a_scene_is_the_scenes_profile() -> None:
    scene = load_scene("hallway")
    d = _line_demos(np.asarray(scene.goal, dtype=np.float64))
    assert default_speed(d, scene) == SpeedProfile.for_scene(scene.velocity_limit, scene.scale)


def test_both_learners_use_the_same_profile() -> None:
    d = _line_demos(np.array([0.5, -0.5]))
    lyap = fit_lyapunov(d, epochs=1, hidden=(8,), threads=1, progress=False).policy
    seds = fit_seds(d, components=1, max_iterations=2, progress=False).policy
    assert lyap.speed == seds.speed == default_speed(d)  # type: ignore[attr-defined]
    lyap = fit_lyapunov(d, epochs=1, hidden=(8,), threads=1, progress=False, max_speed=0.7)
    seds_res = fit_seds(d, components=1, max_iterations=2, progress=False, max_speed=0.7)
    assert lyap.policy.speed.max_speed == seds_res.policy.speed.max_speed == 0.7  # type: ignore[attr-defined]


def test_bad_speed_settings_raise() -> None:
    with pytest.raises(SettingsError, match="max_speed"):
        SpeedSettings(max_speed=0.0)
    with pytest.raises(SettingsError, match="taper_radius"):
        SpeedSettings(taper_radius=-1.0)
