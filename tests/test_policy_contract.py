"""One contract suite for every policy type: attractor, Lyapunov network, SEDS, and each of
them under obstacle modulation. Shapes, types, equilibria, limits, batch = loop, save/load, and
same-seed determinism."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lyapunov_policy import Demonstrations, load_policy, parse_scene
from lyapunov_policy.avoidance.modulation import ModulatedPolicy
from lyapunov_policy.learning.train import train
from lyapunov_policy.policy import AttractorPolicy, Policy, SpeedProfile

SCENE = parse_scene(
    """
name = "contract"
dimension = 2
goal = [0.8, 0.2]
lower = [0.0, 0.0]
upper = [1.0, 1.0]
velocity_limit = [0.4, 0.3]
safety_distance = 0.02
[robot]
vertices = [[-0.03, -0.03], [0.03, -0.03], [0.03, 0.03], [-0.03, 0.03]]
[[obstacles]]
name = "block"
box = { center = [0.45, 0.5], size = [0.2, 0.2] }
""",
    where="contract",
)


def _demos() -> Demonstrations:
    """Curved trajectories to the goal that pass around the block."""
    goal = SCENE.goal
    trajs = []
    for start in ([0.1, 0.9], [0.2, 0.7], [0.1, 0.4], [0.6, 0.9], [0.3, 0.1], [0.9, 0.8]):
        s = np.linspace(0.0, 1.0, 31)[:, None]
        p0 = np.asarray(start)
        mid = np.array([0.7, 0.75]) if p0[1] > 0.5 else np.array([0.35, 0.2])
        path = (1 - s) ** 2 * p0 + 2 * s * (1 - s) * mid + s**2 * goal
        vel = np.vstack([np.diff(path, axis=0) / 0.1, np.zeros((1, 2))])
        trajs.append((path, vel))
    return Demonstrations.from_trajectories(trajs, goal, 0.1, scene=SCENE.source)


DEMOS = _demos()
SPEED = SpeedProfile.for_scene(SCENE.velocity_limit, SCENE.scale)


def make(kind: str, seed: int = 0) -> Policy:
    if kind == "attractor":
        return AttractorPolicy(SCENE.goal, SPEED)
    if kind == "lyapunov":
        return train(
            DEMOS, "lyapunov", seed=seed, progress=False, hidden=(16, 16), epochs=30
        ).policy
    if kind == "seds":
        return train(
            DEMOS, "seds", components=2, seed=seed, progress=False, max_iterations=40
        ).policy
    inner = kind.removeprefix("modulated-")
    return ModulatedPolicy(make(inner, seed), SCENE)


KINDS = [
    "attractor",
    "lyapunov",
    "seds",
    "modulated-attractor",
    "modulated-lyapunov",
    "modulated-seds",
]
_CACHE: dict[str, Policy] = {}


@pytest.fixture(params=KINDS)
def policy(request) -> Policy:
    if request.param not in _CACHE:
        _CACHE[request.param] = make(request.param)
    return _CACHE[request.param]


POINTS = np.array([[0.1, 0.9], [0.2, 0.1], [0.7, 0.75], [0.95, 0.05], [0.3, 0.62]])


def test_shapes_and_types(policy):
    v = policy(POINTS)
    assert isinstance(v, np.ndarray) and v.shape == POINTS.shape and v.dtype == np.float64
    one = policy(POINTS[0])
    assert one.shape == (2,)
    np.testing.assert_allclose(one, v[0], atol=1e-12)
    val = policy.value(POINTS)
    assert val.shape == (len(POINTS),)
    assert np.ndim(policy.value(POINTS[0])) == 0
    t = torch.tensor(POINTS, dtype=torch.float32)
    vt = policy(t)
    assert isinstance(vt, torch.Tensor) and vt.dtype == torch.float32 and vt.shape == t.shape
    np.testing.assert_allclose(vt.numpy(), v, atol=1e-5)
    assert isinstance(policy.value(t), torch.Tensor)
    np.testing.assert_array_equal(policy.goal, SCENE.goal)
    assert policy.dimension == 2


def test_wrong_shape_is_rejected(policy):
    with pytest.raises(ValueError, match="expected positions of shape"):
        policy(np.zeros((3, 3)))


def test_goal_is_an_equilibrium_with_zero_value(policy):
    np.testing.assert_allclose(policy(policy.goal), 0.0, atol=1e-12)
    assert float(policy.value(policy.goal)) == pytest.approx(0.0, abs=1e-12)


def test_velocity_limits_respected(policy):
    rng = np.random.default_rng(0)
    x = rng.uniform(SCENE.lower, SCENE.upper, size=(500, 2))
    v = policy(x)
    assert np.all(np.isfinite(v))
    assert np.all(np.abs(v) <= SCENE.velocity_limit + 1e-9)


def test_value_decreases_along_the_nominal_flow_on_demonstrations(policy):
    # Along the policy's own direction V decreases at the demonstration points (a first-order
    # check of dV/dt = ∇V·π < 0; for the modulated policy V is the nominal one's).
    nominal = policy.policy if isinstance(policy, ModulatedPolicy) else policy
    x = DEMOS.positions[np.linalg.norm(DEMOS.positions - SCENE.goal, axis=1) > 0.05]
    h = 1e-4
    v0 = nominal.value(x)
    v1 = nominal.value(x + h * nominal(x))
    assert np.mean(v1 < v0) > 0.9


def test_batched_equals_per_sample_loop(policy):
    batch = policy(POINTS)
    loop = np.stack([policy(p) for p in POINTS])
    np.testing.assert_allclose(batch, loop, atol=1e-10)
    vb = policy.value(POINTS)
    vl = np.array([policy.value(p) for p in POINTS])
    np.testing.assert_allclose(vb, vl, atol=1e-10)


def test_save_load_round_trip(policy, tmp_path):
    path = policy.save(tmp_path / "p.lp")
    back = load_policy(path)
    assert type(back) is type(policy) and back.kind == policy.kind
    np.testing.assert_allclose(back(POINTS), policy(POINTS), atol=1e-12)
    np.testing.assert_allclose(back.value(POINTS), policy.value(POINTS), atol=1e-12)
    # The model file gets a plain file's permissions (not the 0600 of the temporary file).
    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    assert path.stat().st_mode & 0o777 == plain.stat().st_mode & 0o777


@pytest.mark.parametrize("kind", ["lyapunov", "seds"])
def test_same_seed_is_deterministic(kind):
    a, b = make(kind, seed=3), make(kind, seed=3)
    np.testing.assert_array_equal(a(POINTS), b(POINTS))
    np.testing.assert_array_equal(a.value(POINTS), b.value(POINTS))


def test_fused_velocity_and_value_matches_the_separate_calls(policy):
    for x in (POINTS, POINTS[:1]):
        v, val = policy.velocity_and_value(x)
        np.testing.assert_allclose(v, policy(x), atol=1e-12)
        np.testing.assert_allclose(val, policy.value(x), atol=1e-12)


def test_nominal_is_the_policy_without_avoidance(policy):
    nominal = policy.nominal
    assert nominal.kind != "modulated"
    assert nominal.nominal is nominal
    if policy.kind != "modulated":
        assert nominal is policy
