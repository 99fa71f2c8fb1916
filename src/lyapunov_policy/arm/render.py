"""Animations of a simulated rollout: rendered frames, written as a looping GIF.

Rendering is headless (MuJoCo: ``MUJOCO_GL=egl`` first, then ``osmesa``; PyBullet: its
TinyRenderer).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.arm.simulator import Simulator
from lyapunov_policy.arm.tracker import TrackResult
from lyapunov_policy.errors import SimulationError
from lyapunov_policy.files import atomic_path


def write_gif(
    frames: Sequence[NDArray[np.uint8]], path: str | os.PathLike[str], fps: float = 20.0
) -> Path:
    """Write RGB frames (H, W, 3) as a looping GIF at ``fps``, atomically; the path back.
    Raises :class:`SimulationError` for no frames."""
    from PIL import Image

    if not frames:
        raise SimulationError("write_gif: no frames")
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    with atomic_path(path, suffix=".gif") as tmp:
        images[0].save(
            tmp,
            format="GIF",
            save_all=True,
            append_images=images[1:],
            duration=max(1, round(1000.0 / fps)),
            loop=0,
        )
    return Path(path)


def render_rollout(
    sim: Simulator,
    result: TrackResult,
    path: str | os.PathLike[str] | None = None,
    frames: int = 40,
    fps: float = 20.0,
) -> list[NDArray[np.uint8]]:
    """Replay ``result``'s joint path in ``sim`` and render ``frames`` evenly spaced frames
    (start marked green, goal orange); with ``path``, also write them as a GIF."""
    idx = np.unique(np.linspace(0, len(result.joints) - 1, max(frames, 2)).round().astype(int))
    markers = [(result.payload[0], "start"), (sim.scene.goal, "goal")]
    images = []
    for i in idx:
        sim.set_joints(result.joints[i])
        images.append(sim.render(markers))
    if path is not None:
        write_gif(images, path, fps)
    return images


__all__ = ["render_rollout", "write_gif"]
