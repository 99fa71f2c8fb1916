"""Small trained models of every kind, saved once per session, and the states they are checked on.

The demonstrations are hand-made curves around one block (as in the contract suite); the
Lyapunov network is tiny ((16, 16), 20 epochs) and SEDS has two components: the tests check
that deployment reproduces a model, not that the model is good.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from lyapunov_policy import Demonstrations, parse_scene
from lyapunov_policy.avoidance.modulation import ModulatedPolicy
from lyapunov_policy.learning.train import train
from lyapunov_policy.policy import Policy

SCENE_TEXT = """
name = "deploy"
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
"""
SCENE = parse_scene(SCENE_TEXT, where="deploy")

#: A 3D scene: a bundle of a 2D policy with it is malformed.
SCENE_3D_TEXT = """
name = "deploy3d"
dimension = 3
goal = [0.8, 0.2, 0.5]
lower = [0.0, 0.0, 0.0]
upper = [1.0, 1.0, 1.0]
velocity_limit = 0.3
safety_distance = 0.02
[robot]
box = { center = [0.0, 0.0, 0.0], size = [0.05, 0.05, 0.05] }
[[obstacles]]
name = "block"
box = { center = [0.45, 0.5, 0.5], size = [0.2, 0.2, 0.2] }
"""

KINDS = ("lyapunov", "seds", "modulated")


def demonstrations() -> Demonstrations:
    """Six curved trajectories to the goal, passing around the block."""
    trajs = []
    for start in ([0.1, 0.9], [0.2, 0.7], [0.1, 0.4], [0.6, 0.9], [0.3, 0.1], [0.9, 0.8]):
        s = np.linspace(0.0, 1.0, 31)[:, None]
        p0 = np.asarray(start)
        mid = np.array([0.7, 0.75]) if p0[1] > 0.5 else np.array([0.35, 0.2])
        path = (1 - s) ** 2 * p0 + 2 * s * (1 - s) * mid + s**2 * SCENE.goal
        vel = np.vstack([np.diff(path, axis=0) / 0.1, np.zeros((1, 2))])
        trajs.append((path, vel))
    return Demonstrations.from_trajectories(trajs, SCENE.goal, 0.1, scene=SCENE.source)


def make_policy(kind: str) -> Policy:
    demos = demonstrations()
    if kind == "seds":
        return train(demos, "seds", components=2, seed=0, progress=False, max_iterations=40).policy
    with warnings.catch_warnings():  # 20 epochs end with violations: not what is tested here
        warnings.simplefilter("ignore", RuntimeWarning)
        net = train(
            demos, "lyapunov", seed=0, progress=False, hidden=(16, 16), epochs=20, threads=1
        ).policy
    return ModulatedPolicy(net, SCENE) if kind == "modulated" else net


@pytest.fixture(scope="session")
def model_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """kind → a ``.lp`` training checkpoint of that kind (with its training state)."""
    root = tmp_path_factory.mktemp("models")
    lyapunov = make_policy("lyapunov")
    policies = {
        "lyapunov": lyapunov,
        "seds": make_policy("seds"),
        "modulated": ModulatedPolicy(lyapunov, SCENE),
    }
    return {k: p.save(root / f"{k}.lp") for k, p in policies.items()}


def states(goal: np.ndarray, seed: int = 0) -> dict[str, np.ndarray]:
    """Named state sets (B, 2) m: random in the box, the goal itself, far outside (×100)."""
    rng = np.random.default_rng(seed)
    return {
        "random": rng.uniform(SCENE.lower, SCENE.upper, (64, 2)),
        "goal": np.vstack([goal, goal]),
        "far": goal + 100 * SCENE.scale * rng.uniform(-1, 1, (32, 2)),
    }
