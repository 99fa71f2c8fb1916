"""2D rollout animations: the robot's hull and its growing path over the scene, one frame per
time slice, written as GIF or MP4 by the file's suffix
(:func:`~lyapunov_policy.arm.render.write_animation`)."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.arm.render import check_animation_path, write_animation
from lyapunov_policy.errors import MetricsError
from lyapunov_policy.evaluation.rollout import Rollouts
from lyapunov_policy.plotting.field import ROLLOUT_COLOURS, field_grid, rollout_status
from lyapunov_policy.plotting.scene import (
    HULL_COLOUR,
    OBSTACLE_COLOUR,
    START_COLOUR,
    draw_cspace,
    draw_no_go,
    draw_scene,
    new_figure,
)
from lyapunov_policy.scene.scene import Scene
from lyapunov_policy.scene.shapes import outline


def rollout_frames(
    scene: Scene,
    rollouts: Rollouts,
    frames: int = 60,
    max_rollouts: int = 30,
    width: int = 960,
    resolution: int = 120,
) -> list[NDArray[np.uint8]]:
    """RGB frames (H, W, 3) of ``rollouts`` (recorded positions needed) over the 2D ``scene``:
    ``frames`` time slices evenly spread up to the last step any shown run moved, at most
    ``max_rollouts`` runs (evenly picked), ``width`` pixels wide. Each run's path so far is
    drawn in its final status colour (reached black, stuck orange, collided red), its start as
    a blue dot and the robot's hull (orange) at its current position. Moving obstacles
    (``scene.moving``) are drawn at their pose of each frame's time (the rollouts'
    ``start_time`` + k·dt), filled grey with a red edge; the grown C-space outline and the
    d_safe band are drawn for the static obstacles only."""
    from matplotlib.collections import PolyCollection

    if scene.dimension != 2:
        raise ValueError("rollout animations draw 2D scenes; use the arm renderer for 3D")
    if rollouts.positions is None:
        raise MetricsError("rollouts were run with record=False: no positions to animate")
    idx = np.unique(np.linspace(0, len(rollouts) - 1, min(len(rollouts), max_rollouts)).astype(int))
    pos = rollouts.positions[idx]  # (n, T+1, 2) m
    status = rollout_status(rollouts)[idx]
    done = rollouts.reached_step[idx]
    last = int(np.max(np.where(done >= 0, done, rollouts.steps))) if len(idx) else 0
    times = np.unique(np.linspace(0, last, max(frames, 2)).round().astype(int))

    fig, ax = new_figure(scene, size=6.0)
    fig.set_dpi(width / fig.get_figwidth())
    gx, gy, pts = field_grid(scene, resolution)
    still = _static_part(scene)
    draw_no_go(ax, still, gx, gy, still.min_distance(pts).reshape(len(gy), len(gx)))
    draw_cspace(ax, still)
    draw_scene(ax, still)
    movers = PolyCollection(
        [], facecolor=OBSTACLE_COLOUR, edgecolor="#c62828", linewidths=1.0, zorder=4
    )
    ax.add_collection(movers)
    t0 = float(rollouts.info.get("start_time", 0.0))
    ax.plot(pos[:, 0, 0], pos[:, 0, 1], ".", color=START_COLOUR, ms=4, zorder=6)
    lines = [
        ax.plot([], [], color=ROLLOUT_COLOURS[s], lw=0.9, alpha=0.8, zorder=5)[0] for s in status
    ]
    hulls = PolyCollection([], facecolor="none", edgecolor=HULL_COLOUR, linewidths=0.9, zorder=7)
    ax.add_collection(hulls)
    ax.set_title(f"{scene.name}: t = 0.00 s", fontsize=10)  # laid out with its title
    fig.tight_layout()
    images = []
    for t in times:
        for line, p in zip(lines, pos, strict=True):
            line.set_data(p[: t + 1, 0], p[: t + 1, 1])
        hulls.set_verts(list(scene.robot.vertices[None] + pos[:, t, None, :]))
        if scene.moving:
            movers.set_verts(_moving_outlines(scene, t0 + t * rollouts.dt))
        ax.set_title(f"{scene.name}: t = {t0 + t * rollouts.dt:.2f} s", fontsize=10)
        images.append(_canvas_rgb(fig))
    import matplotlib.pyplot as plt

    plt.close(fig)
    return images


def _static_part(scene: Scene) -> Scene:
    """The scene with its static obstacles only (the moving ones are drawn frame by frame)."""
    if not scene.moving:
        return scene
    return replace(scene, obstacles=tuple(o for o in scene.obstacles if o.motion is None))


def _moving_outlines(scene: Scene, t: float) -> list[NDArray[np.float64]]:
    """Outlines (n, 2) of the moving obstacles at time ``t`` (s)."""
    at = scene.at(t)
    return [
        np.asarray(outline(o.hull))
        for o, orig in zip(at.obstacles, scene.obstacles, strict=True)
        if orig.motion is not None
    ]


def _canvas_rgb(fig: Any) -> NDArray[np.uint8]:
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba(), dtype=np.uint8)[..., :3].copy()


def animate_rollouts(
    scene: Scene,
    rollouts: Rollouts,
    path: str | os.PathLike[str],
    fps: float = 20.0,
    frames: int = 60,
    max_rollouts: int = 30,
    width: int = 960,
) -> Path:
    """Animate ``rollouts`` over ``scene`` (see :func:`rollout_frames`) into ``path``: a GIF or
    an MP4 by its suffix, checked before anything is drawn; the path back."""
    check_animation_path(path)
    images = rollout_frames(scene, rollouts, frames, max_rollouts, width)
    return write_animation(images, path, fps)


__all__ = ["animate_rollouts", "rollout_frames"]
