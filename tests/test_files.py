"""files.py: the output check, atomic writes and their temporary files."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path

import pytest

from lyapunov_policy.errors import OutputError
from lyapunov_policy.files import atomic_path, check_output, write_text


def test_check_output_accepts_new_files_and_folders(tmp_path: Path) -> None:
    assert check_output(tmp_path / "a.lp") == tmp_path / "a.lp"
    assert check_output(tmp_path / "new" / "deep" / "a.lp") == tmp_path / "new/deep/a.lp"
    assert not (tmp_path / "new").exists()  # checking creates nothing
    assert check_output(tmp_path / "out", kind="directory") == tmp_path / "out"
    (tmp_path / "out").mkdir()
    assert check_output(tmp_path / "out", kind="directory") == tmp_path / "out"
    existing = tmp_path / "old.lp"
    existing.write_text("x")
    assert check_output(existing, tmp_path / "other.npz") == existing  # may be replaced
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.lp", "out"]  # no probe left


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("empty", "the path is empty"),
        ("directory", "is a directory"),
        ("under_file", "is a regular file, not a folder"),
        ("file_as_directory", "is not a directory"),
    ],
)
def test_check_output_refuses_unusable_paths(tmp_path: Path, case: str, message: str) -> None:
    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    path, kind = {
        "empty": ("", "file"),
        "directory": (str(tmp_path), "file"),
        "under_file": (str(plain / "sub" / "a.lp"), "file"),
        "file_as_directory": (str(plain), "directory"),
    }[case]
    with pytest.raises(OutputError, match=message):
        check_output(path, kind=kind)  # type: ignore[arg-type]


def test_check_output_refuses_an_input_by_path_link_and_inode(tmp_path: Path) -> None:
    data = tmp_path / "d.npz"
    data.write_bytes(b"data")
    hard = tmp_path / "hard.npz"
    os.link(data, hard)
    soft = tmp_path / "soft.npz"
    soft.symlink_to(data)
    for out in (data, tmp_path / "." / "d.npz", hard, soft):
        with pytest.raises(OutputError, match="refusing to overwrite"):
            check_output(out, None, data)
    assert check_output(hard, data, force=True) == hard
    assert data.read_bytes() == b"data"


def test_check_output_probes_the_folder(tmp_path: Path, monkeypatch) -> None:
    """A read-only file system (even for root): creating the probe fails."""
    import tempfile

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    with pytest.raises(OutputError, match="Read-only file system"):
        check_output(tmp_path / "a.lp")


def test_a_full_disk_is_one_error_naming_the_path(tmp_path: Path) -> None:
    target = tmp_path / "m.json"
    target.write_text("old")
    with pytest.raises(OutputError, match=f"cannot write {target}: No space left"):
        with atomic_path(target) as tmp:
            tmp.write_text("partial")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]


def test_interrupted_save_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "m.json"
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(target) as tmp:
            tmp.write_text("partial")
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_temporaries_of_dead_processes_are_swept(tmp_path: Path) -> None:
    """A kill -9 mid-save leaves ``.name.tmp-<pid>-*``; the next save of the name removes it,
    but not one of a live process, nor an unrelated hidden file."""
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)  # fmt: skip
    stale = tmp_path / f".m.json.tmp-{int(dead.stdout)}-abcd1234.json"
    live = tmp_path / f".m.json.tmp-{os.getppid()}-abcd1234.json"
    other = tmp_path / ".m.json.keep"
    for p in (stale, live, other):
        p.write_text("x")
    write_text(tmp_path / "m.json", "{}")
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted(["m.json", live.name, other.name])


def test_temporary_names_carry_the_pid(tmp_path: Path) -> None:
    with atomic_path(tmp_path / "a.npz") as tmp:
        assert tmp.name.startswith(f".a.npz.tmp-{os.getpid()}-") and tmp.suffix == ".npz"
        tmp.write_bytes(b"")
