"""The tutorial notebook (docs/tutorial.ipynb) runs: its code cells are executed in order in
one namespace, in an empty folder, as Jupyter would (no kernel needed). Its budgets are tiny."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import lyapunov_policy.cli.main as cli_main
from lyapunov_policy.cli import data

NOTEBOOK = Path(__file__).parent.parent / "docs" / "tutorial.ipynb"


def code_cells() -> list[str]:
    nb = json.loads(NOTEBOOK.read_text(encoding="utf-8"))
    assert nb["nbformat"] == 4
    return ["".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "code"]


def test_the_tutorial_notebook_runs(tmp_path, monkeypatch) -> None:
    if data not in cli_main.COMMAND_MODULES:  # until cli/main.py registers split and inspect
        monkeypatch.setattr(cli_main, "COMMAND_MODULES", (*cli_main.COMMAND_MODULES, data))
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__main__"}
    for i, source in enumerate(code_cells()):
        try:
            exec(compile(source, f"{NOTEBOOK.name} cell {i}", "exec"), namespace)
        except Exception as exc:  # name the cell, keep the traceback
            pytest.fail(f"code cell {i} of {NOTEBOOK} raised {type(exc).__name__}: {exc}")
    for name in ("corridor.toml", "demos.npz", "lyapunov.lp", "certificate.json", "policy.npz"):
        assert (tmp_path / name).is_file(), name
    assert namespace["ev"].convergence["grid"]["runs"] > 0


def test_an_example_script_runs_quick(tmp_path) -> None:
    """examples/trap.py end to end with --quick budgets (scene, collection, training,
    evaluation, export, the runtime)."""
    import subprocess
    import sys

    script = Path(__file__).parent.parent / "examples" / "trap.py"
    argv = [sys.executable, str(script), "--quick", "--workers", "1", "--outdir", str(tmp_path)]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["scene"] == "trap" and summary["demonstrations"] == 6
    for name in ("demos.npz", "lyapunov.lp", "modulated.lp", "policy.npz"):
        assert (tmp_path / name).is_file(), name
