"""The conventions every subcommand shares (``cli/_conventions.py``): logging options,
``--json``, ``-o`` (a file) vs ``--outdir`` (a directory) with the deprecated spellings, help
texts naming every built-in scene, statuses in words, the modulation settings on the command
line, and the shelf run's counts and ``--demos`` shrinking."""

from __future__ import annotations

import argparse
import json
import logging
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from lyapunov_policy.avoidance.settings import PAPER, ModulationSettings
from lyapunov_policy.cli import _conventions as conv
from lyapunov_policy.cli.main import build_parser, main
from lyapunov_policy.experiments.arm_report import arm_report_data
from lyapunov_policy.log import get_logger
from lyapunov_policy.scene.scene import BUILTIN_SCENES, load_scene
from lyapunov_policy.settings import build_settings
from tests.evaluation.test_rollout import attractor
from tests.guarantees.test_certify import random_policy
from tests.scenes import block_scene


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    (sub,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


COMMANDS = _subparsers()


def minimal_argv(name: str) -> list[str]:
    """The command with a placeholder for each positional and required option."""
    argv = [name]
    p = COMMANDS[name]
    for a in p._actions:
        if not a.option_strings and a.dest != "help":
            argv.append("x")
        elif a.required:
            argv += [a.option_strings[-1], "x"]
    if "--outdir" in (p.get_default("_required") or ()):
        argv += ["--outdir", "x"]
    return argv


def parse(argv: list[str]) -> argparse.Namespace:
    parser = build_parser()
    args = parser.parse_args(argv)
    conv.check_required(parser, args)
    return args


# -- logging options on every command ------------------------------------------------------------


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_takes_quiet_verbose_log_level_and_json(command) -> None:
    base = minimal_argv(command)
    assert conv.log_level(parse(base)) == logging.INFO
    assert conv.log_level(parse([*base, "--quiet"])) == logging.WARNING
    assert conv.log_level(parse([*base, "--no-progress"])) == logging.WARNING  # old spelling
    assert conv.log_level(parse([*base, "-v"])) == logging.DEBUG
    assert conv.log_level(parse([*base, "--log-level", "error"])) == logging.ERROR
    assert parse([*base, "--json"]).json is True


def test_the_log_options_reach_the_library_logger(monkeypatch, capsys) -> None:
    """INFO on stdout by default, WARNING on stderr; --quiet hides INFO, -v shows DEBUG,
    --log-level ERROR hides warnings; --json sends everything else to stderr."""
    from lyapunov_policy.scene import scene as scene_module

    real = scene_module.load_scene
    log = get_logger("lyapunov_policy.scene.scene")

    def chatty(name):
        log.debug("a debug record")
        log.info("[reproduce] a progress line")
        log.warning("a warning")
        return real(name)

    monkeypatch.setattr(scene_module, "load_scene", chatty)
    assert main(["scene", "hallway"]) == 0
    out, err = capsys.readouterr()
    assert "[reproduce] a progress line" in out and "a warning" in err and "debug" not in out
    main(["scene", "hallway", "--quiet"])
    out, err = capsys.readouterr()
    assert "progress line" not in out and "a warning" in err
    main(["scene", "hallway", "-v"])
    assert "a debug record" in capsys.readouterr().out
    main(["scene", "hallway", "--log-level", "ERROR"])
    assert "a warning" not in capsys.readouterr().err
    main(["scene", "hallway", "--json"])
    out, err = capsys.readouterr()
    assert json.loads(out)["scene"] == "hallway" and "progress line" in err
    # the level is the library's default again after a command
    assert logging.getLogger("lyapunov_policy").level == logging.INFO


def test_library_progress_lines_are_log_records_with_the_old_text(capsys) -> None:
    from lyapunov_policy.experiments.stages import say

    say("training lyapunov", True)
    say("not shown", False)
    assert capsys.readouterr().out == "[reproduce] training lyapunov\n"


# -- --json: one object on stdout, nothing else ----------------------------------------------------


def _json(argv: list[str], capsys, code: int | None = 0) -> dict:
    """``main(argv + ["--json"])``: stdout must be one JSON object; ``code`` None: 0 or 1."""
    status = main([*argv, "--json"])
    assert status == code if code is not None else status in (0, 1)
    out = capsys.readouterr().out
    obj = json.loads(out)  # the whole of stdout is one JSON object
    assert isinstance(obj, dict) and obj["command"] == argv[0] and obj["exit_status"] == status
    return obj


@pytest.mark.filterwarnings("ignore:Lyapunov training ended")
def test_every_summary_command_prints_json_only(demos, tmp_path, capsys) -> None:
    t = tmp_path
    assert _json(["scene", "shelf"], capsys)["dimension"] == 3
    assert _json(["plot-scene", "hallway", "-o", str(t / "s.png")], capsys)["output"]
    data = str(demos.save(t / "d.npz"))
    s = _json(
        ["train", data, "--method", "seds", "--components", "2", "-o", str(t / "m.lp")], capsys
    )
    assert s["status"] in ("converged", "budget") and "usable model" in s["status_meaning"]
    assert _json(["split", data, "-o", str(t / "a.npz"), "--holdout", str(t / "b.npz")], capsys)
    assert _json(["inspect", str(t / "m.lp")], capsys)["kind"] == "seds"
    assert _json(["plot-demos", data, "-o", str(t / "d.png")], capsys)["demonstrations"] == 7
    hallway = load_scene("hallway")
    model = str(attractor(hallway).save(t / "a.lp"))
    runs = str(t / "r.npz")
    r = _json(["rollout", model, "--scene", "hallway", "--avoid", "--summary-only", "-o", runs],
              capsys)  # fmt: skip
    assert r["runs"] == len(hallway.valid_starts()) and r["starts"] == "grid"
    assert _json(["inspect", runs], capsys)["type"] == "rollouts"
    field = [
        "plot-field",
        model,
        "--scene",
        "hallway",
        "--resolution",
        "16",
        "-o",
        str(t / "f.png"),
    ]
    assert _json(field, capsys)["output"]
    assert _json(["export", model, "-o", str(t / "a.npz")], capsys)["format"] == "npz"
    assert _json(["strip", str(t / "m.lp"), "-o", str(t / "s.lp")], capsys)["size_bytes"] > 0
    block = load_scene_file(t)
    pol = str(random_policy(load_scene(block), (8,), gain=0.1).save(t / "c.lp"))
    c = _json(["certify", pol, "--scene", block, "--outdir", str(t / "cert"), "--depth", "1",
               "--cell-size", "0.25"], capsys)  # fmt: skip
    assert c["outdir"] == str(t / "cert") and "counts" in c
    f = _json(["falsify", pol, "--scene", block, "--grid-step", "0.1", "--max-rollouts", "5"],
              capsys, code=None)  # fmt: skip
    assert f["counterexamples"] >= 0
    # an error is one JSON object too
    e = _json(["scene", str(t / "missing.toml")], capsys, code=2)
    assert "no such scene file" in e["error"]


def load_scene_file(tmp: Path) -> str:
    path = tmp / "block.toml"
    path.write_text(block_scene())
    return str(path)


def test_reproduce_and_lasa_print_json_only(monkeypatch, tmp_path, capsys) -> None:
    """The plumbing of the long experiments, with the experiment itself stubbed out."""
    import lyapunov_policy.experiments.lasa as lasa
    import lyapunov_policy.experiments.reproduce as reproduce

    def fake_reproduce(scene, outdir, **kw):
        get_logger("lyapunov_policy.experiments.stages").info("[reproduce] working")
        print("a stray line")
        return SimpleNamespace(
            outdir=Path(outdir), metrics={"scene": scene.name, "models": {}}, files=[]
        )

    monkeypatch.setattr(reproduce, "reproduce", fake_reproduce)
    out = str(tmp_path / "run")
    s = _json(["reproduce", "hallway", "--outdir", out], capsys)
    assert s["outdir"] == out and s["report"].endswith("report.md")

    def fake_lasa(outdir, **kw):
        return SimpleNamespace(
            results={"summary": {}}, json_path="l.json", markdown_path="l.md", figure_paths=[]
        )

    monkeypatch.setattr(lasa, "run_lasa", fake_lasa)
    assert _json(["lasa", "--outdir", str(tmp_path / "l")], capsys)["outdir"]


# -- -o is a file, --outdir a directory; the old spellings still work, with a note -------------


def test_outdir_commands_take_outdir_and_the_old_spelling_with_a_note(capsys) -> None:
    for argv, old in (
        (["reproduce", "hallway"], "-o"),
        (["reproduce", "hallway"], "--output"),
        (["certify", "m.lp", "--scene", "hallway"], "-o"),
        (["lasa"], "-o"),
    ):
        assert parse([*argv, "--outdir", "d"]).outdir == "d"
        assert capsys.readouterr().err == ""
        assert parse([*argv, old, "d"]).outdir == "d"
        err = capsys.readouterr().err
        assert f"note: {old} is deprecated" in err and "use --outdir" in err
        assert len(err.strip().splitlines()) == 1
    assert parse(["certify", "m.lp", "--scene", "hallway"]).outdir == "certificate"
    with pytest.raises(SystemExit) as exc:
        parse(["reproduce", "hallway"])
    assert exc.value.code == 2
    assert "required: --outdir" in capsys.readouterr().err
    for name, p in COMMANDS.items():  # hidden: the help names --outdir only
        text = p.format_help()
        if "--outdir" in text:
            assert "-o OUTPUT" not in text and "--output" not in text, name


def test_o_is_a_file_everywhere(tmp_path, capsys) -> None:
    """Every ``-o/--output`` that is shown is a file: given a directory it is refused."""
    for name, p in COMMANDS.items():
        opts = {s for a in p._actions if a.help != argparse.SUPPRESS for s in a.option_strings}
        if "--outdir" in opts:
            assert "-o" not in opts, name
    hallway = load_scene("hallway")
    model = str(attractor(hallway).save(tmp_path / "a.lp"))
    assert main(["rollout", model, "--scene", "hallway", "-o", str(tmp_path)]) == 2
    assert "is a directory (a file is needed)" in capsys.readouterr().err


# -- help texts ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "command", ["scene", "collect", "plot-scene", "reproduce", "rollout", "evaluate", "certify"]
)
def test_help_lists_every_builtin_scene(command) -> None:
    text = " ".join(COMMANDS[command].format_help().split())
    assert ", ".join(BUILTIN_SCENES) in text and "shelf" in text


