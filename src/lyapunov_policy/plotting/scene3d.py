"""3D figures: a scene's convex obstacles, task-space paths, starts, goal.

The paper's shelf figures (Experiments 2-3): rollouts in 3D with green starts and an orange
goal, one panel per (method, with/without obstacle avoidance). The boards are drawn so that
the compartment and the goal inside it stay visible (``style``): as wire frames (the default),
cut open (only the faces turned away from the viewer are filled, the inside walls), or as the
old translucent solids. ``elev``/``azim`` (degrees) choose the view.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.scene.scene import Scene

FloatArray = NDArray[np.float64]
BoardStyle = Literal["wire", "cut", "solid"]

#: Colours of the markers shared by the 3D figures (the paper's: green starts, orange goal).
START_COLOUR = "tab:green"
GOAL_COLOUR = "darkorange"
BOARD_COLOUR = "#8d6e63"  # wood
#: The default view (degrees): from the front left, above the shelf, into the compartment.
ELEV, AZIM = 18.0, -150.0
#: Drawing order (the 3D axes' depth sorting is turned off: paths and the goal stay on top).
Z_FACES, Z_EDGES, Z_PATHS, Z_MARKERS = 1, 2, 3, 5


def facets(vertices: FloatArray) -> list[tuple[FloatArray, FloatArray]]:
    """The planar facets of the convex hull of ``vertices`` (V, 3): (corner loop (k, 3) in
    order, outward unit normal (3,)) each, coplanar triangles merged."""
    from scipy.spatial import ConvexHull as QHull

    hull = QHull(vertices)
    out = []
    seen = np.zeros(len(hull.equations), dtype=bool)
    for i, eq in enumerate(hull.equations):
        if seen[i]:
            continue
        same = np.all(np.abs(hull.equations - eq) < 1e-9, axis=1)
        seen |= same
        corners = vertices[np.unique(hull.simplices[same])]
        normal = eq[:3]
        centre = corners.mean(axis=0)
        u = corners[0] - centre
        u /= np.linalg.norm(u)
        w = np.cross(normal, u)
        order = np.argsort(np.arctan2((corners - centre) @ w, (corners - centre) @ u))
        out.append((corners[order], normal))
    return out


def view_direction(elev: float, azim: float) -> FloatArray:
    """Unit vector (3,) from the scene towards the viewer of a matplotlib 3D view (degrees)."""
    e, a = np.radians(elev), np.radians(azim)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def draw_hull_3d(
    ax: Any,
    vertices: FloatArray,
    style: BoardStyle = "wire",
    colour: str = BOARD_COLOUR,
    elev: float = ELEV,
    azim: float = AZIM,
    alpha: float | None = None,
) -> None:
    """One convex hull (V, 3) in ``style``: "wire" (edges, faint faces), "cut" (edges, the faces
    turned away from the viewer filled) or "solid" (translucent faces)."""
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    eye = view_direction(elev, azim)
    loops = facets(vertices)
    if style == "solid":
        faces, a = [c for c, _ in loops], 0.18 if alpha is None else alpha
    elif style == "cut":
        faces, a = [c for c, n in loops if n @ eye < 0], 0.45 if alpha is None else alpha
    else:
        faces, a = [c for c, _ in loops], 0.05 if alpha is None else alpha
    poly = Poly3DCollection(faces, facecolor=colour, edgecolor="none", alpha=a)
    poly.set_zorder(Z_FACES)
    ax.add_collection3d(poly)
    if style != "solid":
        edges = [np.stack([c, np.roll(c, -1, axis=0)], axis=1) for c, _ in loops]  # (k, 2, 3)
        lines = Line3DCollection(np.concatenate(edges), colors=colour, linewidths=0.9)
        lines.set_zorder(Z_EDGES)
        ax.add_collection3d(lines)


def draw_scene_3d(
    ax: Any,
    scene: Scene,
    goal: bool = True,
    skip: Sequence[str] = ("table",),
    style: BoardStyle = "wire",
    elev: float = ELEV,
    azim: float = AZIM,
    limits: bool = True,
) -> None:
    """Draw the obstacles of a 3D ``scene`` that reach into its limits (``skip`` left out: the
    table would hide everything below it) in ``style`` (see :func:`draw_hull_3d`), the goal
    (orange, on top of all), the workspace limits as a dotted box, and view it from
    ``elev``/``azim`` (degrees) with axes to scale over the limits."""
    if scene.dimension != 3:
        raise ValueError(f"draw_scene_3d draws 3D scenes; {scene.name!r} is {scene.dimension}D")
    ax.computed_zorder = False  # draw in the Z_* order: the goal and paths are never hidden
    lo, hi = scene.lower, scene.upper
    z0 = min(lo[2], 0.0)  # down to the table top: the boards below the limits show
    shown_lo = np.array([lo[0], lo[1], z0])
    for obs in scene.obstacles:
        v = obs.hull.world_vertices
        inside = np.all(v.max(axis=0) >= shown_lo) and np.all(v.min(axis=0) <= hi)
        if obs.name not in skip and inside:
            draw_hull_3d(ax, v, style, elev=elev, azim=azim)
    if limits:
        _draw_box_edges(ax, lo, hi)
    if goal:
        ax.scatter(
            *scene.goal, color=GOAL_COLOUR, s=80, edgecolors="black", depthshade=False,
            zorder=Z_MARKERS,
        )  # fmt: skip
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(z0, hi[2])
    ax.set_box_aspect(tuple(float(v) for v in (hi - np.array([lo[0], lo[1], z0]))))
    ax.locator_params(nbins=4)
    ax.tick_params(labelsize=7)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.zaxis.set_rotate_label(False)
    ax.set_zlabel("z [m]", rotation=90)
    ax.view_init(elev=elev, azim=azim)


def _draw_box_edges(ax: Any, lo: FloatArray, hi: FloatArray) -> None:
    """The 12 edges of the axis-aligned box [lo, hi] (3,), dotted grey."""
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
    pts = lo + corners * (hi - lo)  # (8, 3)
    for i in range(8):
        for j in range(i + 1, 8):
            if np.sum(corners[i] != corners[j]) == 1:
                seg = pts[[i, j]]
                ax.plot(*seg.T, color="0.5", lw=0.6, ls=":", zorder=Z_EDGES)


def plot_paths_3d(
    scene: Scene,
    panels: Mapping[str, Sequence[FloatArray]],
    title: str | None = None,
    max_paths: int = 60,
    style: BoardStyle = "wire",
    elev: float = ELEV,
    azim: float = AZIM,
) -> tuple[Any, Any]:
    """One 3D panel per entry of ``panels`` (title → list of paths (T_i, 3), m): the scene
    (``style``, ``elev``, ``azim``: see :func:`draw_scene_3d`), each path (blue), its start
    (green) and the goal (orange). At most ``max_paths`` paths per panel (evenly chosen).
    Returns (figure, axes array)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    n = max(1, len(panels))
    cols = min(n, 2)
    rows = (n + cols - 1) // cols
    fig = plt.figure(figsize=(5.6 * cols, 4.8 * rows))
    axes = []
    for i, (name, paths) in enumerate(panels.items()):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        draw_scene_3d(ax, scene, style=style, elev=elev, azim=azim)
        keep = np.unique(np.linspace(0, len(paths) - 1, min(max_paths, len(paths))).astype(int))
        for k in keep if len(paths) else []:
            p = np.asarray(paths[k], dtype=np.float64)
            ax.plot(p[:, 0], p[:, 1], p[:, 2], color="tab:blue", lw=0.8, alpha=0.75, zorder=Z_PATHS)
            ax.scatter(*p[0], color=START_COLOUR, s=10, depthshade=False, zorder=Z_MARKERS)
        ax.set_title(name, fontsize=10)
        axes.append(ax)
    fig.legend(
        handles=[
            Line2D([], [], color="tab:blue", label="path"),
            Line2D([], [], ls="", marker="o", ms=4, color=START_COLOUR, label="start"),
            Line2D([], [], ls="", marker="o", color=GOAL_COLOUR, mec="black", label="goal"),
            Line2D([], [], color=BOARD_COLOUR, label="obstacle (boards)"),
        ],
        loc="lower center",
        ncol=4,
        fontsize=8,
        frameon=False,
    )
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    return fig, np.array(axes, dtype=object)


__all__ = [
    "AZIM",
    "ELEV",
    "GOAL_COLOUR",
    "START_COLOUR",
    "BoardStyle",
    "draw_hull_3d",
    "draw_scene_3d",
    "facets",
    "plot_paths_3d",
    "view_direction",
]
