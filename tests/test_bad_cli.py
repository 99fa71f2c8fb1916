"""Bad command lines: each exits 2 with a one-line message naming the problem, before any work,
leaving its inputs unchanged and nothing (no partial file, no hidden temporary) behind.

The table covers every subcommand that takes numbers or writes files: numbers out of their
documented range (argparse, docs/limits.md) and unusable outputs (``files.check_output``).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from lyapunov_policy.cli.main import main
from lyapunov_policy.evaluation.rollout import rollout
from lyapunov_policy.scene.scene import parse_scene
from tests.conftest import rosenbrock_demos
from tests.evaluation.test_rollout import attractor
from tests.guarantees.test_certify import random_policy
from tests.scenes import block_scene

R = "[0, 4294967295]"  # the seed range in the messages

#: (id, argv with {s} scene, {d} dataset, {m} model, {r} rollouts, {u} unit MSE file, {o} the
#: output folder, {i} the input folder; the expected piece of the message).
CASES: list[tuple[str, str, str]] = [
    # -- train
    ("train-seed-negative", "train {d} -o {o}/m.lp --seed -1", f"expected an integer in {R}"),
    ("train-seed-2**70", f"train {{d}} -o {{o}}/m.lp --seed {2**70}", R),
    ("train-epochs-negative", "train {d} -o {o}/m.lp --epochs -5", "integer in [1, 10000000]"),
    ("train-time-budget-inf", "train {d} -o {o}/m.lp --time-budget inf", "finite number in (0"),
    ("train-time-budget-nan", "train {d} -o {o}/m.lp --time-budget nan", "finite number"),
    ("train-threads-0", "train {d} -o {o}/m.lp --threads 0", "integer in [1, 4096]"),
    ("train-components-0", "train {d} -o {o}/m.lp --method seds --components 0", "[1, 100]"),
    ("train-checkpoint-negative", "train {d} -o {o}/m.lp --checkpoint-every -1", "in [0, "),
    ("train-output-is-dataset", "train {d} -o {d} --method seds", "refusing to overwrite"),
    ("train-output-hard-link", "train {d} -o {i}/hard.npz --method seds", "is the input"),
    ("train-output-empty", "train {d} -o ''", "the path is empty"),
    ("train-output-directory", "train {d} -o {o}", "is a directory"),
    ("train-output-under-file", "train {d} -o {d}/m.lp", "is a regular file, not a folder"),
    # -- collect, plot-demos
    ("collect-workers-0", "collect {s} -o {o}/d.npz --workers 0", "integer in [1, 4096]"),
    ("collect-via-points-0", "collect {s} -o {o}/d.npz --via-points 0", "[1, 10000]"),
    ("collect-limit-negative", "collect {s} -o {o}/d.npz --limit -1", "integer in [1, "),
    ("collect-output-is-scene", "collect {s} -o {s}", "refusing to overwrite"),
    ("plot-demos-max-negative", "plot-demos {d} -o {o}/d.png --max-trajectories -1", "[0, "),
    ("plot-demos-output-is-data", "plot-demos {d} -o {d}", "refusing to overwrite"),
    # -- rollout, plot-field
    ("rollout-dt-inf", "rollout {m} --scene {s} -o {o}/r.npz --dt inf", "finite number in (0, 10]"),
    ("rollout-dt-0", "rollout {m} --scene {s} -o {o}/r.npz --dt 0", "finite number in (0, 10]"),
    ("rollout-tolerance-inf", "rollout {m} --scene {s} -o {o}/r.npz --tolerance inf", "finite"),
    ("rollout-steps-1e10", "rollout {m} --scene {s} -o {o}/r.npz --steps 1e10", "[1, 1000000]"),
    ("rollout-steps-huge", "rollout {m} --scene {s} -o {o}/r.npz --steps 10000000000", "got"),
    ("rollout-margin-nan", "rollout {m} --scene {s} -o {o}/r.npz --avoid --margin nan", "finite"),
    ("rollout-influence-0", "rollout {m} --scene {s} -o {o}/r.npz --influence 0", "or inf"),
    ("rollout-output-is-model", "rollout {m} --scene {s} -o {m}", "refusing to overwrite"),
    (
        "plot-field-resolution",
        "plot-field {m} --scene {s} -o {o}/f.png --resolution 100000",
        "[8, 2000]",
    ),
    ("plot-field-output-rollouts", "plot-field {m} --scene {s} --rollouts {r} -o {r}", "is the"),
    # -- evaluate, reproduce, plot-mse
    ("evaluate-max-grid-negative", "evaluate {m} {d} --scene {s} --max-grid-starts -1", "[1, "),
    ("evaluate-output-is-model", "evaluate {m} {d} --scene {s} -o {m}", "refusing to overwrite"),
    ("evaluate-output-empty", "evaluate {m} {d} --scene {s} -o ''", "the path is empty"),
    ("reproduce-methods-empty", "reproduce {s} -o {o}/run --methods ''", "comma-separated list"),
    ("reproduce-methods-unknown", "reproduce {s} -o {o}/run --methods lyapunov,gmm", "gmm"),
    ("reproduce-methods-repeated", "reproduce {s} -o {o}/run --methods seds,seds", "repeated"),
    ("reproduce-epochs-negative", "reproduce {s} -o {o}/run --epochs -5", "[1, 10000000]"),
    ("reproduce-seed-negative", "reproduce {s} -o {o}/run --seed -1", R),
    ("reproduce-workers-0", "reproduce {s} -o {o}/run --workers 0", "[1, 4096]"),
    ("reproduce-time-budget-inf", "reproduce {s} -o {o}/run --time-budget inf", "finite"),
    ("reproduce-output-is-file", "reproduce {s} -o {s}", "is not a directory"),
    ("plot-mse-output-is-input", "plot-mse {u} -o {u}", "refusing to overwrite"),
    # -- falsify, certify, refine
    ("falsify-grid-step-tiny", "falsify {m} --scene {s} --grid-step 1e-6", "grid points"),
    ("falsify-grid-step-negative", "falsify {m} --scene {s} --grid-step -1", "(0, inf)"),
    ("falsify-max-rollouts-0", "falsify {m} --scene {s} --max-rollouts 0", "[1, 1000000]"),
    ("falsify-seed-2**70", f"falsify {{m}} --scene {{s}} --seed {2**70}", R),
    ("falsify-output-is-model", "falsify {m} --scene {s} -o {m}", "refusing to overwrite"),
    ("certify-depth-negative", "certify {m} --scene {s} -o {o}/c --depth -1", "[0, 12]"),
    ("certify-depth-huge", "certify {m} --scene {s} -o {o}/c --depth 40", "[0, 12]"),
    ("certify-cell-size-inf", "certify {m} --scene {s} -o {o}/c --cell-size inf", "finite"),
    ("certify-output-is-file", "certify {m} --scene {s} -o {m}", "is not a directory"),
    (
        "refine-rounds-negative",
        "refine {m} --scene {s} --demos {d} -o {o}/x.lp --rounds -1",
        "[0, 1000]",
    ),
    (
        "refine-same-outputs",
        "refine {m} --scene {s} --demos {d} -o {o}/x.lp --report {o}/x.lp",
        "are the same path",
    ),
    (
        "refine-output-is-demos",
        "refine {m} --scene {s} --demos {d} -o {o}/x.lp --demos-output {d}",
        "refusing to overwrite",
    ),
    # -- export, strip, run, lasa
    ("export-opset-low", "export {m} -o {o}/m.onnx --opset 5", "[13, 30]"),
    ("export-output-is-model", "export {m} -o {m} --format npz", "refusing to overwrite"),
    ("strip-output-is-model", "strip {m} -o {m}", "refusing to overwrite"),
    ("run-rate-inf", "run {m} --rate inf --dry-run", "finite number in (0, 10000]"),
    ("run-duration-0", "run {m} --duration 0 --dry-run", "finite number in (0"),
    ("run-log-is-model", "run {m} --dry-run --log {m}", "refusing to overwrite"),
    ("lasa-seed-negative", "lasa -o {o}/l --seed -1", R),
    ("lasa-methods-empty", "lasa -o {o}/l --methods ,", "empty list"),
    ("lasa-output-is-file", "lasa -o {m}", "is not a directory"),
]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict[str, str]:
    """One small input of each kind in a folder of its own."""
    folder = tmp_path_factory.mktemp("inputs")
    scene = parse_scene(block_scene(), where="block.toml")
    (folder / "block.toml").write_text(block_scene())
    data = rosenbrock_demos().save(folder / "d.npz")
    (folder / "hard.npz").hardlink_to(data)
    model = random_policy(scene).save(folder / "m.lp")
    rollout(attractor(scene), scene, scene.valid_starts()[:2], steps=5).save(folder / "r.npz")
    np.savez(folder / "u.npz", **{"block/lyapunov": np.ones(3)})
    return {
        "s": str(folder / "block.toml"),
        "d": str(data),
        "m": str(model),
        "r": str(folder / "r.npz"),
        "u": str(folder / "u.npz"),
        "i": str(folder),
    }


def _hashes(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def _argv(template: str, names: dict[str, str]) -> list[str]:
    import shlex

    return shlex.split(template.format(**names))


def test_the_table_covers_every_writing_subcommand() -> None:
    commands = {argv.split()[0] for _, argv, _ in CASES}
    assert len(CASES) >= 30
    assert commands >= {
        "train", "collect", "plot-demos", "rollout", "plot-field", "evaluate", "reproduce",
        "plot-mse", "falsify", "certify", "refine", "export", "strip", "run", "lasa",
    }  # fmt: skip


@pytest.mark.parametrize(("argv", "message"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_command_line(inputs, tmp_path, capsys, argv: str, message: str) -> None:
    out = tmp_path / "out"
    out.mkdir()
    before = _hashes(Path(inputs["i"]))
    try:
        code = main(_argv(argv, {**inputs, "o": str(out)}))
    except SystemExit as exc:  # argparse
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith("lyapunov-policy ") and ": error: " in last, err
    assert message in last, last
    assert _hashes(Path(inputs["i"])) == before  # inputs untouched, no temporary left there
    assert list(out.iterdir()) == []  # nothing written, nothing partial
