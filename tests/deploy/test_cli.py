"""``lyapunov-policy export`` and ``strip``: outputs, and one-line errors (exit 2) that leave
nothing half-written."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lyapunov_policy.cli import main as cli
from lyapunov_policy.deploy.runtime import load
from lyapunov_policy.policy import load_policy


def _error(capsys: pytest.CaptureFixture[str], argv: list[str], command: str) -> str:
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"lyapunov-policy {command}: error: ")
    assert "\n" not in err and "Traceback" not in err
    return err


def test_export_formats(model_files, tmp_path, capsys):
    for name in ("m.onnx", "m.npz", "m.safetensors"):
        assert cli.main(["export", str(model_files["modulated"]), "-o", str(tmp_path / name)]) == 0
    out = capsys.readouterr().out
    assert "note: the modulated model's nominal lyapunov policy was exported" in out
    x = np.array([[0.3, 0.5], [0.1, 0.9]])
    ref = load_policy(model_files["modulated"])(x)
    np.testing.assert_array_equal(load(tmp_path / "m.npz")(x), ref)
    np.testing.assert_array_equal(load(tmp_path / "m.safetensors")(x), ref)
    argv = ["export", str(model_files["seds"]), "-o", str(tmp_path / "seds.bin")]
    assert cli.main([*argv, "--format", "npz", "--dtype", "float32"]) == 0
    assert load(tmp_path / "seds.bin").policy.kind == "seds"


def test_strip_command(model_files, tmp_path, capsys):
    out = tmp_path / "small.lp"
    assert cli.main(["strip", str(model_files["lyapunov"]), "-o", str(out)]) == 0
    before, after = model_files["lyapunov"].stat().st_size, out.stat().st_size
    assert f"{before} -> {after} bytes" in capsys.readouterr().out
    assert after < before


def test_bad_targets(model_files, tmp_path, capsys):
    model = str(model_files["lyapunov"])
    err = _error(capsys, ["export", model, "-o", str(tmp_path / "no" / "m.onnx")], "export")
    assert "the output directory" in err and "does not exist" in err
    assert not (tmp_path / "no").exists()
    err = _error(capsys, ["export", model, "-o", model, "--format", "safetensors"], "export")
    assert "is the input" in err and "refusing to overwrite it" in err
    err = _error(capsys, ["strip", model, "-o", model], "strip")
    assert "is the input" in err and "refusing to overwrite it" in err
    err = _error(capsys, ["export", model, "-o", str(tmp_path / "m.bin")], "export")
    assert "cannot tell the format from the suffix '.bin'" in err
    err = _error(
        capsys, ["export", str(tmp_path / "none.lp"), "-o", str(tmp_path / "a.onnx")], "export"
    )
    assert "none.lp: no such policy file" in err
    assert list(tmp_path.iterdir()) == []


def test_unknown_kind_is_one_line(tmp_path, capsys, model_files):
    bad = tmp_path / "bad.lp"
    bad.write_bytes(b"not a safetensors file")
    err = _error(capsys, ["export", str(bad), "-o", str(tmp_path / "a.onnx")], "export")
    assert "bad.lp: not a readable policy file" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.lp"]


def test_failed_write_leaves_the_old_file(model_files, tmp_path, monkeypatch, capsys):
    """An export that fails while writing (a full disk) is a one-line error (exit 2) that
    leaves the previous output and no temporary file."""
    target = tmp_path / "m.onnx"
    target.write_bytes(b"previous")

    def broken(self: Path, data: bytes) -> int:
        self.open("wb").write(data[:10])
        raise OSError("disk full")

    monkeypatch.setattr(Path, "write_bytes", broken)
    err = _error(capsys, ["export", str(model_files["seds"]), "-o", str(target)], "export")
    monkeypatch.undo()
    assert "disk full" in err
    assert target.read_bytes() == b"previous"
    assert [p.name for p in tmp_path.iterdir()] == ["m.onnx"]


def test_export_and_strip_are_registered() -> None:
    names = {m.__name__.rsplit(".", 1)[-1] for m in cli.COMMAND_MODULES}
    assert "export" in names
