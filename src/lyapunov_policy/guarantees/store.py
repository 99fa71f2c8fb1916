"""The run directory of a certificate: decided cells streamed to disk, resumable.

:func:`~lyapunov_policy.guarantees.certify.certify` decides the cells of each level in batches
of ``cell_batch`` cells; every decided batch is written here as one ``.npz`` file (atomically:
a batch file is whole or absent), so the leaves never accumulate in memory during the run and
an interrupted run (Ctrl-C, a killed process, a lost worker) resumes from the batches already
on disk. ``run.json`` names the run (the policy's and the scene's fingerprints and the settings
that change the result); a directory of another run is refused, never overwritten.

Layout::

    run.json                    {"key": {...}, "levels": {"0": {...}, ...}}
    level_00/batch_0000000.npz  the decided cells of batch 0 of level 0
    ...

A batch file holds one row per cell: ``idx`` (n, d) integer corners on the finest grid,
``status``, ``vlo``/``vhi``, ``rlo``/``rhi`` (n, d) the reach boxes, ``split`` (the cell is split
into the next level), ``kind`` (−1, or the counterexample kind of a refuted cell) and the scalar
``size``. A level is complete when ``run.json`` lists it (with its batch and split counts).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from lyapunov_policy.errors import CertificateError
from lyapunov_policy.files import atomic_path, jsonable, write_text

#: The manifest of a run directory.
MANIFEST = "run.json"
#: The columns of a batch file.
BATCH_KEYS = ("idx", "status", "vlo", "vhi", "rlo", "rhi", "split", "kind", "size")


class RunStore:
    """One certificate's run directory (see the module docstring).

    ``key``: what identifies the run (JSON-able); a directory whose ``run.json`` holds another
    key is refused with :class:`CertificateError` naming the first differing entry.
    """

    def __init__(self, root: str | Path, key: dict[str, Any]) -> None:
        self.root = Path(root)
        self.key = jsonable(key)
        self.levels: dict[str, dict[str, Any]] = {}
        manifest = self.root / MANIFEST
        if manifest.exists():
            self._resume(manifest)
        elif self.root.exists() and any(self.root.iterdir()):
            raise CertificateError(
                f"run directory {self.root} is not empty and holds no {MANIFEST}: "
                "give an empty or new directory"
            )
        else:
            try:
                self.root.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise CertificateError(f"cannot create run directory {self.root}: {exc}") from None
            self._write_manifest()

    def _resume(self, manifest: Path) -> None:
        try:
            data = json.loads(manifest.read_text(encoding="utf-8"))
            old_key, levels = data["key"], data["levels"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise CertificateError(f"{manifest}: not a certificate run manifest ({exc})") from None
        if old_key != self.key:
            diff = sorted(
                k for k in set(old_key) | set(self.key) if old_key.get(k) != self.key.get(k)
            )
            first = diff[0] if diff else "?"
            raise CertificateError(
                f"run directory {self.root} holds another run ({first}: "
                f"{old_key.get(first)!r} there, {self.key.get(first)!r} now): give a new "
                "directory or remove this one"
            )
        self.levels = levels

    @property
    def resumed_batches(self) -> int:
        """Batch files already on disk (0 for a new run)."""
        return sum(1 for _ in self.root.glob("level_*/batch_*.npz"))

    def _write_manifest(self) -> None:
        write_text(self.root / MANIFEST, json.dumps({"key": self.key, "levels": self.levels}))

    def _path(self, level: int, k: int) -> Path:
        return self.root / f"level_{level:02d}" / f"batch_{k:07d}.npz"

    def has(self, level: int, k: int) -> bool:
        """Whether batch ``k`` of ``level`` was decided (its file is whole: written atomically)."""
        return self._path(level, k).exists()

    def write(self, level: int, k: int, rows: dict[str, Any]) -> None:
        """Write batch ``k`` of ``level`` (the :data:`BATCH_KEYS` columns), atomically."""
        path = self._path(level, k)
        with atomic_path(path) as tmp:
            np.savez(tmp, **{key: rows[key] for key in BATCH_KEYS})

    def read(self, level: int, k: int) -> dict[str, Any]:
        """The columns of batch ``k`` of ``level``."""
        path = self._path(level, k)
        try:
            with np.load(path) as f:
                return {key: f[key] for key in BATCH_KEYS}
        except (OSError, ValueError, KeyError) as exc:
            raise CertificateError(
                f"{path}: unreadable batch of the run ({exc}); remove it to recompute it"
            ) from None

    def batches(self, level: int, n: int | None = None) -> Iterator[dict[str, Any]]:
        """The ``n`` batches of ``level`` (default: all of a complete level), in order."""
        for k in range(int(self.levels[str(level)]["batches"]) if n is None else n):
            yield self.read(level, k)

    def complete(self, level: int) -> bool:
        return str(level) in self.levels

    def finish_level(self, level: int, info: dict[str, Any]) -> None:
        """Record ``level`` as complete (``info``: its batch count, splits, cells, time)."""
        self.levels[str(level)] = jsonable(info)
        self._write_manifest()

    def remove(self) -> None:
        """Delete the run directory (after the certificate was written)."""
        shutil.rmtree(self.root, ignore_errors=True)


__all__ = ["BATCH_KEYS", "MANIFEST", "RunStore"]
