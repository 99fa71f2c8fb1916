"""The vector-field figure (the paper's Figs. 2b-c, 3b-c): V as a colour gradient with contour
lines, streamlines of the (modulated) policy, obstacles and goal, optionally rollouts."""

from __future__ import annotations

from typing import Any

import numpy as np

from lyapunov_policy.avoidance.modulation import ModulatedPolicy
from lyapunov_policy.avoidance.modulation import avoid as _avoid
from lyapunov_policy.evaluation.rollout import Rollouts
from lyapunov_policy.plotting.scene import (
    draw_cspace,
    draw_no_go,
    draw_scene,
    legend_below,
    scene_legend_handles,
)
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
    legend: bool = True,
    time: float | None = None,
    **modulation: Any,
) -> Any:
    """Draw the field of ``policy`` over a 2D ``scene`` on ``ax`` (a new figure when None).

    Background: V(x) on a grid, coloured by rank (quantile levels, so the gradient reads
    everywhere, not only far from the goal) with every other level as a contour line.
    Streamlines (purple) of the policy, modulated around the obstacles when
    ``avoid`` (keyword ``modulation`` settings go to
    :func:`~lyapunov_policy.avoidance.modulation.avoid`) or when the policy
    already is a :class:`ModulatedPolicy`; cells where the robot would overlap an obstacle are
    masked, the boundary of that region (the obstacles grown by the robot's shape) is
    dashed and the band closer than d_safe to it is shaded red. ``rollouts`` with recorded
    positions are drawn on top (reached: black, stuck: orange, collided: red; start dots
    blue). ``legend`` puts a legend of all of these under the axes; the colour bar of V has
    rounded ticks. In a scene with moving obstacles the field is drawn at ``time`` (s,
    default 0): the obstacles at their poses then and the modulation relative to their
    velocities then (a modulated policy is given back its state afterwards). Returns the axes.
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

    t = 0.0 if time is None else float(time)
    shown = scene.at(t)  # the obstacles at their poses at time t (the scene itself if static)
    gx, gy, pts = field_grid(scene, resolution)
    shape = (len(gy), len(gx))
    distance = shown.min_distance(pts).reshape(shape)  # (ny, nx) m, robot to nearest obstacle
    value = np.asarray(policy.value(pts), dtype=np.float64).reshape(shape)
    vel = _velocity_at(policy, pts, t)
    blocked = distance < 0.0  # the robot would overlap an obstacle

    _draw_value(ax, gx, gy, value, blocked, value_levels, colorbar)
    _draw_streamlines(ax, gx, gy, vel, blocked, density)
    draw_no_go(ax, shown, gx, gy, distance, zorder=2)
    _draw_obstacles(ax, shown)
    drawn = rollouts is not None and rollouts.positions is not None
    handles = scene_legend_handles(scene, starts="rollout start" if drawn else None)
    handles.insert(0, _line(STREAM_COLOR, "-", "streamline of the policy"))
    if drawn:
        assert rollouts is not None
        handles += _draw_rollouts(ax, rollouts, max_rollouts)
    if legend:
        legend_below(ax, handles)
    if title is None:
        title = f"{scene.name}: {policy.kind} policy"
        if isinstance(policy, ModulatedPolicy):
            title = f"{scene.name}: {policy.nominal.kind} policy, modulated"
        if scene.moving:
            title += f", t = {t:g} s"
    ax.set_title(title)
    return ax


def _velocity_at(policy: Policy, pts: np.ndarray, t: float) -> np.ndarray:
    """The policy's velocities (N, d) at pts, with a modulated policy's moving obstacles at
    time ``t`` (its state restored afterwards)."""
    if not (isinstance(policy, ModulatedPolicy) and policy.scene.moving):
        return np.asarray(policy(pts), dtype=np.float64)
    saved = policy.obstacle_states
    try:
        policy.set_time(t)
        return np.asarray(policy(pts), dtype=np.float64)
    finally:
        policy.set_states(saved)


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
        ticks = rounded_ticks(levels)
        cb.set_ticks(ticks.tolist())
        cb.set_ticklabels([f"{t:g}" for t in ticks])


def rounded_ticks(levels: np.ndarray, n: int = 6, digits: int = 2) -> np.ndarray:
    """About ``n`` colour-bar ticks spread like the (quantile) ``levels`` (L,) but rounded to
    ``digits`` significant digits (0.00189 → 0.0019, 0.217 → 0.22), inside the levels' range,
    without repeats."""
    lo, hi = float(levels[0]), float(levels[-1])
    picks = levels[:: max(1, len(levels) // n)]
    out: list[float] = []
    for t in picks:
        r = float(f"{t:.{digits}g}") if t != 0 else 0.0
        if lo <= r <= hi and (not out or r > out[-1]):
            out.append(r)
    return np.asarray(out if len(out) >= 2 else [lo, hi])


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
    draw_cspace(ax, scene)
    draw_scene(ax, scene)
    for patch in ax.patches:
        patch.set_zorder(max(patch.get_zorder(), 4))


def rollout_status(rollouts: Rollouts) -> np.ndarray:
    """(B,) status label of each run: "collided", "reached" or "stuck"."""
    collided = rollouts.collided()
    return np.where(collided, "collided", np.where(rollouts.reached, "reached", "stuck"))


#: Rollout colours by status.
ROLLOUT_COLOURS = {"reached": "black", "stuck": "darkorange", "collided": "red"}


def _draw_rollouts(ax: Any, rollouts: Rollouts, max_rollouts: int) -> list[Any]:
    """At most ``max_rollouts`` recorded rollouts, evenly picked (reached: black, stuck:
    orange, collided: red), their starts as blue dots; the legend handles back."""
    from lyapunov_policy.plotting.scene import START_COLOUR

    assert rollouts.positions is not None
    n = min(len(rollouts), max_rollouts)
    idx = np.unique(np.linspace(0, len(rollouts) - 1, n).round().astype(int))
    status = rollout_status(rollouts)
    for i in idx:
        path = rollouts.positions[i]
        ax.plot(
            path[:, 0], path[:, 1], color=ROLLOUT_COLOURS[status[i]], lw=0.7, alpha=0.7, zorder=5
        )
    starts = rollouts.positions[idx, 0]
    ax.plot(starts[:, 0], starts[:, 1], ".", color=START_COLOUR, ms=4, zorder=6)
    shown = sorted(set(status[idx].tolist()), key=list(ROLLOUT_COLOURS).index)
    counts = {k: int(np.sum(status == k)) for k in shown}
    return [_line(ROLLOUT_COLOURS[k], "-", f"rollout, {k} ({counts[k]})") for k in shown]


def _line(colour: str, ls: str, label: str) -> Any:
    from matplotlib.lines import Line2D

    return Line2D([], [], color=colour, ls=ls, label=label)


__all__ = [
    "ROLLOUT_COLOURS",
    "STREAM_COLOR",
    "field_grid",
    "plot_field",
    "rollout_status",
    "rounded_ticks",
]