def test_rollout_says_which_grid(tmp_path, capsys) -> None:
    hallway = load_scene("hallway")
    model = str(attractor(hallway).save(tmp_path / "a.lp"))
    main(["rollout", model, "--scene", "hallway", "--summary-only", "-o", str(tmp_path / "r.npz")])
    out = capsys.readouterr().out
    assert "grid grid" not in out and "starts (valid cells of the demonstration grid)" in out


# -- statuses in words -----------------------------------------------------------------------------


def test_every_status_is_explained() -> None:
    from lyapunov_policy.control.result import RunStatus
    from lyapunov_policy.guarantees.certificate import STATUSES
    from lyapunov_policy.guarantees.falsify import KINDS

    budget = conv.explain("seds", "budget")
    assert budget.startswith("budget (") and "usable model" in budget
    assert "NOT a valid" in conv.explain("lyapunov", "violated")
    known = {
        "lyapunov": ("converged", "budget", "violated"),
        "seds": ("converged", "budget"),
        "refine": ("clean", "budget", "no_new_demonstrations"),
        "certificate": STATUSES,
        "falsify": KINDS,
        "run": RunStatus.__args__,
    }
    for kind, statuses in known.items():
        for status in statuses:
            assert conv.explain(kind, status) != status, (kind, status)
    assert "proven" in conv.explain_counts("certificate", {"certified": 3, "refuted": 0})


