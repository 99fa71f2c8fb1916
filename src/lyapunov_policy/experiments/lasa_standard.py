"""The LASA protocol and metric definitions of the learned-dynamical-system literature
(:func:`evaluate_lasa_standard`), measured beside the library's own
(:func:`~lyapunov_policy.experiments.lasa_evaluate.evaluate_lasa_policy`).

Protocol (``docs/metrics.md#standard-lasa-definitions``): for each evaluated demonstration,
the explicit-Euler rollout of the policy (its own speed, as saved) from the demonstration's
first recorded point at the demonstration's own dt for exactly its N samples
(:func:`~lyapunov_policy.evaluation.standard.euler_rollouts`), compared with the recording:
DTW/N, CLF-DM's swept error area, discrete Fréchet; velocity RMSE and unit-vector MSE of the
policy at every recorded point; spurious attractors: rollouts from the 16 × 16 grid over all
seven demonstrations' box grown by 10% that end farther than 0.5 mm from the target.
The two protocols are the demonstration numbers: "all 7 demos" (train and evaluate on 1–7, as
SDS-EF and CONDOR report) and "held out" (train on 1–4, evaluate on 5–7).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from lyapunov_policy.demos.lasa import _demo_numbers, load_lasa, shape_name
from lyapunov_policy.errors import DatasetError
from lyapunov_policy.experiments.lasa_evaluate import (
    LasaSettings,
    _free_scene,
    _grid_rollouts,
    _mean,
    lasa_settings,
)
from lyapunov_policy.policy import Policy

#: The demonstration numbers (train, evaluate) of the two standard protocols.
PROTOCOLS: dict[str, tuple[tuple[int, ...], tuple[int, ...]]] = {
    "all-demos": ((1, 2, 3, 4, 5, 6, 7), (1, 2, 3, 4, 5, 6, 7)),
    "held-out": ((1, 2, 3, 4), (5, 6, 7)),
}
#: The keys of a standard row that are means over shapes in a summary.
STANDARD_KEYS = ("dtw_n", "swept_area", "frechet", "velocity_rmse", "unit_vector_mse")


def evaluate_lasa_standard(
    policy: Policy,
    shape: str,
    eval_demos: Sequence[int] = (1, 2, 3, 4, 5, 6, 7),
    settings: LasaSettings | None = None,
    **overrides: Any,
) -> dict[str, Any]:
    """The standard-definition metrics of ``policy`` (2D, goal at the origin, mm, rolled out
    with its own speed) on the recorded demonstrations ``eval_demos`` (1-based) of ``shape``.

    Returns ``dtw_n`` (mm), ``swept_area`` (mm²), ``frechet`` (mm): means over the evaluated
    demonstrations, each in ``per_demo`` too; ``velocity_rmse`` (mm/s) and
    ``unit_vector_mse`` over all their samples; ``spurious`` (of ``grid_size``² grid starts,
    ending farther than ``standard_tolerance`` mm from the origin) with ``spurious_stalled``;
    ``final_distance_max`` (mm), the largest distance of a reproduction's last point from the
    origin. A policy that is not 2D with its goal at the origin raises
    :class:`~lyapunov_policy.errors.DatasetError`.
    """
    from lyapunov_policy.evaluation.metrics import padded_box, unit_vector_mse, velocity_rmse
    from lyapunov_policy.evaluation.standard import euler_rollouts, standard_errors

    cfg = lasa_settings(settings, **overrides)
    name = shape_name(shape)
    numbers = _demo_numbers(eval_demos)
    if policy.dimension != 2 or not np.allclose(policy.goal, 0.0):
        raise DatasetError(
            f"LASA needs a 2D policy with its goal at the origin, got goal {policy.goal.tolist()}"
        )
    recorded = load_lasa(name, numbers)
    curves = [p for p, _ in recorded.trajectories()]
    starts = np.stack([c[0] for c in curves])
    runs = euler_rollouts(
        policy.batch_velocity, starts, recorded.metadata["dt_per_demo"], [len(c) for c in curves]
    )
    per_demo = []
    for k, (run, demo) in enumerate(zip(runs, curves, strict=True)):
        row = {"demo": numbers[k], **standard_errors(run, demo)}
        row["final_distance"] = float(np.linalg.norm(run[-1]))
        per_demo.append(row)
    predicted = policy(recorded.positions)  # (M, 2) mm/s
    everything = load_lasa(name)
    lower, upper = padded_box(everything.positions, cfg.box_pad)
    strict = lasa_settings(cfg, tolerance=cfg.standard_tolerance)
    scene = _free_scene(lower, upper, strict, name)
    grid, _, _ = _grid_rollouts(policy, scene, everything, strict)
    return {
        "dtw_n": _mean(d["dtw_n"] for d in per_demo),
        "swept_area": _mean(d["swept_area"] for d in per_demo),
        "frechet": _mean(d["frechet"] for d in per_demo),
        "velocity_rmse": velocity_rmse(predicted, recorded.velocities),
        "unit_vector_mse": unit_vector_mse(predicted, recorded.velocities),
        "spurious": grid["spurious"],
        "spurious_stalled": grid["spurious_stalled"],
        "grid_starts": grid["grid_starts"],
        "tolerance": cfg.standard_tolerance,
        "final_distance_max": max(d["final_distance"] for d in per_demo),
        "eval_demos": list(numbers),
        "per_demo": per_demo,
    }


def standard_summary(rows: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Means over shapes of the standard rows (``row["standard"]`` of each shape), the total
    spurious count and the shapes that have any."""
    std = {s: r["standard"] for s, r in rows.items() if "standard" in r}
    out: dict[str, Any] = {k: _mean(r[k] for r in std.values()) for k in STANDARD_KEYS}
    out["spurious_total"] = int(sum(r["spurious"] for r in std.values()))
    out["shapes_with_spurious"] = [s for s, r in std.items() if r["spurious"] > 0]
    return out


__all__ = ["PROTOCOLS", "STANDARD_KEYS", "evaluate_lasa_standard", "standard_summary"]
