"""The LASA handwriting ``.mat`` layout as :class:`~lyapunov_policy.demos.dataset.Demonstrations`
(:func:`from_lasa_mat`).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.demos.importers.trajectories import D, FloatArray, from_trajectories
from lyapunov_policy.errors import DatasetError


def from_lasa_mat(
    cls: Callable[..., D],
    path: str | os.PathLike[str],
    *,
    goal: ArrayLike | None = None,
    goal_tolerance: float | None = None,
    snap_to_goal: bool = False,
) -> D:
    """Trajectories from a ``.mat`` file in the LASA handwriting layout.

    The file holds ``demos``, a 1×K cell array of structs with ``pos`` (d, L) positions,
    ``t`` (1, L) time stamps (s) and optionally ``vel`` (d, L) velocities (used, last column
    set to 0; else segment velocities from ``t``); a struct without ``t`` needs a scalar
    ``dt``. Units are those of the file (the LASA data are in mm and mm/s). The goal defaults
    to the mean of the end points (the LASA shapes end at the origin).
    """
    import scipy.io

    p = Path(path)
    if not p.is_file():
        raise DatasetError(f"{p}: no such .mat file")
    try:
        mat = scipy.io.loadmat(str(p))
    except Exception as exc:  # scipy raises ValueError, TypeError, OSError... for a bad file
        what = f"{type(exc).__name__}: {exc}"
        raise DatasetError(f"{p}: cannot read as a MATLAB file ({what})") from None
    cells = mat.get("demos")
    if not isinstance(cells, np.ndarray) or cells.dtype != object or cells.size == 0:
        raise DatasetError(f"{p}: no 'demos' cell array (the LASA layout: demos{{k}}.pos, .t)")
    trajs, vels, times = [], [], []
    for k, cell in enumerate(cells.ravel()):
        pos, vel, t = _mat_demo(f"{p}: demos{{{k + 1}}}", cell)
        trajs.append(pos)
        vels.append(vel)
        times.append(t)
    has_vel = all(v is not None for v in vels)
    try:
        return from_trajectories(
            cls,
            trajs,
            goal,
            metadata={"source": str(p), "layout": "LASA .mat"},
            times=times,
            velocities=vels if has_vel else None,  # type: ignore[arg-type]
            goal_tolerance=goal_tolerance,
            snap_to_goal=snap_to_goal,
        )
    except DatasetError as exc:
        raise DatasetError(f"{p}: {exc}") from None


def _mat_demo(where: str, cell: Any) -> tuple[FloatArray, FloatArray | None, FloatArray]:
    """(positions (L, d), velocities (L, d) or None, times (L,)) of one struct of ``demos``."""
    s = np.asarray(cell).ravel()
    if s.size != 1 or s.dtype.names is None or "pos" not in s.dtype.names:
        raise DatasetError(f"{where}: expected a struct with a 'pos' field")
    rec = s[0]
    names = set(s.dtype.names)

    def field(name: str) -> FloatArray:
        try:
            return np.asarray(rec[name], dtype=np.float64)
        except (TypeError, ValueError):
            raise DatasetError(f"{where}.{name}: not a numeric array") from None

    pos = field("pos")
    if pos.ndim != 2 or pos.shape[1] < 2:
        raise DatasetError(f"{where}.pos: expected a (d, L) matrix, got shape {pos.shape}")
    n = pos.shape[1]
    vel = field("vel").T.copy() if "vel" in names else None
    if vel is not None and vel.shape != (n, pos.shape[0]):
        raise DatasetError(f"{where}.vel: shape {vel.T.shape}, expected {pos.shape}")
    if "t" in names:
        t = field("t").ravel()
    elif "dt" in names and field("dt").size == 1:
        t = np.arange(n, dtype=np.float64) * float(field("dt").ravel()[0])
    else:
        raise DatasetError(f"{where}: needs 't' (time stamps) or a scalar 'dt'")
    if t.shape != (n,):
        raise DatasetError(f"{where}.t: {t.size} time stamps for {n} positions")
    return pos.T.copy(), vel, t


__all__ = ["from_lasa_mat"]
