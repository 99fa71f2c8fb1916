"""The repair stage of reproduce(): stuck runs in a U-shaped trap are found after training and
repaired by new demonstrations; a clean search changes nothing; the stage resumes from
``state.json``; bad settings raise before any work."""

from __future__ import annotations

import json

import pytest

from lyapunov_policy import load_demonstrations, load_policy, parse_scene
from lyapunov_policy.errors import SettingsError
from lyapunov_policy.evaluation.evaluate import evaluate
from lyapunov_policy.experiments.repair import REPAIRED_FILE, repair_stage, run_repair
from lyapunov_policy.experiments.report import _repair_section
from lyapunov_policy.experiments.reproduce import ReproduceSettings, reproduce
from tests.scenes import SMALL

#: A small U-shaped trap (two arms and a bar, the goal beyond the bar, the opening away from
#: it): from inside the U, the flow of a V trained on a coarse grid of demonstrations runs into
#: the bar and, with avoidance, slides into the inner corners and stops there.
U_TRAP = """
name = "u_trap_small"
description = "a small U-shaped trap: two arms and a bar, the goal beyond the bar"
dimension = 2
goal = [0.9, 0.5]
lower = [0.0, 0.0]
upper = [1.0, 1.0]
velocity_limit = 0.5
safety_distance = 0.02
[robot]
vertices = [[-0.03, -0.03], [0.03, -0.03], [0.03, 0.03], [-0.03, 0.03]]
[[obstacles]]
name = "bar"
box = { center = [0.65, 0.5], size = [0.05, 0.5] }
[[obstacles]]
name = "arm_low"
box = { center = [0.575, 0.275], size = [0.2, 0.05] }
[[obstacles]]
name = "arm_high"
box = { center = [0.575, 0.725], size = [0.2, 0.05] }
[demonstrations]
grid_step = 0.25
via_points = 20
[evaluation]
dt = 0.02
steps = 300
tolerance = 0.03
dense_grid_step = 0.1
"""

#: Small budgets: a 32 × 32 network, briefly trained, and a few short repair rounds.
TRAP_RUN = {
    "workers": 1,
    "methods": ("lyapunov",),
    "lyapunov": {"hidden": (32, 32), "epochs": 100, "threads": 1},
    "repair": {"epochs": 200, "max_starts": 10},
    "field_resolution": 40,
}


@pytest.fixture(scope="module")
def trap_run(tmp_path_factory):
    """(scene, output directory, result) of one reproduce() of the small U-trap."""
    out = tmp_path_factory.mktemp("u_trap")
    scene = parse_scene(U_TRAP, where="u_trap_small.toml")
    return scene, out, reproduce(scene, out, progress=False, **TRAP_RUN)


@pytest.mark.filterwarnings("ignore:Lyapunov training ended")
def test_repair_frees_the_runs_stuck_in_a_u_trap(trap_run):
    scene, out, _ = trap_run
    metrics = json.loads((out / "metrics.json").read_text())
    rep = metrics["repair"]
    # Without the repair: the trained policy gets stuck from many dense-grid starts.
    assert rep["found"]["stuck"] >= 10
    _, val = load_demonstrations(out / "demos.npz").split(0.2, seed=0)
    trained = evaluate(load_policy(out / "lyapunov.lp"), scene, val, avoid=True,
                       modulation={"influence": 0.1})  # fmt: skip
    assert trained.convergence["grid"]["stuck"] >= 10
    # With it: every dense-grid run reaches the goal, none collides.
    grid = metrics["results"]["lyapunov+avoid"]["convergence"]["grid"]
    assert grid["reached"] == grid["runs"] == trained.convergence["grid"]["runs"]
    assert metrics["results"]["lyapunov+avoid"]["collisions"]["grid"]["count_below_0"] == 0
    assert rep["status"] == "clean" and 1 <= rep["rounds_run"] <= 3
    assert rep["final"]["stuck"] == rep["final"]["collided"] == 0
    assert rep["demonstrations_added"] >= 1
    assert (
        rep["demonstrations"] == metrics["demonstrations"]["training"] + rep["demonstrations_added"]
    )
    assert rep["model"] == REPAIRED_FILE and load_policy(out / REPAIRED_FILE).kind == "lyapunov"
    assert rep["search"]["rollouts"] == rep["search"]["grid_points"] == grid["runs"]
    assert metrics["wall_times_s"]["repair_s"] >= rep["wall_time_s"] > 0
    assert metrics["settings"]["repair_rounds"] == 3
    state = json.loads((out / "state.json").read_text())
    assert state["finished"].index("repair") == state["finished"].index("train_lyapunov") + 1
    report = (out / "report.md").read_text()
    section = report.split("## Repair", 1)[1].split("\n## ", 1)[0]
    assert f"found stuck {rep['found']['stuck']}" in section and REPAIRED_FILE in section
    assert section.count("| converged |") + section.count("| budget |") == rep["rounds_run"]


