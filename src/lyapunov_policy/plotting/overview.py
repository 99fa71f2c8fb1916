"""The scene figure, drawn before collecting: obstacles, the obstacles grown by the robot, the
no-go band (d_safe), the limits, the goal, the valid start cells and the robot's hull at a few
of them; 2D and 3D (:func:`plot_scene`)."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.plotting.output import check_figure_path, save_figure
from lyapunov_policy.plotting.scene import (
    START_COLOUR,
    draw_cspace,
    draw_hull,
    draw_no_go,
    draw_scene,
    legend_below,
    new_figure,
    scene_legend_handles,
)
from lyapunov_policy.plotting.scene3d import AZIM, ELEV, BoardStyle, draw_hull_3d, draw_scene_3d
from lyapunov_policy.scene.scene import Scene


def plot_scene(
    scene: Scene,
    path: str | os.PathLike[str] | None = None,
    hull_at: ArrayLike | int = 5,
    step: float | None = None,
    resolution: int = 200,
    style: BoardStyle = "wire",
    elev: float = ELEV,
    azim: float = AZIM,
    title: str | None = None,
) -> tuple[Any, Any]:
    """A figure of ``scene`` as the collection will see it: the obstacles, the limits, the goal
    and the valid start cells of the start grid (``step`` m, default the scene's grid step);
    in 2D also the obstacles grown by the robot's shape and the band closer than d_safe
    (computed on a ``resolution`` grid). The robot's hull is drawn at ``hull_at``: positions
    (K, d) m, or a count of start cells evenly picked (0: none; the goal is always one). In 3D
    the boards are drawn in ``style`` from ``elev``/``azim`` degrees (see
    :func:`~lyapunov_policy.plotting.scene3d.draw_scene_3d`). With ``path`` (PDF, SVG or PNG,
    checked before drawing) the figure is saved and closed. Returns (figure, axes)."""
    if path is not None:
        check_figure_path(path)
    starts = scene.valid_starts(step)  # (S, d) m
    grid = scene.grid(step)
    if isinstance(hull_at, int | np.integer):
        k = min(int(hull_at), len(starts))
        picks = (
            starts[np.unique(np.linspace(0, len(starts) - 1, k).round().astype(int))]
            if k
            else starts[:0]
        )
        at = np.vstack([picks, scene.goal[None]])
    else:
        at = np.atleast_2d(np.asarray(hull_at, dtype=np.float64)).reshape(-1, scene.dimension)
    if scene.dimension == 2:
        fig, ax = _plot_2d(scene, starts, at, resolution)
    else:
        fig, ax = _plot_3d(scene, starts, at, style, elev, azim)
    ax.set_title(
        title
        if title is not None
        else f"{scene.name}: {len(starts)} valid start cells of {len(grid)} grid points",
        fontsize=10,
    )
    if path is not None:
        save_figure(fig, path)
    return fig, ax


def _plot_2d(scene: Scene, starts: np.ndarray, at: np.ndarray, resolution: int) -> tuple[Any, Any]:
    from lyapunov_policy.plotting.field import field_grid

    fig, ax = new_figure(scene, size=6.0)
    gx, gy, pts = field_grid(scene, resolution)
    distance = scene.min_distance(pts).reshape(len(gy), len(gx))  # (ny, nx) m
    draw_no_go(ax, scene, gx, gy, distance)
    draw_cspace(ax, scene)
    draw_scene(ax, scene)
    ax.plot(starts[:, 0], starts[:, 1], ".", color=START_COLOUR, ms=4, zorder=5)
    draw_hull(ax, scene, at)
    handles = scene_legend_handles(scene, starts="valid start cell", hull=len(at) > 0)
    legend_below(ax, handles)
    return fig, ax


def _plot_3d(
    scene: Scene, starts: np.ndarray, at: np.ndarray, style: BoardStyle, elev: float, azim: float
) -> tuple[Any, Any]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    from lyapunov_policy.plotting.scene3d import BOARD_COLOUR, GOAL_COLOUR, Z_MARKERS

    fig = plt.figure(figsize=(7.0, 6.0))
    ax = fig.add_subplot(projection="3d")
    draw_scene_3d(ax, scene, style=style, elev=elev, azim=azim)
    ax.scatter(*starts.T, color=START_COLOUR, s=3, alpha=0.5, depthshade=False, zorder=Z_MARKERS)
    for p in at:
        draw_hull_3d(ax, scene.robot.vertices + p, "wire", colour="#ff8f00", elev=elev, azim=azim)
    ax.legend(
        handles=[
            Line2D([], [], color=BOARD_COLOUR, label="obstacle"),
            Line2D([], [], ls="", marker="o", color=GOAL_COLOUR, mec="black", label="goal"),
            Line2D([], [], ls="", marker=".", color=START_COLOUR, label="valid start cell"),
            Line2D([], [], color="#ff8f00", label="robot hull"),
            Line2D([], [], color="0.5", ls=":", label="limits"),
        ],
        loc="upper left",
        fontsize=7,
        frameon=False,
    )
    return fig, ax


__all__ = ["plot_scene"]
