"""Drawing a scene: obstacles, limits and goal (shared by every figure)."""

from __future__ import annotations

from typing import Any

from lyapunov_policy.scene.scene import Scene


def draw_scene(ax: Any, scene: Scene, goal: bool = True, limits: bool = True) -> None:
    """Draw the obstacles (grey), the workspace box and the goal (green dot) of a 2D scene."""
    from matplotlib.patches import Polygon, Rectangle

    if scene.dimension != 2:
        raise ValueError("draw_scene draws 2D scenes; use the 3D plotting helpers for 3D")
    for obs in scene.obstacles:
        ax.add_patch(
            Polygon(obs.hull.world_vertices, closed=True, facecolor="0.55", edgecolor="0.2", lw=1)
        )
    if limits:
        lo, hi = scene.lower, scene.upper
        ax.add_patch(
            Rectangle(
                (float(lo[0]), float(lo[1])),
                *(hi - lo),
                fill=False,
                edgecolor="0.3",
                lw=1,
                ls="--",
                zorder=0,
            )
        )
    if goal:
        ax.plot(*scene.goal, "o", color="limegreen", ms=9, mec="darkgreen", zorder=10)
    pad = 0.02 * scene.scale
    ax.set_xlim(scene.lower[0] - pad, scene.upper[0] + pad)
    ax.set_ylim(scene.lower[1] - pad, scene.upper[1] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def new_figure(scene: Scene, size: float = 5.0) -> tuple[Any, Any]:
    """A figure and axes sized to the scene's aspect ratio (Agg backend, no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ext = scene.upper - scene.lower
    aspect = float(ext[1] / ext[0]) if scene.dimension == 2 else 1.0
    fig, ax = plt.subplots(figsize=(size, max(2.0, size * aspect)))
    return fig, ax


def save_figure(fig: Any, path: str) -> None:
    """Save a figure atomically as PNG and close it."""
    import matplotlib.pyplot as plt

    from lyapunov_policy.files import atomic_path

    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=130, bbox_inches="tight")
    plt.close(fig)


__all__ = ["draw_scene", "new_figure", "save_figure"]
