"""The vector-field figure (the paper's Figs. 2b-c, 3b-c): V as a colour gradient with contour
lines, streamlines of the (modulated) policy, obstacles and goal, optionally rollouts."""

from __future__ import annotations

from typing import Any

import numpy as np

from lyapunov_policy.avoidance.modulation import ModulatedPolicy
from lyapunov_policy.avoidance.modulation import avoid as _avoid
from lyapunov_policy.evaluation.rollout import Rollouts
from lyapunov_policy.plotting.scene import draw_scene
from lyapunov_policy.policy import Policy
from lyapunov_policy.scene.scene import Scene

#: Streamline colour (the paper draws them purple).
STREAM_COLOR = "#6a1b9a"


def field_grid(scene: Scene, resolution: int = 150) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A uniform grid over the scene's limits: x (nx,), y (ny,) and the points (ny·nx, 2)."""
    if resolution < 8:
        raise ValueError(f"plot resolution must be >= 8 cells per axis, got {resolution}")
    ext = scene.upper - scene.lower
    nx = int(resolution)
    ny = max(8, round(resolution * float(ext[1] / ext[0])))
    gx = np.linspace(scene.lower[0], scene.upper[0], nx)
    gy = np.linspace(scene.lower[1], scene.upper[1], ny)
    xx, yy = np.meshgrid(gx, gy)  # (ny, nx)
    return gx, gy, np.column_stack([xx.ravel(), yy.ravel()])


def plot_field(
    policy: Policy,
    scene: Scene,
    ax: Any = None,
    avoid: bool = False,
    rollouts: Rollouts | None = None,
    resolution: int = 150,
    density: float = 1.3,
    value_levels: int = 24,
    max_rollouts: int = 120,
    colorbar: bool = True,
    title: str | None = None,
    **modulation: Any,
) -> Any:
    """Draw the field of ``policy`` over a 2D ``scene`` on ``ax`` (a new figure when None).

    Background: V(x) on a grid, coloured by rank (quantile levels, so the gradient reads
    everywhere, not only far from the goal) with every other level as a contour line.
    Streamlines (purple) of the policy, modulated around the obstacles when
    ``avoid`` (keyword ``modulation`` settings go to
    :func:`~lyapunov_policy.avoidance.modulation.avoid`) or when the policy
    already is a :class:`ModulatedPolicy`; cells where the robot would overlap an obstacle are
    masked, and the boundary of that region (the obstacles grown by the robot's shape) is
    dashed. ``rollouts`` with recorded positions are drawn on top (reached: black, stuck:
    orange, collided: red). Returns the axes.
    """
    if scene.dimension != 2:
        raise ValueError("plot_field draws 2D scenes only")
    if ax is None:
        from lyapunov_policy.plotting.scene import new_figure

        _, ax = new_figure(scene, size=6.0)
    if modulation and (not avoid or isinstance(policy, ModulatedPolicy)):
        raise ValueError("modulation settings need avoid=True and an unmodulated policy")
    if avoid and not isinstance(policy, ModulatedPolicy) and scene.obstacles:
        policy = _avoid(policy, scene, **modulation)

    gx, gy, pts = field_grid(scene, resolution)
    shape = (len(gy), len(gx))
    free = scene.min_distance(pts) >= 0.0  # (N,) robot does not overlap any obstacle
    value = np.asarray(policy.value(pts), dtype=np.float64).reshape(shape)
    vel = np.asarray(policy(pts), dtype=np.float64)
    blocked = ~free.reshape(shape)

    _draw_value(ax, gx, gy, value, blocked, value_levels, colorbar)
    _draw_streamlines(ax, gx, gy, vel, blocked, density)
    _draw_obstacles(ax, scene)
    if rollouts is not None and rollouts.positions is not None:
        _draw_rollouts(ax, rollouts, max_rollouts)
    if title is None:
        title = f"{scene.name}: {policy.kind} policy"
        if isinstance(policy, ModulatedPolicy):
            title = f"{scene.name}: {policy.nominal.kind} policy, modulated"
    ax.set_title(title)
    return ax


