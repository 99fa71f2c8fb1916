"""``lyapunov-policy certify``: a run killed mid-way resumes from its run directory to the same
certificate; bad input is refused before any work with a message naming it."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from lyapunov_policy.cli.main import main
from tests.guarantees.test_certify import random_policy
from tests.scenes import block_scene

ARGS = ["--depth", "2", "--cell-size", "0.125", "--cell-batch", "8", "--quiet"]

#: Runs ``certify`` in a child that SIGKILLs itself while deciding its 20th batch of cells.
KILLER = """
import os, signal, sys
import lyapunov_policy.guarantees.certify as c
from lyapunov_policy.cli.main import main
real, calls = c.decide_batch, []
def decide(run, level, cells):
    calls.append(level)
    if len(calls) == 20:
        os.kill(os.getpid(), signal.SIGKILL)
    return real(run, level, cells)
c.decide_batch = decide
sys.exit(main(sys.argv[1:]))
"""


@pytest.fixture()
def files(tmp_path):
    from lyapunov_policy import parse_scene

    scene_file = tmp_path / "block.toml"
    scene_file.write_text(block_scene())
    scene = parse_scene(block_scene(), where="test:block")
    model = random_policy(scene, (16, 16), gain=0.3).save(tmp_path / "m.lp")
    return str(model), str(scene_file)


def leaves(out):
    data = json.loads((out / "certificate.json").read_text())
    return data["leaves"], data["rho"], data["counts"]


def test_a_killed_run_resumes_to_the_same_certificate(files, tmp_path, monkeypatch, capsys):
    import lyapunov_policy.guarantees.certify as certify_module

    model, scene_file = files
    out = tmp_path / "cert"
    cmd = [sys.executable, "-c", KILLER, "certify", model, "--scene", scene_file]
    proc = subprocess.run([*cmd, "--outdir", str(out), *ARGS], capture_output=True, timeout=300)
    assert proc.returncode == -9, proc.stderr.decode()[-2000:]
    batches = list((out / "certify_run").glob("level_*/batch_*.npz"))
    assert len(batches) == 19  # every batch decided before the kill is on disk
    assert not (out / "certificate.json").exists()  # and no certificate, half or whole
    # The same command resumes: only the missing batches are decided.
    real, calls = certify_module.decide_batch, []
    monkeypatch.setattr(certify_module, "decide_batch", lambda *a: calls.append(1) or real(*a))
    assert main(["certify", model, "--scene", scene_file, "--outdir", str(out), *ARGS]) == 0
    assert "resuming the certificate run" in capsys.readouterr().out
    assert not (out / "certify_run").exists()  # removed once the certificate is written
    fresh = tmp_path / "fresh"
    n_resumed = len(calls)
    assert main(["certify", model, "--scene", scene_file, "--outdir", str(fresh), *ARGS]) == 0
    assert n_resumed == len(calls) - n_resumed - 19
    assert leaves(out) == leaves(fresh)


def test_bad_input_is_refused_before_any_work(files, tmp_path, capsys):
    model, scene_file = files
    out = tmp_path / "cert"
    rc = main(
        ["certify", model, "--scene", scene_file, "--outdir", str(out), "--depth", "12",
         "--boundary-depth", "8", "--max-memory", "0.5", "--quiet"]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert rc != 0 and "over max_memory_gb 0.5" in err and "lower the depth" in err
    assert not (out / "certificate.json").exists()
    rc = main(["certify", model, "--scene", "shelf", "--outdir", str(out), "--scene-mismatch",
               "ok", "--quiet"])  # fmt: skip
    assert rc != 0 and "the policy is 2D but scene 'shelf' is 3D" in capsys.readouterr().err
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "x.txt").write_text("x")
    rc = main(["certify", model, "--scene", scene_file, "--outdir", str(out), "--run-dir",
               str(busy), *ARGS])  # fmt: skip
    assert rc != 0 and "not empty and holds no run.json" in capsys.readouterr().err
