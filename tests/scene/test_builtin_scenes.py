"""The learned Lyapunov policy and SEDS on the built-in hallway, from ≥ 2000 grid starts, with
obstacle avoidance: every run must stay collision-free; runs that get stuck are counted and
reported (and must not happen for the Lyapunov policy)."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy import ModulatedPolicy, load_scene, rollout, train
from lyapunov_policy.demos.collect import collect

SCENE = load_scene("hallway")
STARTS = SCENE.valid_starts(0.017)  # a grid finer than the demonstrations' (0.1 m)


@pytest.fixture(scope="module")
def policies():
    demos = collect(SCENE, workers=2, progress=False)
    lyap = train(demos, "lyapunov", seed=0, progress=False, threads=1, time_budget=60.0)
    seds = train(demos, "seds", seed=0, progress=False)
    return {"lyapunov": lyap.policy, "seds": seds.policy}


@pytest.mark.parametrize("method", ["lyapunov", "seds"])
def test_dense_grid_rollouts_with_avoidance(policies, method, capsys):
    assert len(STARTS) >= 2000
    policy = ModulatedPolicy(policies[method], SCENE, influence=0.1 * SCENE.scale)
    ro = rollout(policy, SCENE, STARTS, record=False)
    stuck = ro.stuck
    with capsys.disabled():
        print(
            f"\n{method}: {int(ro.reached.sum())}/{len(ro)} reached, "
            f"{int(ro.collided().sum())} collided, {int(stuck.sum())} stuck"
            + (f" (e.g. {np.round(ro.starts[stuck][:3], 3).tolist()})" if stuck.any() else "")
        )
    assert not ro.collided().any(), f"worst signed distance {ro.closest.min():.4g} m"
    assert not ro.diverged.any()
    if method == "lyapunov":
        assert ro.reached.all()
    else:
        assert ro.reached.mean() > 0.98
