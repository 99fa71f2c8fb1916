"""Drawing demonstrations: red trajectories with arrows over the scene (paper Fig. 2a, 3a)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.errors import DatasetError
from lyapunov_policy.numerics import unit_rows
from lyapunov_policy.plotting.output import check_figure_path, save_figure
from lyapunov_policy.plotting.scene import draw_scene, new_figure
from lyapunov_policy.scene.scene import Scene, parse_scene

#: Arrows drawn at most over the whole figure (dense datasets get sparser arrows).
MAX_ARROWS = 1200
#: Trajectories drawn by default; denser datasets show an evenly spread subset (and say so).
MAX_TRAJECTORIES = 400


def scene_of(demos: Demonstrations, where: str = "dataset") -> Scene | None:
    """The scene stored in ``demos`` (its TOML text), or None when it stores none (e.g. LASA)."""
    if not demos.scene:
        return None
    return parse_scene(demos.scene, where=f"{where}: stored scene")


def draw_demonstrations(
    ax: Any,
    demos: Demonstrations,
    arrows: bool = True,
    color: str = "red",
) -> None:
    """Draw every 2D trajectory of ``demos`` as a line with arrows along its velocity and the
    goal as a green dot (no scene; see :func:`plot_demonstrations`)."""
    if demos.dimension != 2:
        raise DatasetError(f"draw_demonstrations draws 2D datasets, this one is {demos.dimension}D")
    lw = 0.9 if demos.n_trajectories <= 200 else 0.5
    for pos, _ in demos.trajectories():
        ax.plot(pos[:, 0], pos[:, 1], "-", color=color, lw=lw, alpha=0.8, zorder=3)
    if arrows:
        per_traj = max(1, MAX_ARROWS // demos.n_trajectories)
        pts, dirs = [], []
        for pos, vel in demos.trajectories():
            idx = np.unique(np.linspace(0, len(pos) - 2, min(per_traj, len(pos) - 1)).astype(int))
            u = unit_rows(vel[idx])  # (n, 2), 0 where the demonstration stands still
            moving = np.any(u != 0, axis=1)
            pts.append(pos[idx][moving])
            dirs.append(u[moving])
        p, u = np.vstack(pts), np.vstack(dirs)
        ax.quiver(
            p[:, 0], p[:, 1], u[:, 0], u[:, 1], color=color, angles="xy", pivot="mid",
            scale=45, width=0.003, headwidth=4, headlength=5, zorder=4,
        )  # fmt: skip
    ax.plot(*demos.goal, "o", color="limegreen", ms=9, mec="darkgreen", zorder=10)


def plot_demonstrations(
    demos: Demonstrations,
    scene: Scene | None = None,
    arrows: bool = True,
    title: str | None = None,
    max_trajectories: int | None = MAX_TRAJECTORIES,
) -> tuple[Any, Any]:
    """A figure of ``demos`` over ``scene`` (default: the scene stored in the dataset); 2D only.

    At most ``max_trajectories`` evenly spread trajectories are drawn (None: all)."""
    if demos.dimension != 2:
        raise DatasetError(f"plot_demonstrations draws 2D datasets, this one is {demos.dimension}D")
    scene = scene if scene is not None else scene_of(demos)
    if scene is not None:
        fig, ax = new_figure(scene)
        draw_scene(ax, scene)
    else:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5.0, 5.0))
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    shown = demos
    k = demos.n_trajectories
    if max_trajectories is not None and 0 < max_trajectories < k:
        shown = demos.subset(np.unique(np.linspace(0, k - 1, max_trajectories).astype(int)))
    draw_demonstrations(ax, shown, arrows=arrows)
    name = scene.name if scene is not None else "demonstrations"
    count = f"{k}" if shown is demos else f"{shown.n_trajectories} of {k}"
    ax.set_title(title if title is not None else f"{name}: {count} demonstrations")
    return fig, ax


def save_demonstrations_plot(
    demos: Demonstrations,
    path: str | os.PathLike[str],
    scene: Scene | None = None,
    arrows: bool = True,
    max_trajectories: int | None = MAX_TRAJECTORIES,
) -> Path:
    """Plot ``demos`` (see :func:`plot_demonstrations`) and save it atomically as PDF, SVG or
    PNG by ``path``'s suffix (checked before drawing)."""
    check_figure_path(path)
    fig, _ = plot_demonstrations(demos, scene, arrows, max_trajectories=max_trajectories)
    save_figure(fig, path)
    return Path(path)


__all__ = ["draw_demonstrations", "plot_demonstrations", "save_demonstrations_plot", "scene_of"]