@pytest.mark.filterwarnings("ignore:Lyapunov training ended")
def test_train_prints_the_status_with_its_meaning(demos, tmp_path, capsys) -> None:
    data = str(demos.save(tmp_path / "d.npz"))
    argv = ["train", data, "--method", "seds", "--components", "2", "-o", str(tmp_path / "m.lp")]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "usable model" in out and ("status converged (" in out or "status budget (" in out)


# -- the modulation settings on the command line ---------------------------------------------


def test_avoidance_arguments_cover_every_setting() -> None:
    import dataclasses

    text = COMMANDS["rollout"].format_help()
    for f in dataclasses.fields(ModulationSettings):
        assert conv._option(f.name) in text, f.name
    for name in ("plot-field", "evaluate", "reproduce"):
        assert (
            "--step-bound" in COMMANDS[name].format_help()
            and "--paper" in COMMANDS[name].format_help()
        )


def test_avoidance_arguments_reach_modulation_settings() -> None:
    argv = [
        *("rollout", "m.lp", "--scene", "hallway", "--avoid", "-o", "r.npz"),
        *("--margin", "0.02", "--basis", "normal", "--influence", "inf", "--tail-effect"),
        *("--guard", "--max-inverse-gamma", "50", "--no-respect-velocity-limit", "--no-escape"),
        *("--escape-speed", "0.5", "--no-limits", "--no-step-bound", "--kappa", "0.25"),
        *("--modulation-dt", "0.01", "--references", "centroid"),
    ]
    got = conv.modulation_settings(parse(argv))
    want = ModulationSettings(
        margin=0.02, basis="normal", influence=math.inf, tail_effect=True, guard=True,
        max_inverse_gamma=50.0, respect_velocity_limit=False, escape=False, escape_speed=0.5,
        limits=False, step_bound=False, kappa=0.25, dt=0.01, references="centroid",
    )  # fmt: skip
    assert got == want
    # nothing given: the library's defaults; "auto" is a valid --influence
    assert conv.modulation_settings(parse(argv[:7])) == ModulationSettings()
    assert conv.modulation_overrides(parse([*argv[:7], "--influence", "auto"])) == {
        "influence": "auto"
    }


