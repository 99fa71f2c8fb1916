"""Killed runs resume: ``train`` from its periodic checkpoint, ``reproduce`` from the stages its
``state.json`` recorded; SIGTERM exits 130 like Ctrl-C; no temporary file outlives a kill.

Each test starts the real process (``python -m lyapunov_policy.cli.main`` or a script) and
signals it once the file it waits for appears.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from lyapunov_policy import load_policy
from tests.conftest import rosenbrock_demos

CLI = [sys.executable, "-m", "lyapunov_policy.cli.main"]
ROOT = Path(__file__).resolve().parents[2]


def _start(argv: list[str], cwd: Path) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    return subprocess.Popen(
        argv, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def _wait_for(proc: subprocess.Popen[str], ready, timeout: float = 120.0) -> None:
    t0 = time.monotonic()
    while not ready():
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"the process ended ({proc.returncode}) first:\n{out}\n{err}")
        assert time.monotonic() - t0 < timeout, "timed out waiting"
        time.sleep(0.05)


def _hidden(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def _train_argv(data: Path, out: Path, *more: str) -> list[str]:
    return [*CLI, "train", str(data), "-o", str(out), "--threads", "1", "--quiet", *more]


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    return rosenbrock_demos().save(tmp_path / "d.npz")


def test_train_killed_resumes_from_its_checkpoint(dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "m.lp"
    ckpt = tmp_path / "m.checkpoint.lp"
    proc = _start(_train_argv(dataset, out, "--epochs", "100000", "--checkpoint-every", "0.2"),
                  tmp_path)  # fmt: skip
    _wait_for(proc, ckpt.is_file)
    time.sleep(0.3)  # maybe mid-save of the next checkpoint: its temporary must not linger
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not out.exists()
    saved = load_policy(ckpt)
    epoch = saved.training_state.epoch
    assert saved.info["status"] == "checkpoint" and epoch >= 1

    rerun = _start(_train_argv(dataset, out, "--epochs", "3", "--resume", str(ckpt)), tmp_path)
    stdout, stderr = rerun.communicate(timeout=120)
    assert rerun.returncode in (0, 1), stderr
    assert f"full training state (same data) from epoch {epoch}" in stdout, stderr
    final = load_policy(out)
    assert final.training_state.epoch == epoch + 3  # continued, not restarted
    assert not ckpt.exists()  # the finished model replaces the checkpoint
    assert _hidden(tmp_path) == []  # the killed save's temporary was swept


def test_sigterm_is_ctrl_c(dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "m.lp"
    ckpt = tmp_path / "m.checkpoint.lp"
    proc = _start(_train_argv(dataset, out, "--epochs", "100000", "--checkpoint-every", "0.05"),
                  tmp_path)  # fmt: skip
    _wait_for(proc, ckpt.is_file)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert stderr.strip().splitlines()[-1] == "lyapunov-policy train: interrupted"
    assert "Traceback" not in stderr
    assert not out.exists() and load_policy(ckpt).training_state.epoch >= 1
    assert _hidden(tmp_path) == []


_REPRODUCE = """
import sys
from lyapunov_policy.experiments.reproduce import reproduce
from lyapunov_policy.scene.scene import parse_scene
from tests.conftest import REPRODUCE_TINY
from tests.scenes import SMALL
reproduce(parse_scene(SMALL, where="small.toml"), sys.argv[1], progress=True, **REPRODUCE_TINY)
"""


def test_reproduce_killed_reuses_the_finished_stages(tmp_path: Path) -> None:
    out = tmp_path / "run"
    state = out / "state.json"

    def trained_lyapunov() -> bool:
        try:
            return "train_lyapunov" in json.loads(state.read_text()).get("finished", [])
        except (OSError, ValueError):
            return False

    proc = _start([sys.executable, "-c", _REPRODUCE, str(out)], tmp_path)
    _wait_for(proc, trained_lyapunov)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    model = (out / "lyapunov.lp").read_bytes()
    recorded = json.loads(state.read_text())
    assert recorded["finished"][:2] == ["demonstrations", "train_lyapunov"]
    assert not (out / "report.md").exists()

    rerun = _start([sys.executable, "-c", _REPRODUCE, str(out)], tmp_path)
    stdout, stderr = rerun.communicate(timeout=300)
    assert rerun.returncode == 0, stderr
    assert f"reusing {out / 'demos.npz'}" in stdout
    assert f"reusing {out / 'lyapunov.lp'}" in stdout
    assert "training lyapunov" not in stdout
    assert (out / "lyapunov.lp").read_bytes() == model
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["models"]["lyapunov"]["reused"] is True
    assert metrics["demonstrations"]["reused"] is True
    assert set(metrics["results"]) == {"lyapunov", "lyapunov+avoid", "seds", "seds+avoid"}
    finished = json.loads(state.read_text())["finished"]
    assert finished[-1] == "evaluate_seds+avoid" and "train_seds" in finished
    assert _hidden(out) == []


def record_pid(folder: str) -> str:
    """A run_parallel ``init``: leaves this worker's pid in ``folder``."""
    Path(folder, f"{os.getpid()}.pid").write_text("")
    return folder


def sleep_item(state: str, item: int) -> int:
    time.sleep(60)
    return item


_POOL = """
import sys
from lyapunov_policy.parallel import run_parallel
from tests.experiments.test_resume import record_pid, sleep_item
run_parallel(record_pid, (sys.argv[1],), sleep_item, list(range(4)), workers=2, chunk_size=1)
"""


def test_pool_workers_die_with_their_parent(tmp_path: Path) -> None:
    proc = _start([sys.executable, "-c", _POOL, str(tmp_path)], tmp_path)
    _wait_for(proc, lambda: len(list(tmp_path.glob("*.pid"))) == 2)
    pids = [int(p.stem) for p in tmp_path.glob("*.pid")]
    proc.send_signal(signal.SIGKILL)
    proc.wait()

    def gone(pid: int) -> bool:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        return Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z"  # exited, unreaped

    t0 = time.monotonic()
    while not all(gone(p) for p in pids):
        assert time.monotonic() - t0 < 10, "orphaned workers still run"
        time.sleep(0.1)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [({"lyapunov": {"epochs": -5}}, "epochs"), ({"seds": {"no_such": 1}}, "no_such"),
     ({"methods": ()}, "methods is empty"), ({"evaluation": {"max_grid_starts": -1}}, "max_grid")],
)  # fmt: skip
def test_reproduce_refuses_bad_settings_before_any_stage(tmp_path: Path, overrides, message):
    from lyapunov_policy.errors import SettingsError
    from lyapunov_policy.experiments.reproduce import reproduce
    from lyapunov_policy.scene.scene import parse_scene
    from tests.scenes import SMALL

    with pytest.raises(SettingsError, match=message):
        reproduce(parse_scene(SMALL, where="small.toml"), tmp_path / "run", **overrides)
    assert not (tmp_path / "run").exists()  # nothing collected, nothing written
