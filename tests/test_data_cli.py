"""``lyapunov-policy split`` and ``inspect`` through ``main([...])``.

The module is added to the parser's command modules here (a monkeypatch of
``COMMAND_MODULES``) until ``cli/main.py`` registers it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import lyapunov_policy.cli.main as cli_main
from lyapunov_policy.avoidance.modulation import avoid
from lyapunov_policy.cli import data
from lyapunov_policy.demos.dataset import Demonstrations, load_demonstrations
from lyapunov_policy.evaluation.rollout import rollout
from lyapunov_policy.learning.seds.fit import fit_seds
from lyapunov_policy.scene.scene import parse_scene
from tests.scenes import block_scene
from tests.test_cli import BLOCK


@pytest.fixture(autouse=True)
def registered(monkeypatch):
    if data not in cli_main.COMMAND_MODULES:
        monkeypatch.setattr(cli_main, "COMMAND_MODULES", (*cli_main.COMMAND_MODULES, data))


def run(argv: list[str], capsys) -> tuple[int, str, str]:
    code = cli_main.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def straight_demos(k: int = 10) -> Demonstrations:
    """k straight lines to the block scene's goal, 0.1 s apart."""
    scene = parse_scene(block_scene(), "<block>")
    trajs = []
    for i in range(k):
        start = np.array([0.1, 0.05 + 0.04 * i])
        s = np.linspace(0, 1, 6)[:, None]
        p = start + s * (scene.goal - start)
        v = np.vstack([np.diff(p, axis=0) / 0.1, np.zeros((1, 2))])
        trajs.append((p, v))
    return Demonstrations.from_trajectories(trajs, scene.goal, 0.1, scene=scene.source)


@pytest.fixture
def demos_file(tmp_path: Path) -> Path:
    return straight_demos().save(tmp_path / "demos.npz")


# -- split ----------------------------------------------------------------------------------------


def test_split_writes_both_parts_like_the_dataset_split(tmp_path, demos_file, capsys) -> None:
    train, held = tmp_path / "train.npz", tmp_path / "held.npz"
    argv = ["split", str(demos_file), "--fraction", "0.3", "--seed", "4", "-o", str(train)]
    code, out, _ = run([*argv, "--holdout", str(held)], capsys)
    assert code == 0 and "10 trajectories -> 7 for training" in out and "3 held out" in out
    ref_train, ref_held = straight_demos().split(0.3, seed=4)
    np.testing.assert_array_equal(load_demonstrations(train).positions, ref_train.positions)
    np.testing.assert_array_equal(load_demonstrations(held).positions, ref_held.positions)


def test_split_json(tmp_path, demos_file, capsys) -> None:
    argv = ["split", str(demos_file), "-o", str(tmp_path / "a.npz")]
    code, out, _ = run([*argv, "--holdout", str(tmp_path / "b.npz"), "--json"], capsys)
    summary = json.loads(out)
    assert code == 0 and summary["training"]["trajectories"] == 8
    assert summary["holdout"]["trajectories"] == 2 and summary["seed"] == 0


@pytest.mark.parametrize("fraction", ["0", "1", "1.5", "nan"])
def test_split_rejects_a_bad_fraction(tmp_path, demos_file, fraction, capsys) -> None:
    argv = ["split", str(demos_file), "--fraction", fraction, "-o", str(tmp_path / "a.npz")]
    try:
        code = cli_main.main([*argv, "--holdout", str(tmp_path / "b.npz")])
    except SystemExit as exc:  # argparse's own range check
        code = int(exc.code or 0)
    assert code == 2
    assert not (tmp_path / "a.npz").exists()


def test_split_refuses_to_overwrite_its_input(tmp_path, demos_file, capsys) -> None:
    argv = ["split", str(demos_file), "-o", str(demos_file), "--holdout", str(tmp_path / "b.npz")]
    code, _, err = run(argv, capsys)
    assert code == 2 and err.count("\n") == 1 and "error:" in err


# -- inspect --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def seds_model(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("models")
    policy = fit_seds(straight_demos(), components=2, max_iterations=20).policy
    policy.save(out / "seds.lp")
    return out / "seds.lp"


def test_inspect_a_dataset(demos_file, capsys) -> None:
    code, out, _ = run(["inspect", str(demos_file), "--json"], capsys)
    info = json.loads(out)
    assert code == 0 and info["type"] == "demonstrations"
    assert (info["trajectories"], info["points"], info["dimension"]) == (10, 60, 2)
    assert info["dt"] == 0.1 and info["goal"] == [0.9, 0.5] and info["scene"] == "block"
    code, out, _ = run(["inspect", str(demos_file)], capsys)
    assert code == 0 and "trajectories: 10" in out and "scene: block" in out


