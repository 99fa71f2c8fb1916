"""Files: output checks, atomic writes, the one JSON sanitiser and the one content fingerprint.

Every command checks its outputs with :func:`check_output` before it starts the work (so a bad
output path never costs a finished training or collection), and every writer in the library
goes through :func:`atomic_path`, so an interrupted run (Ctrl-C, SIGTERM, a crash, a full disk)
leaves no truncated dataset, model or report behind. The temporary file of a save is named
``.<target>.tmp-<pid>-<random><suffix>``: it is removed when the save fails or the process is
interrupted, and the next save beside it removes those of processes that no longer run (a
``kill -9`` mid-save). Everything written as JSON goes through :func:`jsonable`; every "same
data?" check hashes with :func:`fingerprint`.
"""

from __future__ import annotations

import atexit
import contextlib
import hashlib
import math
import os
import re
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

import numpy as np

from lyapunov_policy.errors import OutputError

PathLike = str | os.PathLike[str]

_TEMPS: set[Path] = set()  # temporary files of the saves in progress in this process
_STARTED = time.time()  # temporaries without a pid older than this process are stale


def check_output(
    path: PathLike,
    *inputs: PathLike | None,
    force: bool = False,
    kind: Literal["file", "directory"] = "file",
    what: str = "output",
) -> Path:
    """Check, before any work, that ``path`` can be written as a ``kind``; return it.

    Raises :class:`OutputError` when ``path`` is the empty string, is a directory (for a file)
    or an existing non-directory (for a directory), lies under a regular file, or its nearest
    existing folder cannot be written (permissions, a read-only file system); and, unless
    ``force``, when it is the same file as one of ``inputs`` (by resolved path or by inode:
    hard links, symbolic links, ``./a`` and ``a``). ``None`` inputs are skipped. ``what``
    names the path in the messages (``"--report"``).
    """
    text = os.fspath(path)
    if text == "":
        raise OutputError(f"{what}: the path is empty")
    target = Path(text)
    if kind == "file":
        if target.is_dir() or text.endswith(os.sep):
            raise OutputError(f"{what} {text}: is a directory (a file is needed)")
    elif target.exists() and not target.is_dir():
        raise OutputError(f"{what} {text}: exists and is not a directory")
    existing = target if kind == "directory" and target.is_dir() else target.parent
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise OutputError(f"{what} {text}: {existing} is a regular file, not a folder")
    _probe(existing, text, what)
    if kind == "file":
        for source in inputs:
            if source is not None and _same_file(target, Path(source)):
                if not force:
                    raise OutputError(
                        f"{what} {text} is the input {os.fspath(source)}: refusing to overwrite "
                        "it (choose another output, or --force to replace the input)"
                    )
    return target


def _same_file(a: Path, b: Path) -> bool:
    if not (a.exists() and b.exists()):
        return False
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _probe(folder: Path, text: str, what: str) -> None:
    """Create and remove a file in ``folder``: ``os.access`` alone misses a read-only file
    system for root, and some network file systems."""
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError(f"{what} {text}: cannot write in {folder} (permission denied)")
    try:
        fd, name = tempfile.mkstemp(prefix=f".probe.tmp-{os.getpid()}-", dir=folder)
    except OSError as exc:
        raise OutputError(f"{what} {text}: cannot write in {folder} ({exc.strerror})") from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(name)


@contextlib.contextmanager
def atomic_path(path: PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` when the block succeeds.

    The temporary file lives in the same directory (so the rename is atomic on POSIX) and keeps
    the target's suffix (``suffix`` overrides it), because some writers (``np.savez``,
    matplotlib) choose the format from the extension. On any exception (Ctrl-C included) the
    temporary file is removed and the target is left untouched; an ``OSError`` (a full disk, a
    read-only folder) is raised as :class:`OutputError` naming ``path``. Stale temporaries of
    earlier saves of ``path`` by processes that no longer run are removed first.
    """
    target = Path(path)
    if os.fspath(path) == "":
        raise OutputError("output: the path is empty")
    ext = suffix if suffix is not None else target.suffix
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        _sweep(target, ext)
        fd, tmp_name = tempfile.mkstemp(
            prefix=f".{target.name}.tmp-{os.getpid()}-", suffix=ext, dir=target.parent
        )
    except OSError as exc:
        raise OutputError(f"cannot write {target}: {exc.strerror or exc}") from None
    os.close(fd)
    tmp = Path(tmp_name)
    _TEMPS.add(tmp)
    try:
        yield tmp
        # mkstemp creates 0600 (and some writers recreate the file): give it normal permissions
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, target)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise OutputError(f"cannot write {target}: {exc.strerror or exc}") from None
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    finally:
        _TEMPS.discard(tmp)


def _sweep(target: Path, ext: str) -> None:
    """Remove the temporaries of ``target`` left by a killed save: those named with the pid
    of a process that no longer runs, and unnamed ones (older versions) older than us."""
    name = re.escape(target.name)
    ours = re.compile(rf"^\.{name}\.tmp-(\d+)-[A-Za-z0-9_]{{8}}{re.escape(ext)}$")
    legacy = re.compile(rf"^\.{name}\.[a-z0-9_]{{8}}{re.escape(ext)}$")
    with contextlib.suppress(OSError):
        for entry in os.scandir(target.parent):
            m = ours.match(entry.name)
            if m is not None:
                stale = int(m.group(1)) != os.getpid() and not _alive(int(m.group(1)))
            elif legacy.match(entry.name):
                stale = entry.stat(follow_symlinks=False).st_mtime < _STARTED - 1.0
            else:
                continue
            if stale:
                with contextlib.suppress(OSError):
                    os.unlink(entry.path)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True  # someone else's process (or a pid we cannot judge): leave it
    return True


@atexit.register
def _remove_temps() -> None:
    """At exit (SIGTERM under the CLI, which raises KeyboardInterrupt, ends here too)."""
    for tmp in list(_TEMPS):
        with contextlib.suppress(OSError):
            tmp.unlink()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text(path: PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (UTF-8) and return the path."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def write_bytes(path: PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically and return the path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def jsonable(obj: Any) -> Any:
    """A copy of ``obj`` that :func:`json.dumps` writes as strict JSON.

    Mappings get string keys, tuples and arrays become lists, NumPy scalars Python numbers,
    NaN and ±inf become ``null``; any other object is written as its ``str``.
    """
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, int | str | bool) or obj is None:
        return obj
    return str(obj)


def fingerprint(*parts: Any, digits: int = 64) -> str:
    """SHA-256 (hex, first ``digits`` characters) of arrays, scalars, strings or bytes, in order.

    Arrays are hashed by their C-ordered bytes, so the same values in the same dtype and order
    give the same fingerprint.
    """
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, bytes):
            h.update(p)
        elif isinstance(p, str):
            h.update(p.encode())
        else:
            h.update(np.ascontiguousarray(p).tobytes())
    return h.hexdigest()[:digits]
