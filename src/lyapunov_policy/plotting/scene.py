"""Drawing a 2D scene (shared by every 2D figure): obstacles, limits, goal, the obstacles grown
by the robot's shape (C-space), the no-go band of width d_safe around them, the robot's hull,
and the legend entries for each."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.plotting.output import save_figure
from lyapunov_policy.scene.scene import Scene
from lyapunov_policy.scene.shapes import outline

#: Colours shared by the 2D figures.
OBSTACLE_COLOUR = "0.55"
CSPACE_COLOUR = "0.3"
NO_GO_COLOUR = "#ef9a9a"  # light red: closer than d_safe to an obstacle
GOAL_COLOUR = "limegreen"
START_COLOUR = "#1565c0"
HULL_COLOUR = "#ff8f00"


def draw_scene(ax: Any, scene: Scene, goal: bool = True, limits: bool = True) -> None:
    """Draw the obstacles (grey), the workspace box and the goal (green dot) of a 2D scene."""
    from matplotlib.patches import Polygon, Rectangle

    if scene.dimension != 2:
        raise ValueError("draw_scene draws 2D scenes; use the 3D plotting helpers for 3D")
    for obs in scene.obstacles:
        ax.add_patch(
            Polygon(
                outline(obs.hull),  # a curved shape's exact boundary
                closed=True,
                facecolor=OBSTACLE_COLOUR,
                edgecolor="0.2",
                lw=1,
            )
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
        ax.plot(*scene.goal, "o", color=GOAL_COLOUR, ms=9, mec="darkgreen", zorder=10)
    pad = 0.02 * scene.scale
    ax.set_xlim(scene.lower[0] - pad, scene.upper[0] + pad)
    ax.set_ylim(scene.lower[1] - pad, scene.upper[1] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def draw_cspace(ax: Any, scene: Scene, zorder: float = 4) -> None:
    """The obstacles grown by the robot's shape, O_j ⊕ (−R) (dashed): the reference point of
    the robot touches an obstacle exactly on these outlines."""
    from matplotlib.patches import Polygon

    clearance = scene.clearance
    cs = clearance.minkowski if clearance is not None else []
    ells = clearance.ellipse_terms if clearance is not None else [None] * len(cs)
    for c, ell in zip(cs, ells, strict=True):
        ax.add_patch(
            Polygon(
                outline(c) if ell is None else ell.boundary(),  # exact for an ellipse
                closed=True,
                fill=False,
                ls="--",
                lw=0.8,
                ec=CSPACE_COLOUR,
                zorder=zorder,
            )
        )


def draw_no_go(
    ax: Any, scene: Scene, gx: np.ndarray, gy: np.ndarray, distance: np.ndarray, zorder: float = 2
) -> None:
    """Fill the band 0 <= distance < d_safe (light red) on the grid ``gx`` (nx,) × ``gy`` (ny,);
    ``distance`` (ny, nx) is the robot's signed distance to the nearest obstacle, m."""
    d = scene.safety_distance
    if d <= 0 or not np.any((distance >= 0) & (distance < d)):
        return
    ax.contourf(gx, gy, distance, levels=[0.0, d], colors=[NO_GO_COLOUR], alpha=0.7, zorder=zorder)


def draw_hull(ax: Any, scene: Scene, at: ArrayLike, zorder: float = 6, **style: Any) -> None:
    """The robot's hull (outline, orange) placed at each position of ``at`` (K, 2), m."""
    from matplotlib.collections import PolyCollection

    pts = np.atleast_2d(np.asarray(at, dtype=np.float64))  # (K, 2)
    verts = outline(scene.robot)[None, :, :] + pts[:, None, :]  # (K, V, 2)
    kw = {"facecolor": "none", "edgecolor": HULL_COLOUR, "linewidth": 1.0, **style}
    ax.add_collection(PolyCollection(list(verts), zorder=zorder, **kw))


def scene_legend_handles(
    scene: Scene, goal: bool = True, starts: str | None = None, hull: bool = False
) -> list[Any]:
    """Legend handles of what :func:`draw_scene`, :func:`draw_cspace`, :func:`draw_no_go` and
    :func:`draw_hull` draw (``starts``: the label of start dots, None: none)."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles: list[Any] = []
    if scene.obstacles:
        handles += [
            Patch(facecolor=OBSTACLE_COLOUR, edgecolor="0.2", label="obstacle"),
            Line2D([], [], ls="--", lw=0.8, color=CSPACE_COLOUR, label="grown by the robot"),
        ]
        if scene.safety_distance > 0:
            handles.append(
                Patch(color=NO_GO_COLOUR, label=f"closer than d_safe = {scene.safety_distance:g} m")
            )
    if goal:
        handles.append(
            Line2D([], [], ls="", marker="o", color=GOAL_COLOUR, mec="darkgreen", label="goal")
        )
    if starts:
        handles.append(Line2D([], [], ls="", marker=".", color=START_COLOUR, label=starts))
    if hull:
        handles.append(Patch(facecolor="none", edgecolor=HULL_COLOUR, label="robot hull"))
    return handles


def legend_below(ax: Any, handles: list[Any], ncol: int = 3) -> Any:
    """A legend under the axes (it covers nothing of the drawing)."""
    return ax.legend(
        handles=handles,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.12),
        ncol=min(ncol, max(1, len(handles))),
        fontsize=7,
        frameon=False,
    )


def new_figure(scene: Scene, size: float = 5.0) -> tuple[Any, Any]:
    """A figure and axes sized to the scene's aspect ratio (Agg backend, no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ext = scene.upper - scene.lower
    aspect = float(ext[1] / ext[0]) if scene.dimension == 2 else 1.0
    fig, ax = plt.subplots(figsize=(size, max(2.0, size * aspect)))
    return fig, ax


__all__ = [
    "draw_cspace",
    "draw_hull",
    "draw_no_go",
    "draw_scene",
    "legend_below",
    "new_figure",
    "save_figure",
    "scene_legend_handles",
]