def test_paper_is_the_published_form() -> None:
    base = ["evaluate", "m.lp", "d.npz", "--scene", "hallway", "--avoid"]
    assert conv.modulation_overrides(parse([*base, "--paper"])) == PAPER
    assert conv.modulation_settings(parse([*base, "--paper"])) == ModulationSettings.paper()
    assert conv.modulation_settings(parse([*base, "--paper", "--kappa", "0.3"])) == build_settings(
        ModulationSettings, None, **{**PAPER, "kappa": 0.3}
    )


def test_avoidance_options_without_avoid_are_refused(tmp_path, capsys) -> None:
    model = str(attractor(load_scene("hallway")).save(tmp_path / "a.lp"))
    argv = ["rollout", model, "--scene", "hallway", "--no-escape", "-o", str(tmp_path / "r.npz")]
    assert main(argv) == 2
    assert "--escape only apply with --avoid" in capsys.readouterr().err
    assert main([*argv[:-2], "--paper", "-o", str(tmp_path / "r.npz")]) == 2
    assert "--paper" in capsys.readouterr().err


def test_rollout_uses_the_given_modulation(tmp_path, monkeypatch) -> None:
    import lyapunov_policy.avoidance.modulation as modulation

    seen = {}
    real = modulation.avoid

    def spy(policy, scene, **kw):
        seen.update(kw)
        return real(policy, scene, **kw)

    monkeypatch.setattr(modulation, "avoid", spy)
    model = str(attractor(load_scene("hallway")).save(tmp_path / "a.lp"))
    argv = ["rollout", model, "--scene", "hallway", "--avoid", "--paper", "--summary-only"]
    assert main([*argv, "--steps", "20", "-o", str(tmp_path / "r.npz")]) in (0, 1)
    assert seen == PAPER


# -- the shelf run ---------------------------------------------------------------------------------


