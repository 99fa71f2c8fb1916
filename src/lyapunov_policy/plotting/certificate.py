"""The certificate figure: certified (green), refuted (red), undecided (grey), goal (blue) and
obstacle-boundary (orange) cells over the scene, with the certified level set V = ρ of the
region of attraction."""

from __future__ import annotations

from typing import Any

import numpy as np

from lyapunov_policy.guarantees.certify import (
    BOUNDARY,
    CERTIFIED,
    GOAL,
    REFUTED,
    UNDECIDED,
    Certificate,
)
from lyapunov_policy.plotting.field import field_grid
from lyapunov_policy.plotting.output import check_figure_path, save_figure
from lyapunov_policy.plotting.scene import draw_scene, new_figure
from lyapunov_policy.policy import Policy
from lyapunov_policy.scene.scene import Scene

#: Face colours per leaf status (blocked cells are left blank).
COLORS = {
    CERTIFIED: "#4caf50",
    REFUTED: "#e53935",
    UNDECIDED: "#9e9e9e",
    GOAL: "#1e88e5",
    BOUNDARY: "#fb8c00",
}


def plot_certificate(
    certificate: Certificate,
    scene: Scene,
    policy: Policy | None = None,
    ax: Any = None,
    path: str | None = None,
    resolution: int = 200,
) -> Any:
    """Draw the leaves of ``certificate`` on ``scene`` (2D) and, given ``policy``, the contour
    V = ρ (solid) and V = ρ_sublevel (dashed). Saves to ``path`` (PDF, SVG or PNG by its
    suffix, checked before drawing; atomically) when given; returns the axes."""
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Patch, Rectangle

    if scene.dimension != 2:
        raise ValueError("plot_certificate draws 2D certificates")
    if path is not None:
        check_figure_path(path)
    fig = None
    if ax is None:
        fig, ax = new_figure(scene, size=6.0)
    for code, color in COLORS.items():
        sel = certificate.status == code
        if not sel.any():
            continue
        lo, hi = certificate.lower[sel], certificate.upper[sel]
        rects = [
            Rectangle((float(a[0]), float(a[1])), float(w[0]), float(w[1]))
            for a, w in zip(lo, hi - lo, strict=True)
        ]
        ax.add_collection(
            PatchCollection(rects, facecolor=color, edgecolor="none", alpha=0.55, zorder=1)
        )
    draw_scene(ax, scene)
    if policy is not None:
        gx, gy, pts = field_grid(scene, resolution)
        v = np.asarray(policy.value(pts)).reshape(len(gy), len(gx))
        for level, style in ((certificate.rho, "-"), (certificate.rho_sublevel, "--")):
            if 0 < level < float(v.max()) and np.isfinite(level):
                ax.contour(gx, gy, v, levels=[level], colors="k", linewidths=1.2, linestyles=style)
    if len(certificate.counterexamples):
        ax.plot(*certificate.counterexamples.T, "x", color="#b71c1c", ms=3, zorder=5)
    summary = certificate.summary()
    ax.set_title(
        f"{scene.name}: {100 * summary['certified_fraction']:.2f}% of the free cells certified "
        f"(≥ {100 * summary['certified_fraction_lower']:.2f}% of the free area), "
        f"ρ = {certificate.rho:.3g}",
        fontsize=9,
    )
    ax.legend(
        handles=[
            Patch(color=COLORS[CERTIFIED], label="certified"),
            Patch(color=COLORS[REFUTED], label="refuted"),
            Patch(color=COLORS[UNDECIDED], label="undecided"),
            Patch(color=COLORS[GOAL], label="goal cells"),
            Patch(color=COLORS[BOUNDARY], label="obstacle boundary"),
        ],
        loc="upper right",
        fontsize=7,
        framealpha=0.8,
    )
    if path is not None:
        save_figure(fig if fig is not None else ax.figure, path)
    return ax


__all__ = ["plot_certificate"]