def test_inspect_models(tmp_path, seds_model, capsys) -> None:
    code, out, _ = run(["inspect", str(seds_model), "--json"], capsys)
    info = json.loads(out)
    assert code == 0 and info["kind"] == "seds" and info["components"] == 2
    assert info["dimension"] == 2 and info["goal"] == [0.9, 0.5]
    assert info["size_bytes"] == seds_model.stat().st_size and "settings" in info
    scene = parse_scene(block_scene(), "<block>")
    from lyapunov_policy.policy import load_policy

    modulated = avoid(load_policy(seds_model), scene)
    modulated.save(tmp_path / "mod.lp")
    code, out, _ = run(["inspect", str(tmp_path / "mod.lp"), "--json"], capsys)
    info = json.loads(out)
    assert info["kind"] == "modulated" and info["scene"] == "block"
    assert info["nominal"]["kind"] == "seds" and info["nominal"]["components"] == 2


def test_inspect_a_lyapunov_model(tmp_path, capsys) -> None:
    from lyapunov_policy.learning.train import train

    result = train(straight_demos(4), hidden=(8, 8), epochs=3)
    result.policy.save(tmp_path / "v.lp")
    code, out, _ = run(["inspect", str(tmp_path / "v.lp"), "--json"], capsys)
    info = json.loads(out)
    assert code == 0 and info["kind"] == "lyapunov" and info["hidden_widths"] == [8, 8]
    assert info["parameters"] == 2 * 8 + 8 + 8 * 8 + 8 + 8 + 1
    assert info["training_state"] is True and info["training_status"] == result.status
    result.policy.save(tmp_path / "run.lp", inference_only=True)
    info = json.loads(run(["inspect", str(tmp_path / "run.lp"), "--json"], capsys)[1])
    assert info["training_state"] is False and info["inference_only"] is True


def test_inspect_rollouts(tmp_path, seds_model, capsys) -> None:
    from lyapunov_policy.policy import load_policy

    scene = parse_scene(block_scene(), "<block>")
    r = rollout(load_policy(seds_model), scene, scene.valid_starts()[:5], steps=50)
    r.save(tmp_path / "r.npz")
    code, out, _ = run(["inspect", str(tmp_path / "r.npz"), "--json"], capsys)
    info = json.loads(out)
    assert code == 0 and info["type"] == "rollouts" and info["runs"] == 5
    assert info["steps"] == 50 and info["outcomes"] == r.summary()


def test_inspect_a_certificate(tmp_path, capsys) -> None:
    from lyapunov_policy.guarantees.certify import certify
    from tests.guarantees.test_certify import random_policy

    scene = parse_scene(BLOCK, "<block>")
    cert = certify(random_policy(scene), scene, depth=1, cell_size=0.25)
    cert.save(tmp_path / "certificate.json")
    code, out, _ = run(["inspect", str(tmp_path / "certificate.json"), "--json"], capsys)
    info = json.loads(out)
    assert code == 0 and info["type"] == "certificate" and info["counts"] == cert.counts()
    assert info["leaves"] == len(cert.status) and info["scene"] == cert.scene_name


@pytest.mark.parametrize(
    ("name", "content", "match"),
    [
        ("notes.txt", b"hello", "cannot inspect a .txt file"),
        ("model.lp", b"not safetensors", "not a readable policy file"),
        ("data.npz", b"garbage", "cannot read as .npz"),
        ("other.json", b'{"a": 1}', "not a certificate"),
        ("broken.json", b"{", "not valid JSON"),
    ],
)
def test_inspect_anything_else_is_a_one_line_error(tmp_path, name, content, match, capsys):
    (tmp_path / name).write_bytes(content)
    code, out, err = run(["inspect", str(tmp_path / name)], capsys)
    assert code == 2 and out == "" and err.count("\n") == 1 and match in err


def test_inspect_an_npz_of_something_else(tmp_path, capsys) -> None:
    np.savez(tmp_path / "x.npz", a=np.zeros(3))
    code, _, err = run(["inspect", str(tmp_path / "x.npz")], capsys)
    assert code == 2 and "neither a demonstrations nor a rollouts file (arrays: a)" in err
    code, _, err = run(["inspect", str(tmp_path / "missing.lp")], capsys)
    assert code == 2 and "no such file" in err
