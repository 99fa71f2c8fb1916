"""evaluate(): convergence, collisions, Lyapunov conditions and prediction error."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy import Demonstrations, evaluate, parse_scene
from lyapunov_policy.errors import SettingsError
from lyapunov_policy.evaluation.evaluate import EvaluateSettings
from lyapunov_policy.policy import AttractorPolicy, SpeedProfile

SCENE = parse_scene(
    """
name = "eval"
dimension = 2
goal = [0.9, 0.5]
lower = [0.0, 0.0]
upper = [1.0, 1.0]
velocity_limit = 0.5
safety_distance = 0.02
[robot]
vertices = [[-0.02, -0.02], [0.02, -0.02], [0.02, 0.02], [-0.02, 0.02]]
[[obstacles]]
name = "wall"
box = { center = [0.5, 0.5], size = [0.1, 0.4] }
[demonstrations]
grid_step = 0.2
[evaluation]
dt = 0.02
steps = 400
tolerance = 0.02
""",
    where="eval",
)
POLICY = AttractorPolicy(SCENE.goal, SpeedProfile.for_scene(SCENE.velocity_limit, SCENE.scale))


def demos(detour: bool) -> Demonstrations:
    """Straight demonstrations from above and below the wall; with ``detour`` one trajectory
    first moves away from the goal (a quadratic V must fail on those pairs)."""
    trajs = []
    for start in ([0.6, 0.9], [0.6, 0.1], [0.7, 0.3]):
        p = np.linspace(start, SCENE.goal, 11)
        trajs.append((p, np.vstack([np.diff(p, axis=0) / 0.1, np.zeros((1, 2))])))
    if detour:
        p = np.vstack(
            [np.linspace([0.7, 0.8], [0.3, 0.9], 5), np.linspace([0.3, 0.9], SCENE.goal, 8)[1:]]
        )
        trajs.append((p, np.vstack([np.diff(p, axis=0) / 0.1, np.zeros((1, 2))])))
    return Demonstrations.from_trajectories(trajs, SCENE.goal, 0.1, scene=SCENE.source)


def test_attractor_without_avoidance_collides_and_with_avoidance_does_not():
    plain = evaluate(POLICY, SCENE, demos(False), avoid=False, dense_step=0.1)
    safe = evaluate(POLICY, SCENE, demos(False), avoid=True, dense_step=0.1)
    assert plain.method == "attractor" and not plain.avoid and safe.avoid
    # Starts left of the wall go straight through it without avoidance.
    assert plain.collisions["grid"]["count_below_0"] > 0
    assert plain.collisions["grid"]["worst_distance"] < 0
    assert safe.collisions["grid"]["count_below_0"] == 0
    assert safe.collisions["grid"]["worst_distance"] >= 0
    assert plain.convergence["grid"]["fraction"] == 1.0
    assert safe.convergence["validation_starts"]["runs"] == 3
    # The straight demonstrations are what the attractor predicts: zero direction error.
    assert plain.prediction["mean"] == pytest.approx(0.0, abs=1e-12)
    d = plain.as_dict()
    assert set(d) >= {"convergence", "collisions", "lyapunov", "prediction", "wall_time_s"}


def test_lyapunov_conditions_fail_where_demonstrations_move_away():
    ev = evaluate(POLICY, SCENE, demos(True), avoid=False, dense_step=0.1, epsilon=0.0)
    lv = ev.lyapunov["validation_pairs"]
    assert lv["positive_fraction"] == 1.0
    assert 0.0 < lv["decrease_fraction"] < 1.0
    assert lv["decrease_failures"]  # the locations are listed
    assert all(f[0] >= 0.3 for f in lv["decrease_failures"])
    # On the grid, V = ‖x − x_g‖² decreases along the attractor's own step everywhere.
    assert ev.lyapunov["grid"]["decrease_fraction"] == 1.0
    # The detour's first leg points away from the goal: a large direction error there.
    assert ev.prediction["max"] > 1.0


def test_grid_subsample_and_bad_settings():
    ev = evaluate(POLICY, SCENE, demos(False), dense_step=0.05, max_grid_starts=25)
    assert ev.convergence["grid"]["runs"] == 25
    with pytest.raises(SettingsError, match="unknown setting"):
        evaluate(POLICY, SCENE, demos(False), colour="red")
    with pytest.raises(SettingsError, match="max_grid_starts"):
        evaluate(POLICY, SCENE, demos(False), max_grid_starts=0)
    with pytest.raises(SettingsError, match="dt"):
        evaluate(POLICY, SCENE, demos(False), dt=-0.1)
    with pytest.raises(SettingsError, match="seed"):
        EvaluateSettings(seed=1.5)  # type: ignore[arg-type]
