"""The arm experiment end to end on a tiny budget: demonstrations, both methods, task-space
evaluation, simulation (contacts, pushes), figures, report; random starts; bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lyapunov_policy import load_scene
from lyapunov_policy.arm.clearance import robot_clearance
from lyapunov_policy.arm.ik import solve_ik
from lyapunov_policy.arm.meca500 import meca500
from lyapunov_policy.arm.trajopt import top_height
from lyapunov_policy.errors import SceneError, SettingsError

pytest.importorskip("mujoco")

from lyapunov_policy.experiments.reproduce_arm import random_shelf_starts, reproduce_arm


def test_random_starts_are_free_reachable_and_above_the_shelf() -> None:
    scene, robot = load_scene("shelf"), meca500()
    x = random_shelf_starts(scene, robot, 30, seed=3)
    assert x.shape == (30, 3)
    assert np.all(x[:, 2] >= top_height(scene)) and np.all(scene.is_free(x))
    assert np.all((x >= scene.lower) & (x <= scene.upper))
    res = solve_ik(robot, x)
    assert res.success.all()
    assert robot_clearance(robot, scene, res.q).min() >= scene.safety_distance
    np.testing.assert_array_equal(x, random_shelf_starts(scene, robot, 30, seed=3))
    assert not np.array_equal(x, random_shelf_starts(scene, robot, 30, seed=4))


def test_tiny_reproduce_arm(tmp_path) -> None:
    out = tmp_path / "shelf"
    tiny = dict(
        demos=4,
        workers=1,
        lyapunov={"time_budget": 4.0, "hidden": (16, 16)},
        seds={"max_iterations": 50},
        evaluation={"max_grid_starts": 8},
        random_starts=4,
        perturb_runs=2,
        sim_grid=False,
        frames=3,
        progress=False,
    )
    res = reproduce_arm("shelf", out, **tiny)
    m = json.loads((out / "metrics.json").read_text())
    col = m["demonstrations"]["collection"]
    assert col["starts"] == 4 and col["succeeded"] == m["demonstrations"]["trajectories"] >= 3
    assert col["min_clearance_m"] >= load_scene("shelf").safety_distance - 1e-6
    assert set(m["results"]) == {"lyapunov", "lyapunov+avoid", "seds", "seds+avoid"}
    for method in ("lyapunov", "seds"):
        runs = m["simulation"][method]
        assert set(runs) == {"avoid_random", "no_avoid_random", "perturbed"}
        assert runs["avoid_random"]["runs"] == 4 and runs["perturbed"]["runs"] == 2
        for r in runs.values():
            assert 0 <= r["reached"] <= r["runs"] and 0 <= r["collided"] <= r["runs"]
    assert len(m["simulation"]["pushes_m"]) == 2
    np.testing.assert_allclose(np.linalg.norm(m["simulation"]["pushes_m"], axis=1), 0.05)
    for name in ("rollouts_3d.png", "demos_3d.png", "mse_boxplot.png", "lyapunov_values.png"):
        assert (out / name).stat().st_size > 1000
    report = (out / "report.md").read_text()
    assert "## Simulation" in report and "random, avoidance, pushed" in report
    assert (
        m["rendering"] in ("frame.png, animation.gif, animation.mp4",)
        or "rendering" in m["rendering"]
    )
    assert res.metrics["wall_times_s"]["total_s"] > 0
    # A second run reuses the demonstrations and both models (simulation settings may differ).
    quick = tiny | {"random_starts": 2, "perturb_runs": 1, "animation": False}
    again = reproduce_arm("shelf", out, **quick)
    assert again.metrics["demonstrations"]["collection"]["reused"]
    assert all(r["reused"] for r in again.metrics["models"].values())


def test_bad_input(tmp_path) -> None:
    with pytest.raises(SceneError, match="3D"):
        reproduce_arm("hallway", tmp_path)
    with pytest.raises(SettingsError, match=r"methods must be .*'lyapunov', 'seds'"):
        reproduce_arm("shelf", tmp_path, methods=("gmr",))
    with pytest.raises(SettingsError, match="methods is empty"):
        reproduce_arm("shelf", tmp_path, methods=())
    with pytest.raises(SettingsError, match="backend"):
        reproduce_arm("shelf", tmp_path, backend="gazebo")
    with pytest.raises(SettingsError, match="unknown setting"):
        reproduce_arm("shelf", tmp_path, random_start=3)
