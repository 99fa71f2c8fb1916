"""The LASA benchmark figure: one panel per shape for one method."""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np


def draw_lasa_grid(
    drawings: dict[str, dict[str, Any]],
    rows: dict[str, dict[str, Any]],
    method: str,
    path: str | os.PathLike[str],
    columns: int = 6,
) -> None:
    """Save a grid of panels, one per shape, to ``path`` (PDF, SVG or PNG by its suffix, checked
    before drawing; atomically).

    ``drawings[shape]`` holds what :func:`lyapunov_policy.experiments.lasa.run_lasa` collected:
    ``demos``
    (list of (L, 2) mm), ``rollouts`` (test rollouts, list of (T, 2) mm) with
    ``test_numbers``, the field ``field`` (n, n, 2) on ``grid_x`` × ``grid_y``,
    ``spurious_ends`` (S, 2) and the panel box ``lower``/``upper``; ``rows[shape]`` its
    metrics (the panel title shows DTW and the spurious count). Demonstrations are grey,
    rollouts coloured, streamlines faint, spurious end points red crosses, the target a star.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lyapunov_policy.plotting.output import check_figure_path, save_figure

    check_figure_path(path)
    shapes = list(drawings)
    if not shapes:
        raise ValueError("draw_lasa_grid: nothing to draw")
    ncols = min(columns, len(shapes))
    nrows = math.ceil(len(shapes) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(2.6 * ncols, 2.6 * nrows), squeeze=False)
    colours = [f"C{k}" for k in range(10)]
    for ax in axes.ravel()[len(shapes) :]:
        ax.set_axis_off()
    for ax, shape in zip(axes.ravel(), shapes, strict=False):
        d = drawings[shape]
        uv = np.asarray(d["field"])
        speed = np.linalg.norm(uv, axis=2)
        if np.any(speed > 0):
            ax.streamplot(
                d["grid_x"],
                d["grid_y"],
                uv[..., 0],
                uv[..., 1],
                color="#b3cde3",  # faint blue: the field is context, not the result
                linewidth=0.5,
                density=0.8,
                arrowsize=0.6,
                zorder=1,
            )
        for demo in d["demos"]:
            ax.plot(demo[:, 0], demo[:, 1], color="0.55", lw=1.0, zorder=2)
        for k, (traj, number) in enumerate(zip(d["rollouts"], d["test_numbers"], strict=True)):
            c = colours[k % len(colours)]
            ax.plot(traj[:, 0], traj[:, 1], color=c, lw=1.4, zorder=3, label=f"demo {number}")
            ax.plot(traj[0, 0], traj[0, 1], "o", color=c, ms=3, zorder=4)
        ends = np.asarray(d["spurious_ends"]).reshape(-1, 2)
        if len(ends):
            ax.plot(ends[:, 0], ends[:, 1], "x", color="red", ms=4, zorder=5)
        ax.plot(0.0, 0.0, "*", color="black", ms=8, zorder=6)
        ax.set_xlim(d["lower"][0], d["upper"][0])
        ax.set_ylim(d["lower"][1], d["upper"][1])
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        r = rows[shape]
        ax.set_title(
            f"{shape}\nDTW {r['dtw']:.2f} mm, spur. {r['spurious']}/{r['grid_starts']}",
            fontsize=8,
        )
    fig.suptitle(
        f"LASA, {method}\ndemonstrations grey, rollouts from test starts coloured, "
        "spurious ends red x",
        fontsize=10,
    )
    fig.tight_layout()
    save_figure(fig, path)


__all__ = ["draw_lasa_grid"]