def _draw_value(
    ax: Any,
    gx: np.ndarray,
    gy: np.ndarray,
    value: np.ndarray,
    blocked: np.ndarray,
    value_levels: int,
    colorbar: bool,
) -> None:
    """V (ny, nx) outside the ``blocked`` cells, coloured by quantile levels, every other level
    as a contour line."""
    import matplotlib.pyplot as plt

    v_free = value[~blocked & np.isfinite(value)]
    if not v_free.size:
        return
    levels = np.unique(np.quantile(v_free, np.linspace(0.0, 1.0, value_levels + 1)))
    vm = np.ma.masked_array(value, mask=blocked)
    if levels.size < 2:
        return
    cs = ax.contourf(gx, gy, vm, levels=levels, cmap="YlGnBu", alpha=0.75, zorder=0)
    ax.contour(gx, gy, vm, levels=levels[1:-1:2], colors="k", linewidths=0.4, alpha=0.5)
    if colorbar:
        cb = plt.colorbar(cs, ax=ax, fraction=0.046, pad=0.04)
        cb.set_label("V(x)")
        ticks = levels[:: max(1, len(levels) // 6)]
        cb.set_ticks(ticks.tolist())
        cb.set_ticklabels([f"{t:.3g}" for t in ticks])


def _draw_streamlines(
    ax: Any, gx: np.ndarray, gy: np.ndarray, vel: np.ndarray, blocked: np.ndarray, density: float
) -> None:
    """Streamlines of the velocities ``vel`` (ny·nx, 2), thicker where faster, none in the
    ``blocked`` (ny, nx) cells."""
    shape = blocked.shape
    u = np.ma.masked_array(vel[:, 0].reshape(shape), mask=blocked)
    w = np.ma.masked_array(vel[:, 1].reshape(shape), mask=blocked)
    speed = np.hypot(vel[:, 0], vel[:, 1]).reshape(shape)
    top = float(speed[~blocked].max()) if (~blocked).any() else 1.0
    lw = 0.6 + 1.2 * np.where(blocked, 0.0, speed) / max(top, 1e-12)  # thicker where faster
    ax.streamplot(
        gx, gy, u, w, density=density, color=STREAM_COLOR, linewidth=lw, arrowsize=0.9, zorder=3
    )


def _draw_obstacles(ax: Any, scene: Scene) -> None:
    """The obstacles grown by the robot's shape (dashed), then the scene, above the field."""
    from matplotlib.patches import Polygon

    clearance = scene.clearance
    if clearance is not None:
        for c in clearance.minkowski:
            ax.add_patch(
                Polygon(c.vertices, closed=True, fill=False, ls="--", lw=0.8, ec="0.3", zorder=4)
            )
    draw_scene(ax, scene)
    for patch in ax.patches:
        patch.set_zorder(max(patch.get_zorder(), 4))


def _draw_rollouts(ax: Any, rollouts: Rollouts, max_rollouts: int) -> None:
    """At most ``max_rollouts`` recorded rollouts, evenly picked (reached: black, stuck:
    orange, collided: red)."""
    assert rollouts.positions is not None
    n = min(len(rollouts), max_rollouts)
    idx = np.linspace(0, len(rollouts) - 1, n).round().astype(int)
    collided = rollouts.collided()
    for i in idx:
        color = "red" if collided[i] else ("black" if rollouts.reached[i] else "darkorange")
        path = rollouts.positions[i]
        ax.plot(path[:, 0], path[:, 1], color=color, lw=0.6, alpha=0.6, zorder=5)
        ax.plot(*path[0], ".", color=color, ms=3, zorder=5)


__all__ = ["STREAM_COLOR", "field_grid", "plot_field"]
