"""The command line: every test that drives ``lyapunov-policy`` through ``main([...])``.

Grouped by subcommand in pipeline order: the parser itself (``--help``), ``scene``,
``collect``/``plot-demos``, ``train``, ``rollout``/``plot-field``,
``evaluate``/``reproduce``/``plot-mse``, ``lasa``, then ``falsify``/``certify``/``refine``.
The library behind each subcommand is tested in the stage's own test package; the tiny models,
datasets and scenes these tests share with those come from :mod:`tests.conftest`,
:mod:`tests.scenes` or the stage test module's helpers.
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from lyapunov_policy import Demonstrations, load_demonstrations, load_policy
from lyapunov_policy.avoidance.modulation import avoid
from lyapunov_policy.cli.guarantees import CERTIFY_BOUNDS
from lyapunov_policy.cli.main import build_parser, main
from lyapunov_policy.evaluation.rollout import load_rollouts
from lyapunov_policy.guarantees.certify import BOUNDS
from lyapunov_policy.scene.scene import load_scene
from tests.conftest import REFINE_BLOCK
from tests.evaluation.test_rollout import attractor
from tests.guarantees.test_certify import random_policy
from tests.guarantees.test_falsify import planted
from tests.scenes import SMALL, block_scene

#: The block scene the falsify and certify tests write out (parsed: the ``block`` fixture).
BLOCK = block_scene()

#: The subcommands in pipeline order (a parser may add more; each must still be listed).
PIPELINE = (
    "scene",
    "collect",
    "plot-demos",
    "train",
    "rollout",
    "plot-field",
    "evaluate",
    "reproduce",
    "plot-mse",
    "lasa",
    "falsify",
    "certify",
    "refine",
)


def subcommands() -> list[str]:
    """Every subcommand the parser knows, in the order it registers them."""
    parser = build_parser()
    (sub,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return list(sub.choices)


# -- the parser ------------------------------------------------------------------------------------


def test_help_lists_every_subcommand(capsys) -> None:
    names = subcommands()
    assert [n for n in names if n in PIPELINE] == list(PIPELINE)  # all there, in pipeline order
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith("usage: lyapunov-policy")
    for name in names:
        assert f"    {name}" in text, name


@pytest.mark.parametrize("command", subcommands())
def test_every_subcommand_help_exits_0(command, capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main([command, "--help"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.startswith(f"usage: lyapunov-policy {command}")


# -- scene -----------------------------------------------------------------------------------------


def test_cli_scene_prints_the_summary(capsys) -> None:
    assert main(["scene", "hallway"]) == 0
    text = capsys.readouterr().out
    scene = load_scene("hallway")
    assert text.startswith("scene 'hallway' (builtin:hallway): 2D, goal [0.9, 0.1]")
    for o in scene.obstacles:
        assert f"obstacle {o.name!r}" in text
    assert f"{len(scene.valid_starts())} valid start cells" in text


def test_cli_scene_names_curved_shapes(capsys) -> None:
    scene = Path(__file__).parent.parent / "examples" / "scenes" / "round_ellipse.toml"
    assert main(["scene", str(scene), "--json"]) == 0
    out = capsys.readouterr().out
    shapes = json.loads(out[out.index("{") :])["shapes"]
    assert shapes["disc"] == "circle, radius 0.15 m"
    assert shapes["pill"] == "capsule, radius 0.05 m"
    assert shapes["egg"] == "ellipse, semi-axes [0.16, 0.06] m"
    assert shapes["robot"] == "4 vertices"


# -- collect, plot-demos ---------------------------------------------------------------------------


def test_cli_collect_and_plot_demos(tmp_path, capsys):
    out = tmp_path / "demos.npz"
    png = tmp_path / "demos.png"
    assert main(["collect", "hallway", "-o", str(out), "--limit", "3", "--workers", "1",
                 "--quiet"]) == 0  # fmt: skip
    assert "saved 3 demonstrations" in capsys.readouterr().out
    demos = load_demonstrations(out)
    assert demos.n_trajectories == 3 and demos.metadata["n_starts"] == 3
    assert main(["plot-demos", str(out), "-o", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demos.npz", "demos.png"]


def test_cli_reports_bad_input(tmp_path, capsys):
    assert main(["collect", "no_such_scene", "-o", str(tmp_path / "x.npz")]) == 2
    assert "no such scene file" in capsys.readouterr().err
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    assert main(["plot-demos", str(bad), "-o", str(tmp_path / "x.png")]) == 2
    assert "cannot read" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["collect", "hallway", "-o", str(tmp_path / "x.npz"), "--limit", "0"])


def test_ctrl_c_during_collection_leaves_no_file(tmp_path, monkeypatch, capsys):
    import lyapunov_policy.demos.collect as collect_module

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(collect_module, "solve_starts", interrupted)
    out = tmp_path / "demos.npz"
    assert main(["collect", "hallway", "-o", str(out), "--limit", "2", "--quiet"]) == 130
    assert "interrupted" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


# -- train -----------------------------------------------------------------------------------------


@pytest.mark.filterwarnings("ignore:Lyapunov training ended:RuntimeWarning")
def test_cli_train_writes_a_loadable_model(demos, tmp_path: Path, capsys) -> None:
    data = demos.save(tmp_path / "demos.npz")
    out = tmp_path / "model.lp"
    argv = ["train", str(data), "-o", str(out), "--epochs", "40", "--threads", "1", "--quiet"]
    code = main(argv)
    printed = capsys.readouterr().out
    policy = load_policy(out)
    assert policy.kind == "lyapunov" and "status" in printed and "violations" in printed
    assert code == (1 if policy.info["status"] == "violated" else 0)
    assert np.all(np.isfinite(policy(demos.positions)))
    # Resume from the file.
    assert main([*argv, "--resume", str(out)]) in (0, 1)
    assert load_policy(out).info["epochs"] == 80
    # Options that belong to the other method are refused (exit 2, no model written).
    bad = tmp_path / "bad.lp"
    assert main(["train", str(data), "-o", str(bad), "--method", "seds", "--epochs", "3"]) == 2
    assert main(["train", str(data), "-o", str(bad), "--components", "3"]) == 2
    assert not bad.exists()
    # --method seds goes through training.train(method="seds").
    seds_out = tmp_path / "seds.lp"
    argv_seds = ["train", str(data), "-o", str(seds_out), "--method", "seds", "--components", "2"]
    assert main([*argv_seds, "--quiet"]) == 0
    assert load_policy(seds_out).kind == "seds"


@pytest.mark.filterwarnings("ignore:Lyapunov training ended:RuntimeWarning")
def test_cli_train_exits_1_when_violated(tmp_path: Path, capsys) -> None:
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.1], [0.0, 0.0], [2.0, 0.0]])
    loop = Demonstrations.from_trajectories(
        [(pos, np.vstack([np.diff(pos, axis=0), [[0.0, 0.0]]]))], [2.0, 0.0], 1.0
    )
    data = loop.save(tmp_path / "loop.npz")
    out = tmp_path / "loop.lp"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        code = main(
            ["train", str(data), "-o", str(out), "--epochs", "3", "--threads", "1", "--quiet"]
        )
    assert code == 1
    assert "not a valid Lyapunov policy" in capsys.readouterr().err
    assert load_policy(out).info["status"] == "violated"


# -- rollout, plot-field ---------------------------------------------------------------------------


def test_cli_rollout_and_plot_field(tmp_path, capsys) -> None:
    scene = load_scene("hallway")
    model = attractor(scene).save(tmp_path / "attractor.lp")
    out = tmp_path / "runs.npz"
    rc = main(
        ["rollout", str(model), "--scene", "hallway", "--avoid", "--steps", "800", "-o", str(out)]
    )
    assert rc == 0
    text = capsys.readouterr().out
    runs = load_rollouts(out)
    s = runs.summary()
    assert f"reached {s['reached']}, collided {s['collided']}, stuck {s['stuck']}" in text
    assert len(runs) == len(scene.valid_starts()) and runs.steps == 800
    assert s["collided"] == 0
    png = tmp_path / "field.png"
    rc = main(
        [
            *("plot-field", str(model), "--scene", "hallway", "--avoid", "--influence", "0.1"),
            *("--rollouts", str(out), "--resolution", "40", "-o", str(png)),
        ]
    )
    assert rc == 0 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a modulated model carries its scene; --avoid on it is an error
    mod = avoid(attractor(scene), scene).save(tmp_path / "mod.lp")
    rc = main(["rollout", str(mod), "--starts", "grid", "--summary-only", "-o", str(out)])
    assert rc == 0 and load_rollouts(out).positions is None
    assert main(["rollout", str(mod), "--avoid", "-o", str(out)]) == 2
    assert "already modulated" in capsys.readouterr().err
    assert main(["rollout", str(model), "-o", str(out)]) == 2  # no scene anywhere
    assert "pass --scene" in capsys.readouterr().err
    assert (
        main(["rollout", str(model), "--scene", "hallway", "--basis", "reference", "-o", "x"]) == 2
    )
    assert "only apply with --avoid" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["rollout", str(model), "--scene", "hallway", "--dt", "-1", "-o", str(out)])


# -- evaluate, reproduce, plot-mse -----------------------------------------------------------------


def test_plot_mse_across_outdirs(reproduce_run, tmp_path):
    _, out, _ = reproduce_run
    png = tmp_path / "mse.png"
    assert main(["plot-mse", str(out), str(out / "unit_mse.npz"), "-o", str(png)]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert main(["plot-mse", str(tmp_path), "-o", str(png)]) == 2


def test_cli_reports_bad_scene(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(SMALL.replace("dimension = 2", "dimension = 5"))
    assert main(["reproduce", str(bad), "-o", str(tmp_path / "o")]) == 2
    assert "key 'dimension'" in capsys.readouterr().err


def test_cli_reproduce_refuses_flags_a_moving_scene_cannot_honour(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["reproduce", "hallway_moving", "--outdir", str(out), "--guarantees"]) == 2
    err = capsys.readouterr().err
    assert "--guarantees: not available for scene 'hallway_moving'" in err
    assert not out.exists() or not any(out.iterdir())


# -- lasa ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("lasa")
    with warnings.catch_warnings():  # quick budgets leave the Lyapunov constraints violated
        warnings.filterwarnings(
            "ignore", message="Lyapunov training ended", category=RuntimeWarning
        )
        code = main(["lasa", "-o", str(out), "--quick", "--no-progress"])
    return code, out


def test_quick_run_writes_parseable_outputs(quick_run):
    code, out = quick_run
    assert code == 0

    def no_nan(token):
        raise AssertionError(f"lasa.json contains {token}")

    data = json.loads((out / "lasa.json").read_text(), parse_constant=no_nan)
    assert data["complete"] is True and data["config"]["quick"] is True
    assert data["config"]["shapes"] == ["Angle", "CShape"]
    assert data["config"]["train_demos"] == [1, 2, 3, 4] and data["config"]["test_demos"] == [
        5,
        6,
        7,
    ]
    assert data["config"]["settings"]["train_trim_speed"] > 0  # the pen-down phase is trimmed
    assert data["config"]["method_settings"]["lyapunov"]["guide_points"] > 0
    for method in ("lyapunov", "seds"):
        rows = data["results"][method]
        assert set(rows) == {"Angle", "CShape"}
        for row in rows.values():
            assert [d["demo"] for d in row["per_demo"]] == [5, 6, 7]
            for key in ("dtw", "swept_area", "frechet", "velocity_rmse"):
                assert row[key] > 0 and np.isfinite(row[key])
            assert 0 <= row["unit_vector_mse"] <= 4
            assert row["grid_starts"] == 36 and 0 <= row["spurious"] <= 36
            assert row["spurious_stalled"] + row["spurious_slow"] == row["spurious"]
            assert row["train_time"] > 0 and row["status"] in ("converged", "budget", "violated")
            assert row["speed"]["max_speed"] > 0
        summ = data["summary"][method]
        assert summ["dtw"] == pytest.approx(np.mean([r["dtw"] for r in rows.values()]))
        assert summ["spurious_total"] == sum(r["spurious"] for r in rows.values())
        assert (
            summ["spurious_stalled_total"] + summ["spurious_slow_total"] == summ["spurious_total"]
        )
    md = (out / "lasa.md").read_text()
    assert "## lyapunov" in md and "## seds" in md and "| Angle |" in md and "**mean**" in md
    assert "fitted" in md  # the speed variant is reported
    assert "stalled / slow" in md and "still moving when the time ran out" in md
    for method in ("lyapunov", "seds"):
        png = (out / f"lasa_{method}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert not list(out.glob(".*"))  # no temporary files left behind


def test_cli_rejects_bad_selections(tmp_path, capsys):
    assert main(["lasa", "-o", str(tmp_path), "--shapes", "Angel", "--quick"]) == 2
    assert "did you mean Angle" in capsys.readouterr().err
    assert main(["lasa", "-o", str(tmp_path), "--methods", "gmr", "--quick"]) == 2
    assert "unknown method" in capsys.readouterr().err
    assert main(["lasa", "-o", str(tmp_path), "--train-demos", "0-3", "--quick"]) == 2
    assert "1-based" in capsys.readouterr().err
    assert not (tmp_path / "lasa.json").exists()


# -- falsify, certify, refine ----------------------------------------------------------------------


def test_cli_falsify_exit_status_and_report(block, tmp_path):
    scene_file = tmp_path / "block.toml"
    scene_file.write_text(BLOCK)
    bad = planted(block, [([1.0, 0.0], -0.6, -0.4, 2.0, 40.0)]).save(tmp_path / "bad.lp")
    out = tmp_path / "cex.json"
    args = ["--scene", str(scene_file), "--grid-step", "0.05", "--max-rollouts", "50"]
    assert main(["falsify", str(bad), *args, "-o", str(out)]) == 1
    assert json.loads(out.read_text())["counts"]["nonpositive"] > 0


def test_cli_certify_writes_json_and_figure(block, tmp_path):
    pol = random_policy(block, (8,), gain=0.1)
    model = pol.save(tmp_path / "m.lp")
    scene_file = tmp_path / "block.toml"
    scene_file.write_text(BLOCK)
    out = tmp_path / "cert"
    rc = main(
        ["certify", str(model), "--scene", str(scene_file), "-o", str(out), "--depth", "2",
         "--cell-size", "0.125", "--quiet"]
    )  # fmt: skip
    assert rc == 0
    summary = json.loads((out / "certificate_summary.json").read_text())
    assert summary["certified_fraction"] > 0.9
    assert summary["certified_fraction_lower"] <= summary["certified_fraction"]
    assert summary["info"]["bound"] == "taylor"
    assert CERTIFY_BOUNDS == BOUNDS
    assert (out / "certificate.json").is_file() and (out / "certificate.png").stat().st_size > 0


@pytest.mark.filterwarnings("ignore:Lyapunov training ended")
def test_cli_refine_writes_model_and_report(refine_start, tmp_path):
    demos, policy = refine_start
    model = policy.save(tmp_path / "m.lp")
    demo_file = demos.save(tmp_path / "d.npz")
    scene_file = tmp_path / "block.toml"
    scene_file.write_text(REFINE_BLOCK)
    out, report, new_demos = tmp_path / "r.lp", tmp_path / "r.json", tmp_path / "d2.npz"
    rc = main(
        ["refine", str(model), "--scene", str(scene_file), "--demos", str(demo_file),
         "-o", str(out), "--rounds", "1", "--max-starts", "2", "--epochs", "5",
         "--grid-step", "0.1", "--max-rollouts", "40", "--report", str(report),
         "--demos-output", str(new_demos), "--quiet"]
    )  # fmt: skip
    assert rc == 0
    assert load_policy(out).kind == "lyapunov"
    data = json.loads(report.read_text())
    assert data["demonstrations"] == load_demonstrations(new_demos).n_trajectories
    assert len(data["rounds"]) == 1
