"""The demonstrations dataset: trajectories that all end at one goal, saved as ``.npz``.

Layout of the file (every array validated on load):

* ``positions`` (M, d) and ``velocities`` (M, d): all trajectories stacked; trajectory k is rows
  ``offsets[k] : offsets[k] + lengths[k]``. A trajectory of N+1 positions has N segment
  velocities; its last row (at the goal) carries the velocity 0.
* ``lengths`` (K,) ints summing to M; ``goal`` (d,); ``dt`` scalar (s).
* ``scene``: the scene TOML text the demonstrations were made for ("" when none, e.g. LASA).
* ``metadata``: JSON text (solver settings, failed starts, library version, ...), written
  through :func:`~lyapunov_policy.files.jsonable` (strict JSON: NaN and ±inf become null).

:func:`load_demonstrations` never unpickles (``allow_pickle=False``), reads each array's size
from its header before loading it (``docs/limits.md``), checks types, shapes, finiteness,
lengths against rows, dt, that the scene text parses (and matches the dataset's dimension), and
that the metadata is a JSON object; every problem is a :class:`DatasetError` naming the file.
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

from lyapunov_policy import limits
from lyapunov_policy.demos import importers
from lyapunov_policy.errors import DatasetError, LyapunovPolicyError
from lyapunov_policy.files import atomic_path, jsonable

FloatArray = NDArray[np.float64]

_REQUIRED = ("positions", "velocities", "lengths", "goal", "dt")
_TEXT = ("scene", "metadata")


def _real(value: Any, name: str) -> FloatArray:
    """A float64 array; DatasetError for complex, boolean, string or object values."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise DatasetError(f"{name} is not a numeric array ({exc})") from None
    if raw.dtype.kind not in "iuf":
        raise DatasetError(f"{name} must be real numbers, got an array of dtype {raw.dtype}")
    return raw.astype(np.float64, copy=False)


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
        p = _real(self.positions, "positions")
        v = _real(self.velocities, "velocities")
        lengths = np.asarray(self.lengths)
        goal = _real(self.goal, "goal").ravel()
        if p.ndim != 2 or p.shape[1] < 1:
            raise DatasetError(f"positions must have shape (M, d), got {p.shape}")
        if p.shape[1] > limits.MAX_DATASET_DIMENSION:
            raise DatasetError(
                f"positions have {p.shape[1]} columns, more than the limit of "
                f"{limits.MAX_DATASET_DIMENSION}"
            )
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
        if np.any(lengths > p.shape[0]):
            k = int(np.argmax(lengths > p.shape[0]))
            raise DatasetError(
                f"trajectory {k} has {int(lengths[k])} points but there are {p.shape[0]} rows"
            )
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
        for name, arr in (("positions", p), ("goal", goal)):
            if np.abs(arr).max() > limits.MAX_COORDINATE:
                raise DatasetError(
                    f"{name} exceed ±{limits.MAX_COORDINATE:g} (the limit): up to "
                    f"{np.abs(arr).max():g}"
                )
        dt_raw = np.asarray(self.dt)
        if dt_raw.shape != () or dt_raw.dtype.kind not in "iuf":
            raise DatasetError(f"dt must be one real number, got {self.dt!r}")
        dt = float(dt_raw)
        if not (np.isfinite(dt) and limits.MIN_DT <= dt <= limits.MAX_DURATION):
            raise DatasetError(
                f"dt must be a number in [{limits.MIN_DT:g}, {limits.MAX_DURATION:g}] s "
                f"(the limits), got {self.dt!r}"
            )
        if not isinstance(self.scene, str):
            raise DatasetError(f"scene must be TOML text, got {type(self.scene).__name__}")
        if not isinstance(self.metadata, dict):
            raise DatasetError(f"metadata must be a dict, got {type(self.metadata).__name__}")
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

    # -- importers (one home: lyapunov_policy.demos.importers) --------------------------------
    @classmethod
    def from_trajectories(cls, *args: Any, **kwargs: Any) -> Demonstrations:
        """Trajectories (positions, velocities or times; one dt each or shared).

        See :func:`lyapunov_policy.demos.importers.from_trajectories`.
        """
        return importers.from_trajectories(cls, *args, **kwargs)

    @classmethod
    def from_csv(cls, *args: Any, **kwargs: Any) -> Demonstrations:
        """Recorded CSV trajectories (one file with an id column, or one file each).

        See :func:`lyapunov_policy.demos.importers.from_csv`.
        """
        return importers.from_csv(cls, *args, **kwargs)

    @classmethod
    def from_lasa_mat(cls, *args: Any, **kwargs: Any) -> Demonstrations:
        """A LASA-layout ``.mat`` file (``demos`` cell array of ``pos``/``vel``/``t``/``dt``).

        See :func:`lyapunov_policy.demos.importers.from_lasa_mat`.
        """
        return importers.from_lasa_mat(cls, *args, **kwargs)

    @classmethod
    def from_hdf5(cls, *args: Any, **kwargs: Any) -> Demonstrations:
        """Demonstrations as robomimic writes them (``data/demo_k/obs/<key>``).

        See :func:`lyapunov_policy.demos.importers.from_hdf5`.
        """
        return importers.from_hdf5(cls, *args, **kwargs)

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
    """Load and validate a dataset written by :meth:`Demonstrations.save`.

    DatasetError naming the file for anything that is not such a dataset: a missing or
    unreadable file, a missing array, an array above MAX_DATASET_BYTES (read from its header,
    before loading), wrong types or shapes, NaN or infinite values, lengths that do not match the
    rows, a bad dt, scene text that does not parse or whose dimension differs, metadata that is
    not a JSON object. Nothing is unpickled.
    """
    p = Path(path)
    if p.is_dir():
        raise DatasetError(f"{p}: is a directory, not a dataset file")
    if not p.is_file():
        raise DatasetError(f"{p}: no such file")
    try:
        with np.load(p, allow_pickle=False) as f:
            if not hasattr(f, "files"):
                raise DatasetError(f"{p}: not a demonstrations file (a single .npy array)")
            missing = [k for k in _REQUIRED if k not in f.files]
            if missing:
                raise DatasetError(f"{p}: not a demonstrations file (missing {', '.join(missing)})")
            data = {}
            for k in (*_REQUIRED, *_TEXT):
                if k in f.files:
                    _check_array_size(f, k, p)
                    data[k] = f[k]
    except DatasetError:
        raise
    except Exception as exc:  # zipfile/ValueError/OSError: corrupt, pickled or not an npz
        raise DatasetError(f"{p}: cannot read as .npz ({type(exc).__name__}: {exc})") from None
    scene = _text(data, "scene", p)
    meta = _metadata(_text(data, "metadata", p), p)
    try:
        demos = Demonstrations(
            data["positions"],
            data["velocities"],
            data["lengths"],
            data["goal"],
            data["dt"],
            scene,
            meta,
        )
    except DatasetError as exc:
        raise DatasetError(f"{p}: {exc}") from None
    _check_scene(demos, p)
    return demos


