"""Arrays as :class:`~lyapunov_policy.demos.dataset.Demonstrations`, and what every importer
shares: :func:`from_trajectories` (the dataset's velocity, time-step and goal conventions, see
:mod:`lyapunov_policy.demos.importers`), the ``FloatArray`` alias and the class type ``D``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.errors import DatasetError

FloatArray = NDArray[np.float64]
D = TypeVar("D")


def _as_pair(item: Any) -> tuple[FloatArray, FloatArray | None]:
    """(positions, velocities or None) of one trajectory: an (L, d) array or a (pos, vel) pair."""
    if isinstance(item, tuple | list) and len(item) == 2 and np.ndim(item[0]) == 2:
        return np.array(item[0], dtype=np.float64), np.array(item[1], dtype=np.float64)
    return np.array(item, dtype=np.float64), None  # copies: snap_to_goal writes to them


def _steps(dt: Any, times: Sequence[ArrayLike] | None, lengths: list[int]) -> list[FloatArray]:
    """(L_k − 1,) time steps of every trajectory from ``dt`` (one or K numbers) or ``times``."""
    k = len(lengths)
    if (dt is None) == (times is None):
        raise DatasetError("give exactly one of dt (one number or one per trajectory) or times")
    if times is not None:
        if len(times) != k:
            raise DatasetError(f"times: {len(times)} arrays for {k} trajectories")
        out = []
        for i, (t, n) in enumerate(zip(times, lengths, strict=True)):
            t = np.asarray(t, dtype=np.float64).ravel()
            if t.shape != (n,) or not np.all(np.isfinite(t)):
                raise DatasetError(f"trajectory {i}: times must be {n} finite numbers")
            h = np.diff(t)
            if np.any(h <= 0):
                j = int(np.argmax(h <= 0))
                raise DatasetError(
                    f"trajectory {i}: times must increase strictly (t[{j + 1}] = {t[j + 1]} "
                    f"after t[{j}] = {t[j]})"
                )
            out.append(h)
        return out
    steps = np.asarray(dt, dtype=np.float64).ravel()
    if steps.size == 1:
        steps = np.full(k, steps[0])
    if steps.size != k:
        raise DatasetError(f"dt: {steps.size} time steps for {k} trajectories")
    bad = ~(np.isfinite(steps) & (steps > 0))
    if bad.any():
        i = int(np.argmax(bad))
        raise DatasetError(f"trajectory {i}: dt must be a positive number, got {steps[i]}")
    return [np.full(n - 1, h) for n, h in zip(lengths, steps, strict=True)]


def _scene_parts(scene: Any) -> tuple[str, FloatArray | None]:
    """(scene TOML text, goal or None) of a Scene, a TOML text or None."""
    if scene is None or scene == "":
        return "", None
    if isinstance(scene, str):
        from lyapunov_policy.scene.scene import parse_scene

        scene = parse_scene(scene, where="<scene>")
    return str(scene.source), np.asarray(scene.goal, dtype=np.float64)


def from_trajectories(
    cls: Callable[..., D],
    trajectories: Sequence[Any],
    goal: ArrayLike | None = None,
    dt: float | Sequence[float] | None = None,
    scene: Any = None,
    metadata: dict[str, Any] | None = None,
    *,
    times: Sequence[ArrayLike] | None = None,
    velocities: Sequence[ArrayLike] | None = None,
    goal_tolerance: float | None = None,
    snap_to_goal: bool = False,
) -> D:
    """Stack K trajectories into one dataset.

    ``trajectories``: K position arrays (L_k, d) in m, or (positions, velocities) pairs of
    (L_k, d) each (the velocities are then used as given). ``dt`` (s): one time step for all,
    or one per trajectory; or ``times``: K arrays (L_k,) of time stamps, s (strictly
    increasing, uniform or not). ``velocities``: K recorded (L_k, d) velocity arrays, m/s
    (their last row is set to 0); default: the segment velocities of the positions.
    ``goal`` (d,): default the scene's goal, else the mean of the end points. ``scene``: a
    :class:`~lyapunov_policy.scene.scene.Scene` or its TOML text, stored with the data.
    With one time step per trajectory (a list ``dt`` or ``times``) ``metadata["dt_per_demo"]``
    holds each trajectory's mean step and the dataset's ``dt`` is their mean.
    """
    if len(trajectories) == 0:
        raise DatasetError("no trajectories given")
    pairs = [_as_pair(t) for t in trajectories]
    pos = [p for p, _ in pairs]
    for k, p in enumerate(pos):
        if p.ndim != 2 or len(p) < 2 or p.shape[1] != pos[0].shape[1]:
            raise DatasetError(
                f"trajectory {k}: positions have shape {p.shape}; every trajectory needs "
                f"(L >= 2, d) with the same d ({pos[0].shape[1] if pos[0].ndim == 2 else '?'})"
            )
    lengths = [len(p) for p in pos]
    steps = _steps(dt, times, lengths)
    vel = _velocities(pos, pairs, velocities, steps)
    text, scene_goal = _scene_parts(scene)
    meta = dict(metadata or {})
    per_demo = [float(h.mean()) for h in steps]
    one_dt = times is None and np.size(np.asarray(dt, dtype=np.float64)) == 1
    if not one_dt:
        meta["dt_per_demo"] = per_demo
    if goal is None:
        goal = scene_goal if scene_goal is not None else np.mean([p[-1] for p in pos], axis=0)
    g = np.asarray(goal, dtype=np.float64).ravel()
    if snap_to_goal and g.shape == pos[0][-1].shape:
        for p, v in zip(pos, vel, strict=True):
            p[-1] = g
            v[-1] = 0.0
    return cls(
        np.vstack(pos),
        np.vstack(vel),
        np.array(lengths, dtype=np.int64),
        g,
        float(steps[0][0]) if one_dt else float(np.mean(per_demo)),
        text,
        meta,
        goal_tolerance=goal_tolerance,
    )


def _velocities(
    pos: list[FloatArray],
    pairs: list[tuple[FloatArray, FloatArray | None]],
    velocities: Sequence[ArrayLike] | None,
    steps: list[FloatArray],
) -> list[FloatArray]:
    """Given pair velocities as they are; recorded ``velocities`` with the last row 0; else
    segment velocities (L_k, d) with the last row 0."""
    if velocities is not None and len(velocities) != len(pos):
        raise DatasetError(f"velocities: {len(velocities)} arrays for {len(pos)} trajectories")
    out = []
    for k, (p, (_, given)) in enumerate(zip(pos, pairs, strict=True)):
        if given is None and velocities is not None:
            given = np.array(velocities[k], dtype=np.float64)
            if given.shape == p.shape:
                given[-1] = 0.0
        if given is None:
            given = np.zeros_like(p)
            given[:-1] = np.diff(p, axis=0) / steps[k][:, None]
        elif given.shape != p.shape:
            raise DatasetError(
                f"trajectory {k}: velocities {given.shape} and positions {p.shape} must both "
                "have shape (L, d)"
            )
        out.append(given)
    return out


__all__ = ["from_trajectories"]
