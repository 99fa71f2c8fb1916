"""reproduce(): the experiment end to end on a small scene with tiny budgets."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from lyapunov_policy import load_demonstrations, load_policy, parse_scene
from lyapunov_policy.experiments.reproduce import reproduce
from tests.conftest import REPRODUCE_TINY as TINY
from tests.scenes import SMALL

FILES = (
    "demos.npz",
    "lyapunov.lp",
    "seds.lp",
    "metrics.json",
    "report.md",
    "demos.png",
    "field_lyapunov.png",
    "field_seds.png",
    "mse_boxplot.png",
    "lyapunov_values.png",
)


def test_every_output_exists_and_parses(reproduce_run):
    scene, out, result = reproduce_run
    for name in FILES:
        assert (out / name).is_file(), name
    for png in out.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    demos = load_demonstrations(out / "demos.npz")
    assert demos.scene.strip() == scene.source.strip() and demos.n_trajectories >= 8
    for m in ("lyapunov", "seds"):
        assert load_policy(out / f"{m}.lp").kind == m
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["results"]) == {"lyapunov", "lyapunov+avoid", "seds", "seds+avoid"}
    for r in metrics["results"].values():
        assert 0.0 <= r["convergence"]["grid"]["fraction"] <= 1.0
        assert r["prediction"]["points"] > 0
    assert metrics["results"]["lyapunov+avoid"]["collisions"]["grid"]["count_below_0"] == 0
    assert metrics["wall_times_s"]["demonstrations_s"] > 0
    report = (out / "report.md").read_text()
    assert "| lyapunov | on |" in report and "![field_seds.png](field_seds.png)" in report
    assert "## Verdict" in report and "**seds**" in report
    assert result.metrics["results"] == metrics["results"]


def test_second_run_reuses_and_force_redoes(reproduce_run, capsys):
    scene, out, first = reproduce_run
    again = reproduce(scene, out, progress=True, **TINY)
    said = capsys.readouterr().out
    assert "reusing" in said and "training lyapunov" not in said
    assert again.metrics["demonstrations"]["reused"] is True
    assert all(m["reused"] for m in again.metrics["models"].values())
    # The reused models give the same evaluation.
    assert (
        again.metrics["results"]["lyapunov"]["lyapunov"]
        == first.metrics["results"]["lyapunov"]["lyapunov"]
    )
    forced = reproduce(scene, out, force=True, progress=False, methods=("seds",), **TINY)
    assert forced.metrics["demonstrations"]["reused"] is False
    assert forced.metrics["models"]["seds"]["reused"] is False


GUARANTEES = {
    "guarantees": True,
    "methods": ("lyapunov",),
    "refine": {"rounds": 1, "epochs": 20, "max_starts": 2},
    # A demanding decrease (ε = 0.5 per step) so that the falsifier finds no_decrease points
    # and the one round plans demonstrations and retrains.
    "falsify": {
        "adversarial_starts": 4,
        "adversarial_steps": 5,
        "max_rollouts": 20,
        "epsilon": 0.5,
    },
    "certify": {"depth": 2, "cell_size": 0.25},
    "dense_starts": 300,
}


def test_guarantees_refine_and_certify(reproduce_run, tmp_path):
    scene, out, plain = reproduce_run
    assert "guarantees" not in plain.metrics and "refine_s" not in plain.metrics["wall_times_s"]
    shutil.copy(out / "demos.npz", tmp_path / "demos.npz")  # reuse the demonstrations
    result = reproduce(scene, tmp_path, progress=False, **{**TINY, **GUARANTEES})
    for name in ("lyapunov.lp", "lyapunov_refined.lp", "certificate_summary.json"):
        assert (tmp_path / name).is_file(), name
    assert (tmp_path / "certificate.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert load_policy(tmp_path / "lyapunov_refined.lp").kind == "lyapunov"
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    g = metrics["guarantees"]
    assert set(g) == {"refinement", "certificate", "settings", "dense"}
    dense = g["dense"]
    assert dense["runs"] >= 300 and g["settings"]["dense_starts"] == 300
    assert dense["reached"] + dense["stuck"] == dense["runs"]
    assert metrics["wall_times_s"]["dense_s"] >= dense["wall_time_s"] > 0
    ref, cert = g["refinement"], g["certificate"]
    assert ref["status"] in ("clean", "no_new_demonstrations", "budget")
    assert ref["rounds_run"] == len(ref["rounds"]) == 1
    assert ref["rounds"][0]["counterexamples"]["no_decrease"] > 0
    assert ref["demonstrations_added"] >= 1 and ref["rounds"][0]["train_status"] != "skipped"
    assert (
        ref["demonstrations"] == metrics["demonstrations"]["training"] + ref["demonstrations_added"]
    )
    trained, refined = (load_policy(tmp_path / f) for f in ("lyapunov.lp", "lyapunov_refined.lp"))
    x = np.array([[0.2, 0.8], [0.3, 0.1]])
    assert not np.allclose(trained.value(x), refined.value(x))  # retraining changed V
    assert ref["counterexamples_per_round"] == [r["total"] for r in ref["rounds"]]
    assert set(ref["final_counterexamples"]) >= {"nonpositive", "no_decrease", "stuck"}
    assert "left_limits" not in g["settings"]["refine"]["kinds"]
    assert 0.0 <= cert["certified_fraction"] <= 1.0 and cert["free_area"] > 0
    assert cert["rho_sublevel"] <= cert["rho"]
    assert sum(cert["counts"].values()) > 0 and cert["wall_time_s"] > 0
    summary = json.loads((tmp_path / "certificate_summary.json").read_text())
    assert "leaves" not in summary
    assert summary["certified_fraction"] == cert["certified_fraction"]
    assert metrics["wall_times_s"]["refine_s"] > 0 and metrics["wall_times_s"]["certify_s"] > 0
    report = (tmp_path / "report.md").read_text()
    section = report.split("## Guarantees", 1)[1].split("\n## ", 1)[0]
    assert f"{100 * cert['certified_fraction']:.2f}% of the free cells" in section
    assert cert["certified_fraction_lower"] <= cert["certified_fraction"]
    assert "V > 0" in section and "ρ_sublevel" in section
    assert f"dense check: {dense['runs']} free starts" in section
    assert "![certificate.png](certificate.png)" in report
    assert result.metrics["guarantees"]["certificate"] == cert


def test_bad_settings_raise_settings_error(tmp_path):
    from lyapunov_policy.errors import SettingsError
    from lyapunov_policy.experiments.reproduce import ReproduceSettings

    scene = parse_scene(SMALL, where="small.toml")
    with pytest.raises(SettingsError, match=r"methods must be .*'lyapunov', 'seds'"):
        reproduce(scene, tmp_path, methods=("gmr",))
    with pytest.raises(SettingsError, match="add 'lyapunov'"):
        reproduce(scene, tmp_path, methods=("seds",), guarantees=True)
    with pytest.raises(SettingsError, match="validation_fraction"):
        ReproduceSettings(validation_fraction=1.5)
    with pytest.raises(SettingsError, match="device"):
        ReproduceSettings().replace(device="tpu")
    with pytest.raises(SettingsError, match="unknown setting"):
        reproduce(scene, tmp_path, colour="red")
    assert not (tmp_path / "demos.npz").exists()  # checked before any work


def test_fingerprints_hash_the_bytes_state_json_always_stored():
    import hashlib

    from lyapunov_policy.experiments.reproduce import demos_fingerprint

    demos = _tiny_demos()
    h = hashlib.sha256()
    for part in (demos.positions, demos.velocities, demos.lengths, np.float64(demos.dt)):
        h.update(part.tobytes())
    assert demos_fingerprint(demos) == h.hexdigest()[:16]


def _tiny_demos():
    from lyapunov_policy import Demonstrations

    rng = np.random.default_rng(0)
    positions = rng.random((7, 2))
    return Demonstrations(
        positions=positions,
        velocities=np.diff(positions, axis=0, append=positions[-1:]) / 0.1,
        lengths=np.array([3, 4]),
        dt=0.1,
        goal=positions[-1],
    )