def _check_array_size(f: Any, key: str, p: Path) -> None:
    """DatasetError when array ``key`` of the open npz ``f`` would decompress to more than
    MAX_DATASET_BYTES (its shape and dtype come from the .npy header, nothing is loaded)."""
    with f.zip.open(f"{key}.npy") as member:
        fmt = np.lib.format
        version = fmt.read_magic(member)
        read = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
        shape, _, dtype = read(member)
    nbytes = float(np.prod(shape, dtype=np.float64)) * dtype.itemsize
    if nbytes > limits.MAX_DATASET_BYTES:
        raise DatasetError(
            f"{p}: array {key!r} of shape {shape} would take {nbytes:.3g} bytes, more than "
            f"the limit of {limits.MAX_DATASET_BYTES}"
        )


def _text(data: dict[str, Any], key: str, p: Path) -> str:
    """The text field ``key`` ("" when absent): one string, at most MAX_TEXT_BYTES."""
    if key not in data:
        return "" if key == "scene" else "{}"
    arr = data[key]
    if arr.shape != () or arr.dtype.kind != "U":
        raise DatasetError(f"{p}: {key} must be one string, got an array {arr.dtype} {arr.shape}")
    text = str(arr)
    if len(text) > limits.MAX_TEXT_BYTES:
        raise DatasetError(
            f"{p}: {key} has {len(text)} characters, more than the limit of {limits.MAX_TEXT_BYTES}"
        )
    return text


def _metadata(text: str, p: Path) -> dict[str, Any]:
    """The metadata JSON object (strict JSON: NaN and ±Infinity are refused)."""

    def constant(name: str) -> Any:
        raise DatasetError(f"{p}: metadata is not strict JSON ({name})")

    try:
        meta = json.loads(text, parse_constant=constant)
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{p}: metadata is not valid JSON ({exc})") from None
    except RecursionError:
        raise DatasetError(f"{p}: metadata is nested too deeply") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"{p}: metadata must be a JSON object, got {type(meta).__name__}")
    return meta


def _check_scene(demos: Demonstrations, p: Path) -> None:
    """The stored scene text parses and has the dataset's dimension."""
    if not demos.scene:
        return
    from lyapunov_policy.scene.scene import parse_scene

    try:
        scene = parse_scene(demos.scene, where=f"{p} (stored scene)")
    except LyapunovPolicyError as exc:
        raise DatasetError(f"{p}: the stored scene is not valid: {exc}") from None
    if scene.dimension != demos.dimension:
        raise DatasetError(
            f"{p}: the dataset is {demos.dimension}D but its stored scene "
            f"{scene.name!r} is {scene.dimension}D"
        )
