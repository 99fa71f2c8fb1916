"""The demonstrations dataset: trajectories that all end at one goal, saved as ``.npz``.

Layout of the file (every array validated on load):

* ``positions`` (M, d) and ``velocities`` (M, d): all trajectories stacked; trajectory k is rows
  ``offsets[k] : offsets[k] + lengths[k]``. A trajectory of N+1 positions has N segment
  velocities; its last row (at the goal) carries the velocity 0.
* ``lengths`` (K,) ints summing to M; ``goal`` (d,); ``dt`` scalar (s).
* ``scene``: the scene TOML text the demonstrations were made for ("" when none, e.g. LASA).
* ``metadata``: JSON text (solver settings, failed starts, library version, ...), written
  through :func:`~lyapunov_policy.files.jsonable` (strict JSON: NaN and ±inf become null).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.errors import DatasetError
from lyapunov_policy.files import atomic_path, jsonable

FloatArray = NDArray[np.float64]

_REQUIRED = ("positions", "velocities", "lengths", "goal", "dt")


@dataclass(frozen=True, eq=False)
class Demonstrations:
    """Demonstrated trajectories ending at a common goal. Validated on construction."""

    positions: FloatArray  # (M, d) m
    velocities: FloatArray  # (M, d) m/s
    lengths: NDArray[np.int64]  # (K,) points per trajectory, sum = M
    goal: FloatArray  # (d,) m
    dt: float  # s, time between consecutive points
    scene: str = ""  # scene TOML text
    metadata: dict[str, Any] = field(default_factory=dict)
    goal_tolerance: float | None = None  # max distance of a trajectory end from the goal

    def __post_init__(self) -> None:
        p = np.asarray(self.positions, dtype=np.float64)
        v = np.asarray(self.velocities, dtype=np.float64)
        lengths = np.asarray(self.lengths)
        goal = np.asarray(self.goal, dtype=np.float64).ravel()
        if p.ndim != 2 or p.shape[1] < 1:
            raise DatasetError(f"positions must have shape (M, d), got {p.shape}")
        if p.shape[0] == 0:
            raise DatasetError("the dataset is empty (no positions)")
        if v.shape != p.shape:
            raise DatasetError(
                f"velocities have shape {v.shape} but positions have shape {p.shape}"
            )
        if goal.shape != (p.shape[1],):
            raise DatasetError(f"goal has shape {goal.shape}, expected ({p.shape[1]},)")
        if lengths.ndim != 1 or lengths.size == 0 or not np.issubdtype(lengths.dtype, np.integer):
            raise DatasetError("lengths must be a non-empty 1-D integer array")
        if np.any(lengths < 2):
            k = int(np.argmax(lengths < 2))
            raise DatasetError(
                f"trajectory {k} has {int(lengths[k])} point(s); every trajectory needs >= 2"
            )
        if int(lengths.sum()) != p.shape[0]:
            raise DatasetError(
                f"lengths sum to {int(lengths.sum())} but there are {p.shape[0]} positions"
            )
        for name, arr in (("positions", p), ("velocities", v), ("goal", goal)):
            bad = ~np.isfinite(arr)
            if bad.any():
                row = int(np.argwhere(bad)[0][0])
                raise DatasetError(f"{name} contain NaN or infinite values (first at row {row})")
        dt = float(self.dt)
        if not (np.isfinite(dt) and dt > 0):
            raise DatasetError(f"dt must be a positive number, got {self.dt!r}")
        object.__setattr__(self, "positions", p)
        object.__setattr__(self, "velocities", v)
        object.__setattr__(self, "lengths", lengths.astype(np.int64))
        object.__setattr__(self, "goal", goal)
        object.__setattr__(self, "dt", dt)
        if self.goal_tolerance is not None:
            self.check_ends_at_goal(self.goal_tolerance)

    # -- the goal-tolerance convention (one home: every stage checks ends through these) -----
    def end_errors(self) -> FloatArray:
        """(K,) distance of each demonstration's last point from the goal, m."""
        ends = self.positions[self.offsets + self.lengths - 1]
        return np.linalg.norm(ends - self.goal, axis=1)

    def check_ends_at_goal(self, tolerance: float, allowed: str = "") -> None:
        """Raise :class:`DatasetError` unless every demonstration ends within ``tolerance`` (m)
        of the goal; ``allowed`` explains the tolerance in the message (default: its value)."""
        err = self.end_errors()
        bad = err > tolerance
        if bad.any():
            k = int(np.argmax(err))
            raise DatasetError(
                f"{int(bad.sum())} demonstration(s) do not end at the goal {self.goal.tolist()}: "
                f"demonstration {k} ends {err[k]:.4g} away (allowed: "
                f"{allowed or f'tolerance {tolerance}'}); all demonstrations must end at one goal"
            )

    # -- structure ---------------------------------------------------------------------------
    @property
    def dimension(self) -> int:
        return int(self.positions.shape[1])

    @property
    def n_trajectories(self) -> int:
        return int(self.lengths.size)

    @property
    def offsets(self) -> NDArray[np.int64]:
        """(K,) index of each trajectory's first row."""
        return np.concatenate([[0], np.cumsum(self.lengths)[:-1]]).astype(np.int64)

    @property
    def starts(self) -> FloatArray:
        """(K, d) initial positions."""
        return self.positions[self.offsets]

    def trajectory(self, k: int) -> tuple[FloatArray, FloatArray]:
        """Positions and velocities of trajectory ``k``: (L_k, d) each."""
        o = int(self.offsets[k])
        sl = slice(o, o + int(self.lengths[k]))
        return self.positions[sl], self.velocities[sl]

    def trajectories(self) -> Iterator[tuple[FloatArray, FloatArray]]:
        for k in range(self.n_trajectories):
            yield self.trajectory(k)

    def pairs(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Consecutive pairs within each trajectory: x_n (P, d), x_{n+1} (P, d), v_n (P, d)."""
        last = self.offsets + self.lengths - 1
        mask = np.ones(len(self.positions), dtype=bool)
        mask[last] = False
        idx = np.flatnonzero(mask)
        return self.positions[idx], self.positions[idx + 1], self.velocities[idx]

    def subset(self, indices: ArrayLike) -> Demonstrations:
        """The trajectories at ``indices`` (whole trajectories, in the given order)."""
        idx = np.asarray(indices, dtype=np.int64).ravel()
        if idx.size == 0:
            raise DatasetError("subset: no trajectories selected")
        if np.any((idx < 0) | (idx >= self.n_trajectories)):
            raise DatasetError(f"subset: indices outside 0..{self.n_trajectories - 1}")
        rows = np.concatenate(
            [np.arange(self.offsets[k], self.offsets[k] + self.lengths[k]) for k in idx]
        )
        meta = dict(self.metadata)
        meta["subset_of"] = meta.get("subset_of", self.n_trajectories)
        return Demonstrations(
            self.positions[rows],
            self.velocities[rows],
            self.lengths[idx],
            self.goal,
            self.dt,
            self.scene,
            meta,
        )

    def split(
        self, validation_fraction: float = 0.2, seed: int = 0
    ) -> tuple[Demonstrations, Demonstrations]:
        """Split by whole trajectories into (training, validation), reproducibly by ``seed``."""
        if not 0.0 < validation_fraction < 1.0:
            raise DatasetError(f"validation_fraction must be in (0, 1), got {validation_fraction}")
        k = self.n_trajectories
        if k < 2:
            raise DatasetError("need at least 2 trajectories to split")
        n_val = min(k - 1, max(1, round(validation_fraction * k)))
        perm = np.random.default_rng(seed).permutation(k)
        return self.subset(np.sort(perm[n_val:])), self.subset(np.sort(perm[:n_val]))

    @classmethod
    def from_trajectories(
        cls,
        trajectories: list[tuple[ArrayLike, ArrayLike]],
        goal: ArrayLike,
        dt: float,
        scene: str = "",
        metadata: dict[str, Any] | None = None,
    ) -> Demonstrations:
        """Stack (positions (L, d), velocities (L, d)) pairs into one dataset."""
        if not trajectories:
            raise DatasetError("no trajectories given")
        pos = [np.asarray(p, dtype=np.float64) for p, _ in trajectories]
        vel = [np.asarray(v, dtype=np.float64) for _, v in trajectories]
        for k, (p, v) in enumerate(zip(pos, vel, strict=True)):
            if p.ndim != 2 or p.shape != v.shape:
                raise DatasetError(
                    f"trajectory {k}: positions {p.shape} and velocities {v.shape} must both "
                    "have shape (L, d)"
                )
        return cls(
            np.vstack(pos),
            np.vstack(vel),
            np.array([len(p) for p in pos], dtype=np.int64),
            np.asarray(goal, dtype=np.float64),
            dt,
            scene,
            dict(metadata or {}),
        )

    # -- files ---------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str], **extra: ArrayLike) -> Path:
        """Write the dataset to ``path`` (.npz) atomically. ``extra`` arrays are stored too."""
        with atomic_path(path, suffix=".npz") as tmp:
            arrays: dict[str, Any] = {k: np.asarray(v) for k, v in extra.items()}
            arrays.update(
                positions=self.positions,
                velocities=self.velocities,
                lengths=self.lengths,
                goal=self.goal,
                dt=np.float64(self.dt),
                scene=np.str_(self.scene),
                metadata=np.str_(json.dumps(jsonable(self.metadata))),
            )
            np.savez_compressed(tmp, **arrays)
        return Path(path)


def load_demonstrations(path: str | os.PathLike[str]) -> Demonstrations:
    """Load and validate a dataset written by :meth:`Demonstrations.save`."""
    p = Path(path)
    if not p.is_file():
        raise DatasetError(f"{p}: no such file")
    try:
        with np.load(p, allow_pickle=False) as f:
            missing = [k for k in _REQUIRED if k not in f.files]
            if missing:
                raise DatasetError(f"{p}: not a demonstrations file (missing {', '.join(missing)})")
            data = {k: f[k] for k in f.files}
    except DatasetError:
        raise
    except Exception as exc:  # zipfile/ValueError/OSError: corrupt or not an npz
        raise DatasetError(f"{p}: cannot read as .npz ({type(exc).__name__}: {exc})") from None
    try:
        meta = json.loads(str(data["metadata"])) if "metadata" in data else {}
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{p}: metadata is not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"{p}: metadata must be a JSON object")
    try:
        return Demonstrations(
            data["positions"],
            data["velocities"],
            data["lengths"],
            data["goal"],
            float(data["dt"]),
            str(data["scene"]) if "scene" in data else "",
            meta,
        )
    except DatasetError as exc:
        raise DatasetError(f"{p}: {exc}") from None
