"""3D figures: a scene's convex obstacles as translucent hulls, task-space paths, starts, goal.

The paper's shelf figures (Experiments 2-3): rollouts in 3D with green starts and an orange
goal, one panel per (method, with/without obstacle avoidance).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.scene.scene import Scene

FloatArray = NDArray[np.float64]

#: Colours of the markers shared by the 3D figures (the paper's: green starts, orange goal).
START_COLOUR = "tab:green"
GOAL_COLOUR = "darkorange"


def _faces(vertices: FloatArray) -> list[FloatArray]:
    """Triangles (3, 3) of the convex hull of ``vertices`` (V, 3)."""
    from scipy.spatial import ConvexHull as QHull

    hull = QHull(vertices)
    return [vertices[s] for s in hull.simplices]


def draw_scene_3d(
    ax: Any,
    scene: Scene,
    goal: bool = True,
    skip: Sequence[str] = ("table",),
    alpha: float = 0.18,
) -> None:
    """Draw the obstacles of a 3D ``scene`` (translucent grey hulls, ``skip`` left out: the
    table would hide everything below it), the goal (orange) and set equal-ish axes over the
    workspace limits."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    if scene.dimension != 3:
        raise ValueError(f"draw_scene_3d draws 3D scenes; {scene.name!r} is {scene.dimension}D")
    for obs in scene.obstacles:
        if obs.name in skip:
            continue
        poly = Poly3DCollection(
            _faces(obs.hull.world_vertices), facecolor="0.5", edgecolor="none", alpha=alpha
        )
        ax.add_collection3d(poly)
    if goal:
        ax.scatter(*scene.goal, color=GOAL_COLOUR, s=60, depthshade=False, zorder=10)
    lo, hi = scene.lower, scene.upper
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(min(lo[2], 0.0), hi[2])
    ax.set_box_aspect(tuple(float(v) for v in (hi - np.minimum(lo, [lo[0], lo[1], 0.0]))))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.view_init(elev=22, azim=-125)


def plot_paths_3d(
    scene: Scene,
    panels: Mapping[str, Sequence[FloatArray]],
    title: str | None = None,
    max_paths: int = 60,
) -> tuple[Any, Any]:
    """One 3D panel per entry of ``panels`` (title → list of paths (T_i, 3), m): the scene, each
    path (blue), its start (green) and the goal (orange). At most ``max_paths`` paths per
    panel (evenly chosen). Returns (figure, axes array)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = max(1, len(panels))
    cols = min(n, 2)
    rows = (n + cols - 1) // cols
    fig = plt.figure(figsize=(5.6 * cols, 4.8 * rows))
    axes = []
    for i, (name, paths) in enumerate(panels.items()):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        draw_scene_3d(ax, scene)
        keep = np.unique(np.linspace(0, len(paths) - 1, min(max_paths, len(paths))).astype(int))
        for k in keep if len(paths) else []:
            p = np.asarray(paths[k], dtype=np.float64)
            ax.plot(p[:, 0], p[:, 1], p[:, 2], color="tab:blue", lw=0.8, alpha=0.75)
            ax.scatter(*p[0], color=START_COLOUR, s=10, depthshade=False)
        ax.set_title(name, fontsize=10)
        axes.append(ax)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig, np.array(axes, dtype=object)


__all__ = ["GOAL_COLOUR", "START_COLOUR", "draw_scene_3d", "plot_paths_3d"]
