"""Model files remember their scene, and the commands refuse a scene that does not match; the
``rollout`` and ``evaluate`` exit codes gate CI (0 clean, 1 a run collided or did not reach the
goal, 2 a bad input)."""

from __future__ import annotations

import hashlib
import warnings
from pathlib import Path

import pytest

from lyapunov_policy import parse_scene
from lyapunov_policy.cli.main import main
from lyapunov_policy.errors import SceneMismatchError, SceneMismatchWarning
from lyapunov_policy.learning.train import train
from lyapunov_policy.policy import (
    AttractorPolicy,
    SpeedProfile,
    check_scene,
    load_policy,
    scene_fingerprint,
)
from tests.deploy.conftest import SCENE, SCENE_3D_TEXT, SCENE_TEXT, demonstrations

MOVED_GOAL = SCENE_TEXT.replace("goal = [0.8, 0.2]", "goal = [0.2, 0.8]")
MOVED_BLOCK = SCENE_TEXT.replace("center = [0.45, 0.5]", "center = [0.45, 0.55]")
RENAMED = SCENE_TEXT.replace('name = "deploy"', 'name = "renamed"')
# the same scene without obstacles: the attractor runs straight through where the block was
EMPTY = SCENE_TEXT.split("[[obstacles]]")[0]


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A SEDS model trained on the deploy scene's demonstrations, those demonstrations, an
    attractor model (no scene record: an "old" file), a 3D attractor, and scene files."""
    root = tmp_path_factory.mktemp("match")
    demos = demonstrations()
    seds = train(demos, "seds", components=2, seed=0, progress=False, max_iterations=40).policy
    speed = SpeedProfile.for_scene(SCENE.velocity_limit, SCENE.scale)
    out = {
        "seds": seds.save(root / "seds.lp"),
        "demos": demos.save(root / "demos.npz"),
        "attractor": AttractorPolicy(SCENE.goal, speed).save(root / "attractor.lp"),
        "attractor3d": AttractorPolicy([0.8, 0.2, 0.5], SpeedProfile(0.3, 0.05)).save(
            root / "a3.lp"
        ),
    }
    for name, text in (
        ("scene", SCENE_TEXT),
        ("moved_goal", MOVED_GOAL),
        ("moved_block", MOVED_BLOCK),
        ("renamed", RENAMED),
        ("empty", EMPTY),
        ("scene3d", SCENE_3D_TEXT),
    ):
        out[name] = root / f"{name}.toml"
        out[name].write_text(text)
    return out


# -- the record and check_scene ---------------------------------------------------------------


def test_trained_model_records_its_scene(files) -> None:
    policy = load_policy(files["seds"])
    record = policy.trained_on
    assert record is not None and record["name"] == "deploy" and record["dimension"] == 2
    assert record["goal"] == SCENE.goal.tolist()
    assert record["fingerprint"] == scene_fingerprint(SCENE)
    assert load_policy(files["attractor"]).trained_on is None  # an old file: no record


def test_fingerprint_covers_geometry_and_goal_not_the_name() -> None:
    fps = {t: scene_fingerprint(parse_scene(t)) for t in (SCENE_TEXT, MOVED_BLOCK, MOVED_GOAL)}
    assert len(set(fps.values())) == 3
    assert scene_fingerprint(parse_scene(RENAMED)) == fps[SCENE_TEXT]


MISMATCHES = {
    # scene text -> (error or warning, words of the message)
    "moved_goal": (SceneMismatchError, "differs from the goal"),
    "scene3d": (SceneMismatchError, "is 3D"),
    "moved_block": (SceneMismatchWarning, "differs from the scene 'deploy'"),
}


@pytest.mark.parametrize("model", ["seds", "attractor"])
@pytest.mark.parametrize("case", sorted(MISMATCHES))
def test_check_scene(files, model: str, case: str) -> None:
    policy = load_policy(files[model])
    scene = parse_scene(files[case].read_text())
    kind, words = MISMATCHES[case]
    if kind is SceneMismatchWarning:
        if model == "attractor":  # no record: only the goal and dimension can be checked
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                check_scene(policy, scene)
            return
        with pytest.warns(SceneMismatchWarning, match=words):
            check_scene(policy, scene)
        return
    with pytest.raises(SceneMismatchError, match=words) as info:
        check_scene(policy, scene)
    if case == "moved_goal":
        assert "--scene-mismatch ok" in str(info.value)
        with pytest.warns(SceneMismatchWarning, match=words):
            check_scene(policy, scene, allow_mismatch=True)
    else:  # another dimension cannot be overridden
        with pytest.raises(SceneMismatchError):
            check_scene(policy, scene, allow_mismatch=True)


def test_same_scene_and_renamed_scene_pass_silently(files) -> None:
    policy = load_policy(files["seds"])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_scene(policy, SCENE)
        check_scene(policy, parse_scene(RENAMED))


# -- the commands -----------------------------------------------------------------------------


def _argv(command: str, files: dict[str, Path], model: str, scene: str, out: Path) -> list[str]:
    m, s = str(files[model]), str(files[scene])
    return {
        "rollout": ["rollout", m, "--scene", s, "--steps", "50", "-o", str(out / "r.npz")],
        "plot-field": ["plot-field", m, "--scene", s, "--resolution", "8", "-o",
                       str(out / "f.png")],
        "evaluate": ["evaluate", m, str(files["demos"]), "--scene", s, "--max-grid-starts", "4"],
        "falsify": ["falsify", m, "--scene", s, "--grid-step", "0.25", "--max-rollouts", "4"],
        "certify": ["certify", m, "--scene", s, "--depth", "0", "-o", str(out / "c"), "--quiet"],
        "refine": ["refine", m, "--scene", s, "--demos", str(files["demos"]), "-o",
                   str(out / "x.lp"), "--rounds", "0", "--quiet"],
    }[command]  # fmt: skip


COMMANDS = ("rollout", "plot-field", "evaluate", "falsify", "certify", "refine")


@pytest.mark.parametrize("scene", ["moved_goal", "scene3d"])
@pytest.mark.parametrize("command", COMMANDS)
def test_commands_refuse_a_mismatched_scene(files, command, scene, tmp_path, capsys) -> None:
    model = "attractor" if scene == "scene3d" else "seds"
    before = {k: digest(p) for k, p in files.items()}
    assert main(_argv(command, files, model, scene, tmp_path)) == 2
    err = capsys.readouterr().err
    assert err.count("error:") == 1 and "Traceback" not in err  # one line, no traceback
    assert ("goal" in err and "--scene-mismatch ok" in err) or "3D" in err
    assert list(tmp_path.iterdir()) == []  # nothing written
    assert {k: digest(p) for k, p in files.items()} == before  # inputs unchanged


def test_a_3d_model_with_a_2d_scene_is_one_line(files, tmp_path, capsys) -> None:
    argv = _argv("rollout", files, "attractor3d", "scene", tmp_path)
    assert main(argv) == 2
    assert "the policy is 3D" in capsys.readouterr().err


def test_evaluate_refuses_a_3d_dataset_on_a_2d_scene(files, tmp_path, capsys) -> None:
    argv = _argv("evaluate", files, "attractor3d", "scene3d", tmp_path)
    assert main(argv) == 2  # the 2D demonstrations on the 3D scene
    assert "demonstrations are 2D" in capsys.readouterr().err


def test_scene_mismatch_ok_overrides_the_goal_check(files, tmp_path, capsys) -> None:
    argv = [*_argv("rollout", files, "seds", "moved_goal", tmp_path), "--scene-mismatch", "ok"]
    with pytest.warns(SceneMismatchWarning):
        rc = main(argv)
    assert rc == 1  # it converges to its own goal: no run reaches the scene's
    assert "did not reach the goal" in capsys.readouterr().out


# -- exit codes -------------------------------------------------------------------------------


def test_rollout_exit_codes(files, tmp_path, capsys) -> None:
    out = tmp_path / "r.npz"
    clean = ["rollout", str(files["attractor"]), "--scene", str(files["empty"]), "-o", str(out)]
    assert main(clean) == 0
    assert "FAILED" not in capsys.readouterr().out
    # straight through the block: collisions
    crash = ["rollout", str(files["attractor"]), "--scene", str(files["scene"]), "-o", str(out)]
    assert main(crash) == 1
    text = capsys.readouterr().out
    assert "FAILED:" in text and "runs collided" in text
    assert out.is_file()  # the rollouts are still written
    short = [*clean, "--steps", "2"]
    assert main(short) == 1
    assert "did not reach the goal" in capsys.readouterr().out


def test_evaluate_exit_codes(files, tmp_path, capsys) -> None:
    base = ["evaluate", str(files["attractor"]), str(files["demos"]), "--max-grid-starts", "20"]
    assert main([*base, "--scene", str(files["empty"])]) == 0
    assert "FAILED" not in capsys.readouterr().err
    out = tmp_path / "m.json"
    assert main([*base, "--scene", str(files["scene"]), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert "FAILED:" in err and "collided" in err and out.is_file()


def test_help_documents_the_exit_codes(capsys) -> None:
    for command in ("rollout", "evaluate"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        text = " ".join(capsys.readouterr().out.split())
        assert "Exit status: 0" in text and "1 when some run collided" in text
        assert "--scene-mismatch" in text
