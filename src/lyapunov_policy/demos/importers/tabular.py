"""CSV recordings as :class:`~lyapunov_policy.demos.dataset.Demonstrations`: one file with an id
column, a folder of files or a list of files, one trajectory each (:func:`from_csv`).
"""

from __future__ import annotations

import csv
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.demos.importers.trajectories import D, FloatArray, from_trajectories
from lyapunov_policy.errors import DatasetError


def from_csv(
    cls: Callable[..., D],
    path: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    *,
    position_columns: Sequence[str] | None = None,
    velocity_columns: Sequence[str] | None = None,
    id_column: str = "trajectory",
    time_column: str = "t",
    dt_column: str = "dt",
    dt: float | None = None,
    goal: ArrayLike | None = None,
    scene: Any = None,
    delimiter: str = ",",
    goal_tolerance: float | None = None,
    snap_to_goal: bool = False,
) -> D:
    """Trajectories from CSV: one file with an ``id_column``, or one file per trajectory.

    ``path``: a file, a folder (every ``*.csv`` in it, sorted by name, one trajectory each) or
    a list of files. The first line that is not empty and does not start with ``#`` is the
    header. Rows of one trajectory keep their file order; a file with an ``id_column``
    (default ``trajectory``) holds one trajectory per id value (in order of first appearance),
    a file without one holds a single trajectory. Time: the argument ``dt`` (s), else a
    ``time_column`` (default ``t``, time stamps in s), else a ``dt_column`` (default ``dt``,
    constant within a trajectory). ``position_columns``: default every other column (e.g.
    ``x, y``); ``velocity_columns`` (e.g. ``vx, vy``): recorded velocities, m/s. Other
    arguments as :func:`from_trajectories`.
    """
    files = _csv_files(path)
    trajs: list[FloatArray] = []
    vels: list[FloatArray] = []
    times: list[FloatArray] = []
    sources: list[str] = []
    for f in files:
        header, rows = _read_csv(f, delimiter)
        special = (id_column, time_column, dt_column)
        cols = _csv_columns(f, header, position_columns, velocity_columns, special)
        ids = rows[:, header.index(id_column)] if id_column in header else np.zeros(len(rows))
        for value in dict.fromkeys(ids.tolist()):
            sel = rows[ids == value]
            where = f"{f}: trajectory {value:g}" if id_column in header else str(f)
            if len(sel) < 2:
                raise DatasetError(f"{where}: {len(sel)} row(s); a trajectory needs >= 2")
            trajs.append(sel[:, cols["positions"]])
            if cols["velocities"]:
                vels.append(sel[:, cols["velocities"]])
            times.append(_csv_times(where, header, sel, dt, time_column, dt_column))
            sources.append(where)
    try:
        return from_trajectories(
            cls,
            trajs,
            goal,
            scene=scene,
            metadata={"source": [str(f) for f in files], "trajectories": sources},
            times=times,
            velocities=vels or None,
            goal_tolerance=goal_tolerance,
            snap_to_goal=snap_to_goal,
        )
    except DatasetError as exc:
        raise DatasetError(f"{files[0] if len(files) == 1 else path}: {exc}") from None


def _csv_files(path: Any) -> list[Path]:
    if isinstance(path, str | os.PathLike):
        p = Path(path)
        if p.is_dir():
            files = sorted(p.glob("*.csv"))
            if not files:
                raise DatasetError(f"{p}: the folder holds no .csv files")
            return files
        paths = [p]
    else:
        paths = [Path(x) for x in path]
    if not paths:
        raise DatasetError("no CSV files given")
    for p in paths:
        if not p.is_file():
            raise DatasetError(f"{p}: no such CSV file")
    return paths


def _read_csv(path: Path, delimiter: str) -> tuple[list[str], FloatArray]:
    """(header names, rows (R, C) as floats) of a CSV file, errors naming the line."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = enumerate(csv.reader(fh, delimiter=delimiter), 1)
            lines = [(n, r) for n, r in reader if r and not r[0].lstrip().startswith("#")]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise DatasetError(f"{path}: cannot read as CSV ({exc})") from None
    if len(lines) < 2:
        raise DatasetError(f"{path}: needs a header line and at least two rows of numbers")
    header = [h.strip() for h in lines[0][1]]
    if len(set(header)) != len(header):
        raise DatasetError(f"{path}: repeated column names in the header {header}")
    rows = []
    for n, r in lines[1:]:
        if len(r) != len(header):
            raise DatasetError(f"{path}: line {n} has {len(r)} fields, the header {len(header)}")
        try:
            rows.append([float(v) for v in r])
        except ValueError:
            raise DatasetError(f"{path}: line {n}: not all fields are numbers: {r}") from None
    arr = np.array(rows, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        n = lines[1 + int(np.argwhere(~np.isfinite(arr))[0][0])][0]
        raise DatasetError(f"{path}: line {n}: NaN or infinite value")
    return header, arr


def _csv_columns(
    path: Path,
    header: list[str],
    positions: Sequence[str] | None,
    velocities: Sequence[str] | None,
    special: tuple[str, ...],
) -> dict[str, list[int]]:
    """Column indices of the positions and (optional) velocities."""
    for names in (positions, velocities):
        missing = [c for c in names or () if c not in header]
        if missing:
            raise DatasetError(f"{path}: no column {missing[0]!r} (columns: {', '.join(header)})")
    if positions is None:
        skip = {*special, *(velocities or ())}
        positions = [h for h in header if h not in skip]
    if not positions:
        raise DatasetError(f"{path}: no position columns (columns: {', '.join(header)})")
    if velocities is not None and len(velocities) != len(positions):
        raise DatasetError(
            f"{path}: {len(velocities)} velocity columns for {len(positions)} position columns"
        )
    return {
        "positions": [header.index(c) for c in positions],
        "velocities": [header.index(c) for c in velocities or ()],
    }


def _csv_times(
    where: str, header: list[str], rows: FloatArray, dt: float | None, t_col: str, dt_col: str
) -> FloatArray:
    """(L,) time stamps of one trajectory's rows, s."""
    if dt is not None:
        return np.arange(len(rows), dtype=np.float64) * float(dt)
    if t_col in header:
        return rows[:, header.index(t_col)]
    if dt_col in header:
        steps = rows[:, header.index(dt_col)]
        if np.ptp(steps) > 1e-9 * abs(steps[0]):
            raise DatasetError(f"{where}: column {dt_col!r} is not constant within a trajectory")
        return np.arange(len(rows)) * steps[0]
    raise DatasetError(
        f"{where}: no time information: add a {t_col!r} (time stamps, s) or {dt_col!r} column, "
        "or pass dt="
    )


__all__ = ["from_csv"]
