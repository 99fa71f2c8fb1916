"""The compiled control step equals the library's velocity (deploy/fast.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lyapunov_policy.arm.ik import IKSettings, solve_ik
from lyapunov_policy.arm.meca500 import meca500
from lyapunov_policy.avoidance.modulation import ModulatedPolicy, avoid
from lyapunov_policy.deploy.fast import ControlStep, FastLyapunov
from lyapunov_policy.deploy.fast_arm import ArmControlCycle
from lyapunov_policy.deploy.fast_jit import HAVE_NUMBA
from lyapunov_policy.learning.lyapunov import LyapunovNet, LyapunovPolicy
from lyapunov_policy.policy import SpeedProfile
from lyapunov_policy.scene.scene import Scene, load_scene, parse_scene

#: Tolerances of the step against the library, by dtype (velocities of ~0.5 m/s).
TOL = {"float64": 1e-12, "float32": 1e-5}

CENTRES = [(0.2, 0.2), (0.5, 0.2), (0.8, 0.2), (0.2, 0.5), (0.5, 0.5), (0.2, 0.8), (0.5, 0.8),
           (0.8, 0.8)]  # fmt: skip


def eight_obstacles() -> Scene:
    """A 2D scene with 8 boxes (the benchmark's)."""
    boxes = "".join(
        f'\n[[obstacles]]\nname = "o{i}"\nbox = {{ center = [{x}, {y}], size = [0.1, 0.08] }}\n'
        for i, (x, y) in enumerate(CENTRES)
    )
    return parse_scene(
        f"""
name = "eight"
dimension = 2
goal = [0.9, 0.5]
lower = [0.0, 0.0]
upper = [1.0, 1.0]
velocity_limit = 0.5
safety_distance = 0.02
[robot]
vertices = [[-0.03, -0.03], [0.03, -0.03], [0.03, 0.03], [-0.03, 0.03]]
{boxes}
[evaluation]
dt = 0.01
steps = 400
tolerance = 0.02
"""
    )


def network_policy(scene: Scene, seed: int = 0) -> LyapunovPolicy:
    torch.manual_seed(seed)
    net = LyapunovNet(scene.goal, scene.scale)
    return LyapunovPolicy(net, SpeedProfile.for_scene(scene.velocity_limit, scene.scale))


@pytest.fixture(scope="module")
def eight() -> tuple[Scene, ModulatedPolicy]:
    scene = eight_obstacles()
    return scene, avoid(network_policy(scene), scene)


def free_states(scene: Scene, count: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = rng.uniform(scene.lower, scene.upper, size=(4 * count, scene.dimension))
    return x[scene.is_free(x)][:count]


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba is not installed")
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_step_equals_modulated_policy(eight: tuple[Scene, ModulatedPolicy], dtype: str) -> None:
    scene, mp = eight
    step = ControlStep(mp, dtype)  # type: ignore[arg-type]
    assert step.compiled
    xs = free_states(scene, 3000)
    assert len(xs) > 2000
    err = max(float(np.abs(step(x) - mp(x)).max()) for x in xs)
    assert err <= TOL[dtype]


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba is not installed")
def test_step_near_contact_and_inside(eight: tuple[Scene, ModulatedPolicy]) -> None:
    """States on and inside the grown obstacles (escape, guard-free step bound paths)."""
    _, mp = eight
    step = ControlStep(mp)
    rng = np.random.default_rng(3)
    centres = np.repeat(np.array(CENTRES), 250, axis=0)  # (2000, 2)
    xs = np.clip(centres + rng.normal(0.0, 0.06, size=centres.shape), 0.01, 0.99)
    err = max(float(np.abs(step(x) - mp(x)).max()) for x in xs)
    assert err <= 1e-12


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba is not installed")
def test_step_paper_settings(eight: tuple[Scene, ModulatedPolicy]) -> None:
    """The paper's modulation (normal basis, guard, no escape or bound) matches too."""
    scene, mp = eight
    paper = avoid(mp.policy, scene, **{"basis": "normal", "guard": True, "escape": False,
                                       "limits": False, "step_bound": False})  # fmt: skip
    step = ControlStep(paper)
    err = max(float(np.abs(step(x) - paper(x)).max()) for x in free_states(scene, 500))
    assert err <= 1e-12


def test_numpy_fallback_is_the_library(eight: tuple[Scene, ModulatedPolicy]) -> None:
    scene, mp = eight
    step = ControlStep(mp, compiled=False)
    assert not step.compiled
    for x in free_states(scene, 200):
        assert np.array_equal(step(x), mp(x))


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba is not installed")
def test_step_bare_lyapunov_policy(eight: tuple[Scene, ModulatedPolicy]) -> None:
    scene, mp = eight
    policy = mp.policy
    step = ControlStep(policy)
    xs = free_states(scene, 500)
    err = max(float(np.abs(step(x) - policy(x)).max()) for x in xs)
    assert err <= 1e-12
    assert np.array_equal(step(policy.goal), np.zeros(2))  # ∇V's radial term is 0 at the goal


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba is not installed")
def test_step_3d_shelf() -> None:
    scene = load_scene("shelf")
    mp = avoid(network_policy(scene), scene)
    step = ControlStep(mp)
    xs = free_states(scene, 400)
    err = max(float(np.abs(step(x) - mp(x)).max()) for x in xs)
    assert err <= 1e-12


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba is not installed")
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_fast_lyapunov_batch_equals_kernel(
    eight: tuple[Scene, ModulatedPolicy], dtype: str
) -> None:
    _, mp = eight
    policy = mp.policy
    assert isinstance(policy, LyapunovPolicy)
    fast = FastLyapunov(policy, dtype, chunk=64)  # type: ignore[arg-type]
    x = np.random.default_rng(5).uniform(0.0, 1.0, size=(1000, 2))
    v, g = fast.value_and_gradient(x, workers=2)
    v_ref, g_ref = policy.value_and_gradient(x)
    tol = 1e-12 if dtype == "float64" else 2e-5
    assert np.abs(v - v_ref).max() <= tol * max(1.0, np.abs(v_ref).max())
    assert np.abs(g - g_ref).max() <= tol * max(1.0, np.abs(g_ref).max())


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba is not installed")
def test_arm_cycle_matches_tracker_step() -> None:
    """One cycle equals the tracker's control law (policy, IK, speed limit, link guard)."""
    scene = load_scene("shelf")
    mp = avoid(network_policy(scene), scene)
    robot = meca500()
    p = np.array([0.2, 0.0, 0.22])
    q = solve_ik(robot, p[None], settings=IKSettings()).q[0]
    fast = ArmControlCycle(robot, scene, mp)
    ref = ArmControlCycle(robot, scene, mp, compiled=False)
    for _ in range(20):
        q_fast, q_ref = fast(p, q), ref(p, q)
        assert np.abs(q_fast - q_ref).max() <= 1e-9
        q = q_ref
        p = robot.payload_position(q)


def test_step_and_bundle_refuse_moving_obstacles(tmp_path) -> None:
    from lyapunov_policy.deploy.bundle import write_bundle
    from lyapunov_policy.errors import ExportError

    scene = load_scene("hallway_moving")
    moving = avoid(network_policy(scene), scene)
    with pytest.raises(ExportError, match=r"ControlStep.*obstacles box move"):
        ControlStep(moving)
    with pytest.raises(ExportError, match=r"runtime bundle.*obstacles box move"):
        write_bundle(moving, tmp_path / "b.safetensors")
    assert not (tmp_path / "b.safetensors").exists()


def test_step_with_a_learned_speed_runs_the_library_path() -> None:
    import dataclasses

    from lyapunov_policy.policy.speed import LearnedSpeed

    scene = eight_obstacles()
    base = network_policy(scene)
    rng = np.random.default_rng(0)
    learned = LearnedSpeed(
        [(rng.normal(size=(4, 2)), rng.normal(size=4)), (rng.normal(size=(1, 4)), [0.0])],
        scale=scene.scale,
        floor=0.1,
    )
    policy = LyapunovPolicy(base.net, dataclasses.replace(base.speed, learned=learned))
    step = ControlStep(avoid(policy, scene))
    assert not step.compiled
    x = free_states(scene, 5)
    for xi in x:
        np.testing.assert_allclose(step(xi), avoid(policy, scene)(xi), atol=1e-12)