def _shelf_metrics(runs: int, pushed: dict[str, int], asked: int = 20) -> dict:
    track = {"runs": runs, "reached": runs, "reached_fraction": 1.0, "collided": 0,
             "contacts_by_part": {}, "max_tracking_error_m": 0.001}  # fmt: skip
    sim = {"backend": "mujoco", "perturbed_starts": [[0.0, 0.0, 0.0]] * runs}
    for m, n in pushed.items():
        sim[m] = {"perturbed": track | {"pushed_runs": n}}
    return {
        "robot": "meca500", "date": "today", "library_version": "0", "machine": "m",
        "demonstrations": {"grid_starts": 1284, "training": 3, "validation": 1,
                           "collection": {"succeeded": 4, "starts": 4, "wall_time_s": 1.0,
                                          "workers": 1, "min_clearance_m": 0.01}},
        "models": {m: {"status": "budget", "wall_time_s": 1.0} for m in pushed},
        "results": {}, "simulation": sim, "rendering": "off", "wall_times_s": {"total_s": 60.0},
        "settings": {"perturbation_m": 0.05, "perturb_step": 30, "perturb_runs": asked},
    }  # fmt: skip


def test_shelf_report_counts_the_pushed_runs_that_ran() -> None:
    data = arm_report_data(load_scene("shelf"), _shelf_metrics(4, {"lyapunov": 4, "seds": 3}), [])
    assert data["push_runs"] == 4  # not the 20 asked for: only 4 random starts existed
    assert data["pushed"] == "lyapunov 4, seds 3"


def test_demos_caps_the_task_space_evaluation() -> None:
    from lyapunov_policy.experiments.reproduce_arm import _evaluation_defaults
    from lyapunov_policy.experiments.stages import ArmReproduceSettings

    assert _evaluation_defaults(ArmReproduceSettings())["max_grid_starts"] == 2000
    assert _evaluation_defaults(ArmReproduceSettings(demos=60))["max_grid_starts"] == 600


def test_cli_hands_demos_and_random_starts_to_the_arm_run(monkeypatch, tmp_path) -> None:
    import lyapunov_policy.experiments.reproduce_arm as arm

    seen: dict = {}

    def fake(scene, outdir, **kw):
        seen.update(kw)
        return SimpleNamespace(outdir=Path(outdir), metrics={}, files=[])

    monkeypatch.setattr(arm, "reproduce_arm", fake)
    argv = ["reproduce", "shelf", "--outdir", str(tmp_path), "--demos", "60"]
    assert main([*argv, "--random-starts", "10", "--quiet"]) == 0
    assert seen["demos"] == 60 and seen["random_starts"] == 10 and seen["progress"] is False


def test_reproduce_shelf_demos_shrinks_the_whole_run(tmp_path, monkeypatch) -> None:
    """``--demos N --random-starts R`` simulates from the N planned starts (not all ~1284 grid
    starts), R random starts, at most R pushed runs, and evaluates on at most 10 N dense
    starts; the report counts what ran. The CLI hands --demos and --random-starts through."""
    pytest.importorskip("mujoco")
    import lyapunov_policy.experiments.reproduce_arm as arm

    seen: dict = {}
    real = arm.simulate

    def spy(scene, robot, policies, grid, random, *rest):
        seen.update(grid=len(grid), random=len(random))
        return real(scene, robot, policies, grid, random, *rest)

    monkeypatch.setattr(arm, "simulate", spy)
    out = tmp_path / "shelf"
    res = arm.reproduce_arm(
        "shelf", out, demos=3, workers=1, methods=("seds",), seds={"max_iterations": 30},
        random_starts=2, animation=False, progress=False,
    )  # fmt: skip
    m = res.metrics
    assert seen == {"grid": 3, "random": 2}
    assert m["demonstrations"]["planned_starts"] == 3 and m["demonstrations"]["grid_starts"] > 1000
    assert m["simulation"]["seds"]["avoid_grid"]["runs"] == 3
    assert m["simulation"]["seds"]["perturbed"]["runs"] == 2  # 20 asked, 2 random starts
    assert m["settings"]["evaluation"]["max_grid_starts"] == 30  # 10 per planned start
    report = (out / "report.md").read_text()
    assert "(2 runs; pushed: seds " in report and "(20 runs" not in report
    assert np.isfinite(m["wall_times_s"]["total_s"])
