"""Model files are validated like scene files: every config value and array of a ``.lp`` file
(kind, format version, goal, scale, speed profile, hidden widths, weights, SEDS parameters, the
modulated wrapper's embedded scene and settings, the training state) is checked before it is
used or allocated, and a bad one raises ModelFileError naming the file and the field."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from safetensors.numpy import save_file

from lyapunov_policy.avoidance.modulation import ModulatedPolicy
from lyapunov_policy.cli.main import main
from lyapunov_policy.errors import ModelFileError
from lyapunov_policy.policy import load_policy, read_policy_file
from tests.deploy.conftest import SCENE, SCENE_3D_TEXT, SCENE_TEXT
from tests.test_bad_states import tiny_lyapunov, tiny_seds

Mutation = Callable[[dict[str, Any], dict[str, Any], dict[str, str]], None]


def _training_checkpoint() -> Any:
    from lyapunov_policy.learning.lyapunov.policy import TrainingState

    p = tiny_lyapunov()
    p.training_state = TrainingState(
        epoch=3,
        mu=1.0,
        lambda_positivity=np.zeros(5),
        lambda_decrease=np.zeros(5),
        last_violation=0.1,
        weights=p.weights(),
        adam={},
        adam_step=3,
        fingerprint="abc",
    )
    return p


@pytest.fixture(scope="module")
def originals(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("good")
    policies = {
        "lyapunov": _training_checkpoint(),
        "seds": tiny_seds(),
        "modulated": ModulatedPolicy(tiny_lyapunov(), SCENE),
    }
    return {k: p.save(root / f"{k}.lp") for k, p in policies.items()}


def tampered(src: Path, dst: Path, mutate: Mutation) -> Path:
    """A copy of model ``src`` at ``dst`` with its arrays, config or header changed."""
    from safetensors import safe_open

    _, tensors, config = read_policy_file(src)
    with safe_open(str(src), framework="numpy") as f:
        meta = dict(f.metadata())
    tensors = dict(tensors)
    mutate(tensors, config, meta)
    meta["config"] = json.dumps(config) if "config" in meta else meta.get("config", "")
    if meta.get("_raw_config") is not None:
        meta["config"] = meta.pop("_raw_config")
    save_file({k: np.ascontiguousarray(v) for k, v in tensors.items()}, str(dst), metadata=meta)
    return dst


def cfg(path: str, value: Any) -> Mutation:
    """Set config entry ``path`` ("speed.max_speed", "inner_config.hidden") to ``value``."""
    keys = path.split(".")

    def mutate(tensors: dict, config: dict, meta: dict) -> None:
        node = config
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value

    return mutate


def arr(key: str, fn: Callable[[np.ndarray], np.ndarray]) -> Mutation:
    def mutate(tensors: dict, config: dict, meta: dict) -> None:
        tensors[key] = fn(np.array(tensors[key]))

    return mutate


def drop(key: str) -> Mutation:
    return lambda tensors, config, meta: tensors.pop(key)


def meta(key: str, value: str) -> Mutation:
    def mutate(tensors: dict, config: dict, m: dict) -> None:
        m["_raw_config" if key == "config" else key] = value

    return mutate


def nan_at(index: tuple[int, ...]) -> Callable[[np.ndarray], np.ndarray]:
    def fn(a: np.ndarray) -> np.ndarray:
        a[index] = np.nan
        return a

    return fn


W0 = "net.hidden_layers.0.weight"
# id -> (model kind, mutation, what the message must name)
CASES: dict[str, tuple[str, Mutation, str]] = {
    # header and kind
    "unknown_kind": ("lyapunov", meta("kind", "gmr"), "unknown policy kind 'gmr'"),
    "future_version": ("lyapunov", meta("format_version", "99"), "format version '99'"),
    "corrupt_config": ("lyapunov", meta("config", "{not json"), "config is missing or corrupt"),
    "config_not_table": ("lyapunov", meta("config", "[1, 2]"), "config must be a table"),
    # the speed profile: a negative or NaN top speed ran away or diverged with exit 0
    "max_speed_negative": ("lyapunov", cfg("speed.max_speed", -0.3), "speed.max_speed"),
    "max_speed_nan": ("lyapunov", cfg("speed.max_speed", float("nan")), "speed.max_speed"),
    "max_speed_inf": ("lyapunov", cfg("speed.max_speed", float("inf")), "speed.max_speed"),
    "max_speed_text": ("lyapunov", cfg("speed.max_speed", "fast"), "speed.max_speed"),
    "max_speed_missing": ("seds", lambda t, c, m: c["speed"].pop("max_speed"), "is missing"),
    "taper_negative": ("lyapunov", cfg("speed.taper_radius", -0.1), "speed.taper_radius"),
    "velocity_limit_length": ("lyapunov", cfg("speed.velocity_limit", [0.4]), "velocity_limit"),
    "velocity_limit_zero": ("seds", cfg("speed.velocity_limit", [0.4, 0.0]), "velocity_limit.1"),
    "speed_not_table": ("lyapunov", cfg("speed", 3), "'speed' must be a table"),
    # the network: sizes are checked before anything is allocated
    "width_200000": ("lyapunov", cfg("hidden", [200000, 200000]), "limit is 4096"),
    "too_deep": ("lyapunov", cfg("hidden", [8] * 40), "40 layers"),
    "width_float": ("lyapunov", cfg("hidden", [8.5]), "'hidden' must be a list of positive"),
    "width_zero": ("lyapunov", cfg("hidden", [0]), "'hidden' must be a list of positive"),
    "dimension_text": ("lyapunov", cfg("dimension", "two"), "'dimension' must be an integer"),
    "dimension_huge": ("lyapunov", cfg("dimension", 10**9), "'dimension' must be an integer"),
    "goal_shape": ("lyapunov", arr("goal", lambda a: np.zeros(3)), "'goal' has shape (3,)"),
    "goal_nan": ("attractor_like", arr("goal", nan_at((0,))), "'goal' contains NaN"),
    "scale_negative": ("lyapunov", cfg("scale", -1.0), "'scale' must be a finite number > 0"),
    "scale_nan": ("lyapunov", cfg("scale", float("nan")), "'scale'"),
    "weight_nan": ("lyapunov", arr(W0, nan_at((0, 0))), "contains NaN or infinite"),
    "weight_shape": ("lyapunov", arr(W0, lambda a: a[:, :1]), "has shape (8, 1)"),
    "weight_missing": ("lyapunov", drop("net.output.bias"), "missing: ['output.bias']"),
    "settings_unknown": ("lyapunov", cfg("settings.colour", "red"), "settings"),
    "training_mu": ("lyapunov", cfg("training.mu", -1.0), "training.mu"),
    "training_lambda": (
        "lyapunov",
        arr("train.lambda_decrease", lambda a: a[:2]),
        "differ in length",
    ),
    "trained_on_bad": ("lyapunov", cfg("trained_on", {"name": 3}), "trained_on"),
    # SEDS
    "seds_components_0": ("seds", cfg("components", 0), "'components' must be an integer >= 1"),
    "seds_components_big": ("seds", cfg("components", 10**6), "<= 100"),
    "seds_components_vs_arrays": ("seds", cfg("components", 3), "'priors' has shape (2,)"),
    "seds_priors_sum": ("seds", arr("priors", lambda a: a * 3), "priors must be >= 0 and sum"),
    "seds_priors_negative": ("seds", arr("priors", lambda a: a * [3, -1]), "priors"),
    "seds_cov_not_pd": ("seds", arr("covariances", lambda a: -a), "not positive definite"),
    "seds_cov_asymmetric": (
        "seds",
        arr("covariances", lambda a: a + np.array([[0, 0.01], [0, 0]])),
        "not symmetric",
    ),
    "seds_unstable_A": ("seds", arr("A", lambda a: -a), "not negative definite"),
    "seds_means_shape": ("seds", arr("means", lambda a: a[:, :1]), "'means' has shape (2, 1)"),
    "seds_A_inf": ("seds", arr("A", lambda a: a + np.inf), "'A' contains NaN"),
    # the modulated wrapper
    "mod_scene_broken": ("modulated", cfg("scene", "name = 3\n"), "embedded scene"),
    "mod_scene_missing": ("modulated", cfg("scene", None), "carries no scene"),
    "mod_scene_3d": ("modulated", cfg("scene", SCENE_3D_TEXT), "embedded scene"),
    "mod_settings": ("modulated", cfg("settings.margin", "wide"), "'settings'"),
    "mod_inner_kind": ("modulated", cfg("inner_kind", "gmr"), "unknown policy kind 'gmr'"),
    "mod_inner_speed": (
        "modulated",
        cfg("inner_config.speed.max_speed", -1.0),
        "inner lyapunov policy: config field 'speed.max_speed'",
    ),
}


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_model_file_raises_model_file_error(case: str, originals, tmp_path) -> None:
    kind, mutate, words = CASES[case]
    src = originals["seds" if kind == "attractor_like" else kind]
    bad = tampered(src, tmp_path / f"{case}.lp", mutate)
    digest, good = _digest(bad), _digest(src)
    with pytest.raises(ModelFileError) as info:
        load_policy(bad)
    message = str(info.value)
    assert message.startswith(str(bad)), message  # names the file
    assert words in message, message  # and the field
    assert "\n" not in message
    assert _digest(bad) == digest and _digest(src) == good  # nothing is rewritten


@pytest.mark.parametrize("case", ["max_speed_negative", "width_200000", "seds_cov_not_pd"])
def test_cli_refuses_a_bad_model_with_exit_2(case: str, originals, tmp_path, capsys) -> None:
    kind, mutate, words = CASES[case]
    bad = tampered(originals[kind], tmp_path / "bad.lp", mutate)
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE_TEXT)
    digest = _digest(bad)
    out = tmp_path / "runs.npz"
    assert main(["rollout", str(bad), "--scene", str(scene), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert words in err and err.count("\n") == 1 and "Traceback" not in err
    assert _digest(bad) == digest and not out.exists()


def test_good_models_still_load(originals) -> None:
    for kind, path in originals.items():
        assert load_policy(path).kind == kind
