"""robomimic HDF5 files as :class:`~lyapunov_policy.demos.dataset.Demonstrations`
(:func:`from_hdf5`; needs ``h5py``, the ``hdf5`` extra).
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.demos.importers.trajectories import D, FloatArray, from_trajectories
from lyapunov_policy.errors import DatasetError

#: robomimic's default low-dimensional end-effector position key.
ROBOMIMIC_POSITION_KEY = "robot0_eef_pos"
HDF5_HINT = "pip install 'lyapunov-policy[hdf5]'  (or: pip install h5py)"


def from_hdf5(
    cls: Callable[..., D],
    path: str | os.PathLike[str],
    *,
    position_key: str | None = None,
    velocity_key: str | None = None,
    dt: float | None = None,
    filter_key: str | None = None,
    goal: ArrayLike | None = None,
    scene: Any = None,
    goal_tolerance: float | None = None,
    snap_to_goal: bool = False,
) -> D:
    """Trajectories from an HDF5 file as robomimic writes it (needs ``h5py``: the ``hdf5``
    extra).

    Layout: a group ``data`` with one group per demonstration (``demo_0``, ``demo_1``, ...,
    taken in numeric order), each with ``obs/<position_key>`` (T, d) positions (default
    ``robot0_eef_pos``, or the only observation when there is one). ``velocity_key``: a
    dataset path inside each demo group (``"actions"``, ``"obs/robot0_eef_vel_lin"``) whose
    first d columns are velocities (m/s); default: segment velocities. ``dt`` (s): default
    1 / ``control_freq`` from ``data.attrs["env_args"]`` (robomimic's JSON of the environment).
    ``filter_key``: only the demos listed in ``mask/<filter_key>`` (``"train"``, ``"valid"``).
    """
    h5py = _h5py()
    p = Path(path)
    if not p.is_file():
        raise DatasetError(f"{p}: no such HDF5 file")
    try:
        fh = h5py.File(str(p), "r")
    except OSError as exc:
        raise DatasetError(f"{p}: cannot read as HDF5 ({exc})") from None
    with fh:
        if "data" not in fh or not isinstance(fh["data"], h5py.Group):
            raise DatasetError(f"{p}: no group 'data' (robomimic layout: data/demo_k/obs/...)")
        data = fh["data"]
        names = _hdf5_demo_names(p, fh, data, filter_key)
        step = _hdf5_dt(p, data, dt)
        trajs: list[FloatArray] = []
        vels: list[Any] = []
        for name in names:
            pos, vel = _hdf5_demo(f"{p}: data/{name}", data[name], position_key, velocity_key)
            trajs.append(pos)
            vels.append(vel)
    try:
        return from_trajectories(
            cls,
            trajs,
            goal,
            step,
            scene,
            {"source": str(p), "layout": "robomimic HDF5", "demos": names},
            velocities=vels if velocity_key else None,
            goal_tolerance=goal_tolerance,
            snap_to_goal=snap_to_goal,
        )
    except DatasetError as exc:
        raise DatasetError(f"{p}: {exc}") from None


def _h5py() -> Any:
    try:
        import h5py
    except ImportError as exc:
        raise DatasetError(
            f"reading HDF5 needs the optional package h5py ({exc}); install the 'hdf5' extra: "
            f"{HDF5_HINT}"
        ) from None
    return h5py


def _hdf5_demo_names(p: Path, fh: Any, data: Any, filter_key: str | None) -> list[str]:
    def number(name: str) -> tuple[int, str]:
        m = re.search(r"(\d+)$", name)
        return (int(m.group(1)) if m else -1, name)

    names = sorted((k for k in data if k.startswith("demo")), key=number)
    if filter_key is not None:
        mask = f"mask/{filter_key}"
        if mask not in fh:
            raise DatasetError(f"{p}: no filter key {mask!r}")
        wanted = {v.decode() if isinstance(v, bytes) else str(v) for v in fh[mask][()]}
        names = [n for n in names if n in wanted]
    if not names:
        raise DatasetError(f"{p}: no demonstrations (groups data/demo_*) found")
    return names


def _hdf5_dt(p: Path, data: Any, dt: float | None) -> float:
    import json

    if dt is not None:
        return float(dt)
    raw = data.attrs.get("env_args")
    try:
        env = json.loads(raw.decode() if isinstance(raw, bytes) else str(raw))
        freq = float(env["env_kwargs"]["control_freq"])
    except (TypeError, ValueError, KeyError):
        raise DatasetError(
            f"{p}: no time step: data.attrs['env_args'] has no env_kwargs.control_freq; pass dt="
        ) from None
    if not freq > 0:
        raise DatasetError(f"{p}: control_freq must be > 0, got {freq}")
    return 1.0 / freq


def _hdf5_demo(
    where: str, group: Any, position_key: str | None, velocity_key: str | None
) -> tuple[FloatArray, FloatArray | None]:
    """(positions (T, d), velocities (T, d) or None) of one demo group."""
    if "obs" not in group:
        raise DatasetError(f"{where}: no 'obs' group")
    obs = group["obs"]
    key = position_key
    if key is None:
        only = len(obs) == 1 and ROBOMIMIC_POSITION_KEY not in obs
        key = next(iter(obs)) if only else ROBOMIMIC_POSITION_KEY
    if key not in obs:
        raise DatasetError(f"{where}: no observation {key!r} (obs holds: {', '.join(obs)})")
    pos = np.asarray(obs[key][()], dtype=np.float64)
    if pos.ndim != 2:
        raise DatasetError(f"{where}/obs/{key}: expected (T, d) positions, got shape {pos.shape}")
    if velocity_key is None:
        return pos, None
    if velocity_key not in group:
        raise DatasetError(f"{where}: no dataset {velocity_key!r}")
    vel = np.asarray(group[velocity_key][()], dtype=np.float64)
    if vel.ndim != 2 or vel.shape[0] != len(pos) or vel.shape[1] < pos.shape[1]:
        raise DatasetError(
            f"{where}/{velocity_key}: shape {vel.shape}, expected ({len(pos)}, >= {pos.shape[1]})"
        )
    return pos, vel[:, : pos.shape[1]].copy()


__all__ = ["HDF5_HINT", "ROBOMIMIC_POSITION_KEY", "from_hdf5"]
