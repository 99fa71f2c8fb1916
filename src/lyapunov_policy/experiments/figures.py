"""The figures of :func:`~lyapunov_policy.experiments.reproduce.reproduce` (and the unit-vector
errors kept for box plots across scenes, ``unit_mse.npz``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.errors import LyapunovPolicyError
from lyapunov_policy.evaluation.evaluate import Evaluation
from lyapunov_policy.experiments.stages import ReproduceSettings
from lyapunov_policy.files import atomic_path
from lyapunov_policy.policy import Policy
from lyapunov_policy.scene.scene import Scene


def reproduce_figures(
    scene: Scene,
    demos: Demonstrations,
    val_demos: Demonstrations,
    policies: dict[str, Policy],
    evaluations: dict[str, Evaluation],
    out: Path,
    s: ReproduceSettings,
    modulation: dict[str, Any],
) -> list[Path]:
    """The files of a 2D or 3D :func:`~lyapunov_policy.experiments.reproduce.reproduce` run:
    the demonstrations and models, (2D) ``demos.png`` and a field figure per method with
    avoidance, and :func:`mse_and_value_figures`; returns the files."""
    from lyapunov_policy.plotting.demos import plot_demonstrations
    from lyapunov_policy.plotting.field import plot_field
    from lyapunov_policy.plotting.scene import save_figure

    files = [out / "demos.npz"]
    for method in policies:
        files.append(out / f"{method}.lp")
    if scene.dimension == 2:
        fig, _ = plot_demonstrations(demos, scene, title=f"{scene.name}: demonstrations")
        save_figure(fig, str(out / "demos.png"))
        files.append(out / "demos.png")
        for method, policy in policies.items():
            ev = evaluations[f"{method}+avoid"]
            ax = plot_field(
                policy,
                scene,
                avoid=True,
                rollouts=ev.rollouts["validation"],
                resolution=s.field_resolution,
                title=f"{scene.name}: {method} with obstacle avoidance",
                **modulation,
            )
            save_figure(ax.figure, str(out / f"field_{method}.png"))
            files.append(out / f"field_{method}.png")
    return files + mse_and_value_figures(scene, val_demos, policies, evaluations, out)


def mse_and_value_figures(
    scene: Scene,
    val_demos: Demonstrations,
    policies: dict[str, Policy],
    evaluations: dict[str, Evaluation],
    out: Path,
    mse_from: tuple[str, ...] = (),
) -> list[Path]:
    """``unit_mse.npz``, the unit-vector MSE box plot (this scene after the ``mse_from``
    scenes: other output directories or unit_mse.npz files) and V/V₀ along demonstrations and
    rollouts; returns the files written."""
    from lyapunov_policy.plotting.evaluation import mse_boxplot, value_along_trajectories
    from lyapunov_policy.plotting.scene import save_figure

    errors: dict[str, dict[str, Any]] = dict(load_unit_mse(src) for src in mse_from)
    errors[scene.name] = {m: evaluations[m].unit_mse for m in policies}
    save_unit_mse(out / "unit_mse.npz", scene.name, errors[scene.name])
    title = "unit-vector MSE on validation data"
    fig, _ = mse_boxplot(errors, title=title if mse_from else f"{scene.name}: {title}")
    save_figure(fig, str(out / "mse_boxplot.png"))
    rollouts = {
        m: [
            ("no avoidance", evaluations[m].rollouts["validation"]),
            ("avoidance", evaluations[f"{m}+avoid"].rollouts["validation"]),
        ]
        for m in policies
    }
    fig, _ = value_along_trajectories(
        policies, val_demos, rollouts, title=f"{scene.name}: V normalised by its initial value"
    )
    save_figure(fig, str(out / "lyapunov_values.png"))
    return [out / "unit_mse.npz", out / "mse_boxplot.png", out / "lyapunov_values.png"]


def save_unit_mse(path: Path, scene: str, errors: dict[str, Any]) -> None:
    """Per-point unit-vector errors of each method (for box plots across scenes)."""
    with atomic_path(path, suffix=".npz") as tmp:
        arrays: dict[str, Any] = {m: np.asarray(e) for m, e in errors.items()}
        arrays["scene"] = np.str_(scene)
        np.savez_compressed(tmp, **arrays)


def load_unit_mse(path: str | Path) -> tuple[str, dict[str, Any]]:
    """(scene name, {method: per-point errors}) written by :func:`save_unit_mse`."""
    p = Path(path)
    if p.is_dir():
        p = p / "unit_mse.npz"
    try:
        with np.load(p, allow_pickle=False) as f:
            return str(f["scene"]), {k: f[k] for k in f.files if k != "scene"}
    except (OSError, KeyError, ValueError) as exc:
        raise LyapunovPolicyError(f"{p}: not a unit_mse.npz written by reproduce ({exc})") from None


__all__ = ["load_unit_mse", "mse_and_value_figures", "reproduce_figures", "save_unit_mse"]
