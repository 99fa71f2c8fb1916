"""The learned speed (learning/learned_speed.py, policy/speed.py LearnedSpeed): fit, bounds,
zero at the goal, directions untouched, the model file, the ONNX refusal, and bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.errors import ExportError, ModelFileError, SettingsError
from lyapunov_policy.learning.learned_speed import HEADROOM, fit_learned_speed
from lyapunov_policy.learning.lyapunov.fit import fit_lyapunov
from lyapunov_policy.learning.speed import SpeedSettings
from lyapunov_policy.policy import SpeedProfile, load_policy
from lyapunov_policy.policy.speed import LearnedSpeed


def _varying_speed_demos() -> Demonstrations:
    """Three straight recordings to the origin whose speed rises, then falls along the path."""
    trajs = []
    for k in range(3):
        start = np.array([4.0, 1.0 * (k - 1)])
        s = np.linspace(0.0, 1.0, 60)
        pos = start * (1.0 - s)[:, None]
        speed = 0.2 + 2.0 * np.sin(np.pi * s)  # slow, fast, slow
        vel = np.zeros_like(pos)
        step = np.diff(pos, axis=0)
        vel[:-1] = step / np.linalg.norm(step, axis=1, keepdims=True) * speed[:-1, None]
        trajs.append((pos, vel))
    return Demonstrations.from_trajectories(trajs, np.zeros(2), 0.05)


def _speeds(d: Demonstrations) -> np.ndarray:
    return np.linalg.norm(d.velocities, axis=1)


def test_learned_speed_follows_the_speed_along_the_path_better_than_one_law():
    d = _varying_speed_demos()
    settings = SpeedSettings(learned_speed=True, learned_speed_steps=200)
    sp = fit_learned_speed(d, SpeedProfile(1.0, 1.0), settings, seed=0)
    direction = np.tile([1.0, 0.0], (len(d.positions), 1))
    learned = np.linalg.norm(sp.apply(direction, d.positions, d.goal), axis=1)
    best_constant = np.sqrt(np.mean((_speeds(d) - _speeds(d).mean()) ** 2))
    rmse = np.sqrt(np.mean((learned - _speeds(d)) ** 2))
    assert rmse < 0.5 * best_constant
    assert sp.learned is not None and sp.learned.train_rmse == pytest.approx(rmse, rel=1e-9)
    assert sp.max_speed == pytest.approx(HEADROOM * _speeds(d).max())


def test_learned_speed_is_bounded_zero_at_the_goal_only_and_keeps_directions():
    d = _varying_speed_demos()
    sp = fit_learned_speed(d, SpeedProfile(1.0, 1.0), SpeedSettings(learned_speed_steps=50))
    rng = np.random.default_rng(1)
    x = rng.uniform(-20.0, 20.0, size=(500, 2))  # far outside the data too
    u = rng.normal(size=(500, 2))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = sp.apply(u, x, d.goal)
    speed = np.linalg.norm(v, axis=1)
    assert np.all(speed <= sp.max_speed * (1 + 1e-12))
    assert np.all(speed > 0.0)
    np.testing.assert_allclose(v / speed[:, None], u, atol=1e-12)
    assert np.all(sp.apply(u[:1], d.goal[None, :], d.goal) == 0.0)
    assert sp.learned is not None
    frac = sp.learned.fraction(x, d.goal)
    assert np.all(frac >= sp.learned.floor) and np.all(frac <= 1.0)


def test_lyapunov_model_file_keeps_the_learned_speed_and_old_files_load(tmp_path):
    d = _varying_speed_demos()
    common = dict(epochs=2, hidden=(8,), threads=1, progress=False)
    res = fit_lyapunov(d, learned_speed=True, learned_speed_steps=30, **common)
    assert res.policy.speed.learned is not None  # type: ignore[attr-defined]
    path = res.policy.save(tmp_path / "m.lp")
    back = load_policy(path)
    x = np.random.default_rng(2).normal(size=(20, 2))
    np.testing.assert_array_equal(back(x), res.policy(x))
    assert back.speed == res.policy.speed  # type: ignore[attr-defined]
    plain = fit_lyapunov(d, **common).policy  # no learned speed: no "learned" key at all
    _, config = plain.state()
    assert "learned" not in config["speed"]
    assert load_policy(plain.save(tmp_path / "p.lp")).speed.learned is None  # type: ignore[attr-defined]


def test_runtime_bundle_honours_and_onnx_refuses_a_learned_speed(tmp_path):
    from lyapunov_policy.deploy.export import export
    from lyapunov_policy.deploy.runtime import load

    d = _varying_speed_demos()
    res = fit_lyapunov(d, epochs=1, hidden=(8,), threads=1, progress=False, learned_speed=True,
                       learned_speed_steps=10)  # fmt: skip
    model = res.policy.save(tmp_path / "m.lp")
    x = np.random.default_rng(3).normal(size=(5, 2))
    np.testing.assert_array_equal(load(model)(x), res.policy(x))
    bundle = export(model, tmp_path / "m.npz").path
    np.testing.assert_array_equal(load(bundle)(x), res.policy(x))
    with pytest.raises(ExportError, match="learned speed"):
        export(model, tmp_path / "m.onnx")


def test_bad_learned_speed_config_names_the_field():
    d = _varying_speed_demos()
    sp = fit_learned_speed(d, SpeedProfile(1.0, 1.0), SpeedSettings(learned_speed_steps=5))
    cfg = json.loads(json.dumps(sp.to_config()))
    assert SpeedProfile.from_config(cfg, 2) == sp
    bad = json.loads(json.dumps(cfg))
    bad["learned"]["layers"][0][0][0][0] = float("nan")
    with pytest.raises(ModelFileError, match=r"speed\.learned\.layers\[0\]\[0\]"):
        SpeedProfile.from_config(bad, 2)
    bad = json.loads(json.dumps(cfg))
    bad["learned"]["floor"] = 0.0
    with pytest.raises(ModelFileError, match=r"speed\.learned\.floor"):
        SpeedProfile.from_config(bad, 2)
    bad = json.loads(json.dumps(cfg))
    bad["learned"]["layers"] = bad["learned"]["layers"][:-1]  # last layer has 32 outputs
    with pytest.raises(ModelFileError, match="one output"):
        SpeedProfile.from_config(bad, 2)
    with pytest.raises(ModelFileError, match="policy is 3D"):
        SpeedProfile.from_config(cfg, 3)


def test_bad_learned_speed_settings_raise():
    with pytest.raises(SettingsError, match="learned_speed_hidden"):
        SpeedSettings(learned_speed_hidden=())
    with pytest.raises(SettingsError, match="learned_speed_floor"):
        SpeedSettings(learned_speed_floor=0.0)
    with pytest.raises(SettingsError, match="learned_speed_steps"):
        SpeedSettings(learned_speed_steps=0)
    with pytest.raises(SettingsError, match="LearnedSpeed"):
        SpeedProfile(1.0, 1.0, None, "not a network")  # type: ignore[arg-type]
    with pytest.raises(SettingsError, match="one output"):
        LearnedSpeed([(np.ones((3, 2)), np.zeros(3)), (np.ones((2, 3)), np.zeros(2))], 1.0, 0.1)
