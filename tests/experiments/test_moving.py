"""The moving-obstacle experiment: the static part, speed variants and the comparison."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lyapunov_policy.errors import SceneError
from lyapunov_policy.experiments.moving import (
    MovingSettings,
    compare,
    obstacle_speed,
    render_moving_report,
    static_part,
    with_speed,
)
from lyapunov_policy.policy import AttractorPolicy, SpeedProfile
from lyapunov_policy.scene.scene import load_scene, parse_scene
from tests.scenes import block_scene

TWIST = """
[[obstacles]]
name = "cart"
box = { center = [0.5, 0.2], size = [0.06, 0.06] }
motion = { velocity = [0.0, 0.05], angular_velocity = 0.0 }
"""


def test_static_part_and_speed_variants():
    sc = load_scene("hallway_moving")
    static = static_part(sc)
    assert not static.moving
    assert [o.name for o in static.obstacles] == [o.name for o in load_scene("hallway").obstacles]
    assert obstacle_speed(sc) == pytest.approx(0.25)
    fast = with_speed(sc, 0.5)
    assert obstacle_speed(fast) == pytest.approx(0.5)
    for t in (0.0, 0.1, 0.3):  # the same poses, twice as fast
        np.testing.assert_allclose(
            fast.obstacle_states(t / 2).pivots, sc.obstacle_states(t).pivots, atol=1e-12
        )
    twist = parse_scene(block_scene() + TWIST)
    np.testing.assert_allclose(with_speed(twist, 0.2).obstacles[1].motion.velocity, [0.0, 0.2])
    with pytest.raises(SceneError, match="no moving obstacle"):
        with_speed(static, 0.1)


def test_compare_reports_every_variant():
    sc = parse_scene(block_scene(steps=250) + TWIST, where="twist.toml")
    policy = AttractorPolicy(sc.goal, SpeedProfile.for_scene(sc.velocity_limit, sc.scale))
    metrics = compare(policy, sc, MovingSettings(dense_starts=30, speeds=(0.2,)))
    assert [r["scene"] for r in metrics["rows"]] == ["static", "as written", "0.2x limit"]
    for row in metrics["rows"]:
        assert row["runs"] == metrics["starts"] >= 30
        assert row["collided"] == 0
    json.dumps(metrics)  # plain data
    table = render_moving_report(metrics)
    assert "| 0.2x limit | 0.1 | 0.20 |" in table