def _results(metrics):
    """``metrics["results"]`` without the wall times."""
    return {
        label: {k: v for k, v in r.items() if k != "wall_time_s"}
        for label, r in metrics["results"].items()
    }


def test_a_second_run_reuses_the_repair(trap_run, caplog):
    scene, out, first = trap_run
    with caplog.at_level("INFO"):
        again = reproduce(scene, out, progress=True, **TRAP_RUN)
    assert f"repair: reusing {out / REPAIRED_FILE}" in caplog.text
    assert "repair: searching" not in caplog.text
    rep = again.metrics["repair"]
    assert rep["reused"] is True and rep["rounds"] == first.metrics["repair"]["rounds"]
    assert _results(again.metrics) == _results(first.metrics)
    assert "reused from an earlier run" in (out / "report.md").read_text()


def test_off_and_skipped_do_no_work(tmp_path):
    scene = parse_scene(SMALL, where="small.toml")
    policy = object()  # never looked at
    for settings, status in (
        (ReproduceSettings(repair_rounds=0), "off"),
        (ReproduceSettings(guarantees=True), "skipped"),
    ):
        got, record = run_repair(scene, policy, None, tmp_path, settings, {}, False, False, {})  # type: ignore[arg-type]
        assert got is policy and record["status"] == status
        times: dict[str, float] = {}
        policies = {"lyapunov": policy}
        got_record, files = repair_stage(
            scene,
            policies,
            None,
            tmp_path,
            settings,
            {},
            (False, False),
            {},
            times,  # type: ignore[arg-type]
        )
        assert got_record == record and files == [] and times == {}
        assert policies["lyapunov"] is policy
        section = _repair_section(record)
        assert f"- repair: {status} ({record['reason']})." in section
    assert not any(tmp_path.iterdir())
    assert repair_stage(scene, {}, None, tmp_path, ReproduceSettings(), {}, (False, False), {},
                        {}) == (None, [])  # type: ignore[arg-type]  # fmt: skip


def test_bad_repair_settings_raise_before_any_work(tmp_path):
    scene = parse_scene(SMALL, where="small.toml")
    with pytest.raises(SettingsError, match="repair_rounds"):
        ReproduceSettings(repair_rounds=-1)
    with pytest.raises(SettingsError, match="repair_rounds"):
        reproduce(scene, tmp_path, repair_rounds=10_000)
    with pytest.raises(SettingsError, match="rounds"):
        reproduce(scene, tmp_path, repair={"rounds": 2})
    with pytest.raises(SettingsError, match="epochs"):
        reproduce(scene, tmp_path, repair={"epochs": 0})
    with pytest.raises(SettingsError, match="unknown setting"):
        reproduce(scene, tmp_path, repair={"wobble": 1})
    with pytest.raises(SettingsError, match="critical"):
        reproduce(scene, tmp_path, falsify={"critical": "saddle"})
    assert not any(tmp_path.iterdir())  # checked before any work


def test_cli_flag_reaches_reproduce(tmp_path, monkeypatch):
    import lyapunov_policy.experiments.reproduce as module
    from lyapunov_policy.cli.main import build_parser, main

    class Called(Exception):
        pass

    seen = {}

    def fake(scene, outdir, **kwargs):
        seen.update(kwargs)
        raise Called

    monkeypatch.setattr(module, "reproduce", fake)
    argv = ["reproduce", "hallway", "--outdir", str(tmp_path / "o")]
    assert build_parser().parse_args(argv).repair_rounds == 3
    for extra, rounds in (([], 3), (["--repair-rounds", "0"], 0), (["--repair-rounds", "5"], 5)):
        with pytest.raises(Called):
            main([*argv, *extra])
        assert seen["repair_rounds"] == rounds
    with pytest.raises(SystemExit):
        build_parser().parse_args([*argv, "--repair-rounds", "-1"])
