"""Evaluation figures: the unit-vector MSE box plot (paper Fig. 4) and V along trajectories
normalised by its initial value (paper Fig. 7)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.evaluation.rollout import Rollouts
from lyapunov_policy.policy import Policy

METHOD_COLOURS = {"lyapunov": "tab:purple", "seds": "tab:orange"}


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def mse_boxplot(
    errors: Mapping[str, Mapping[str, NDArray[np.float64]]], title: str | None = None
) -> tuple[Any, Any]:
    """Box plot of per-point unit-vector MSE, one box per (scene, method), log y axis.

    ``errors[scene][method]`` is the (P,) array of per-point errors on validation data.
    """
    plt = _plt()
    fig, ax = plt.subplots(figsize=(1.6 + 1.5 * sum(len(m) for m in errors.values()), 4))
    data, labels, colours = [], [], []
    floor = 1e-8  # log axis: exact matches are drawn at the floor
    for scene, per_method in errors.items():
        for method, err in per_method.items():
            e = np.asarray(err, dtype=np.float64)
            data.append(np.maximum(e[np.isfinite(e)], floor))
            labels.append(f"{scene}\n{method}")
            colours.append(METHOD_COLOURS.get(method, "tab:grey"))
    box = ax.boxplot(data, patch_artist=True, showfliers=True, widths=0.6)
    ax.set_xticks(range(1, len(labels) + 1), labels)
    for patch, c in zip(box["boxes"], colours, strict=True):
        patch.set_facecolor(c)
        patch.set_alpha(0.55)
    ax.set_yscale("log")
    ax.set_ylabel("unit-vector MSE  ‖π/‖π‖ − v/‖v‖‖²")
    ax.grid(True, axis="y", alpha=0.3)
    ax.set_title(title or "Prediction error on validation demonstrations")
    return fig, ax


def value_along_trajectories(
    policies: Mapping[str, Policy],
    demos: Demonstrations,
    rollouts: Mapping[str, Sequence[tuple[str, Rollouts]]],
    title: str | None = None,
) -> tuple[Any, Any]:
    """V(x_t) / V(x_0) along the validation demonstrations (grey) and along policy rollouts from
    the same starts (one colour per variant), over time (each at its own step: the
    demonstrations' dt and the rollouts' dt); one panel per method."""
    plt = _plt()
    n = len(policies)
    fig, axes = plt.subplots(1, n, figsize=(5.2 * n, 3.8), squeeze=False)
    styles = {"no avoidance": ("tab:blue", "-"), "avoidance": ("tab:purple", "--")}
    for ax, (method, policy) in zip(axes[0], policies.items(), strict=True):
        for k, (x, _) in enumerate(demos.trajectories()):
            v = np.asarray(policy.value(x))
            t = np.arange(len(v)) * demos.dt
            ax.plot(
                t,
                v / v[0],
                color="0.55",
                lw=1.0,
                alpha=0.8,
                label="demonstrations" if k == 0 else None,
            )
        for label, ro in rollouts.get(method, ()):
            if ro.values is None:
                continue
            colour, ls = styles.get(label, ("tab:green", ":"))
            for i, vals in enumerate(ro.values):
                stop = ro.reached_step[i] + 1 if ro.reached_step[i] >= 0 else len(vals)
                vv = vals[:stop]
                t = np.arange(len(vv)) * ro.dt
                ax.plot(
                    t,
                    vv / vv[0],
                    color=colour,
                    ls=ls,
                    lw=1.0,
                    alpha=0.7,
                    label=label if i == 0 else None,
                )
        ax.set_ylim(-0.05, 1.6)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("V(x_t) / V(x_0)")
        ax.set_title(f"{method}")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig, axes
