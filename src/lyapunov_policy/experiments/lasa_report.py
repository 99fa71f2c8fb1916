"""``lasa.md`` of :func:`~lyapunov_policy.experiments.lasa.run_lasa`: data + template.

:func:`lasa_report_data` gathers the numbers of ``lasa.json`` into a dict of formatted strings
(a table is one entry of whole lines, each ending in a newline) and :data:`LASA_REPORT` (with
:data:`METHOD_SECTION` per method) renders them; :func:`render_lasa_report` does both.
"""

from __future__ import annotations

import json
import math
from string import Template
from typing import Any

LASA_REPORT = Template(
    "# LASA handwriting benchmark\n"
    "\n"
    "$shapes shape(s); trained on demonstrations $train_demos (every ${subsample}th sample), "
    "tested on $test_demos (all samples); seed $seed$quick.\n"
    "\n"
    "Machine: $platform, $cpus CPU(s), torch threads $torch_threads; $date.\n"
    "\n"
    "Speed for the rollouts: $speed.\n"
    "\n"
    "Metrics (exact definitions in docs/metrics.md): DTW (mm, mean distance along the "
    "optimal alignment), SEA (mm², swept error area), Fréchet (mm) between the rollout from "
    "each test demonstration's first point (at its own dt) and that demonstration, averaged "
    "over the test demonstrations; velocity RMSE (mm/s) and unit-vector MSE at every test "
    "demonstration point; spurious = grid rollouts ending farther than $tolerance mm from the "
    "target, out of $grid_size² starts (the headline count), split into stalled = those whose "
    "final speed (net displacement over the last $stall_window of the steps divided by its "
    "duration) is at most $stall_speed × the shape's mean demonstrated speed (they sit at a "
    "spurious equilibrium) and slow = the rest (still moving when the time ran out); training "
    "time (s) per shape.\n"
    "\n"
    "## Means over shapes\n"
    "\n"
    "| method | DTW | SEA | Fréchet | v RMSE | unit MSE | spurious (total) | stalled / "
    "slow | shapes with spurious | train time mean / max (s) | wall time (s) |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|\n"
    "$summary_rows"
    "\n"
    "## Standard definitions (means over shapes)\n"
    "\n"
    'As the learned-DS literature prints them (docs/metrics.md, "Standard LASA '
    "definitions\"): each evaluated demonstration's Euler rollout from its first point at its "
    "own dt for exactly its N samples, with the model's own (saved) speed; DTW/N (mm, the "
    "optimal alignment's summed cost / N), CLF-DM swept area (mm²), Fréchet (mm), velocity "
    "RMSE (mm/s), unit-vector MSE, spurious = grid rollouts ending farther than "
    "$standard_tolerance mm from the target; training CPU time (s, process time) per shape.\n"
    "\n"
    "| method | DTW/N | SEA | Fréchet | v RMSE | unit MSE | spurious (total) | "
    "train CPU mean / max (s) |\n"
    "|---|---|---|---|---|---|---|---|\n"
    "$standard_rows"
    "$methods"
)
STANDARD_ROW = Template(
    "| $method | $dtw | $sea | $frechet | $rmse | $mse | $spurious | $cpu_mean / $cpu_max |\n"
)
SUMMARY_ROW = Template(
    "| $method | $dtw | $sea | $frechet | $rmse | $mse | $spurious | $stalled / $slow | "
    "$shapes_with_spurious | $train_mean / $train_max | $wall_time |\n"
)
METHOD_SECTION = Template(
    "\n"
    "## $method\n"
    "\n"
    "Settings: `$settings`.\n"
    "\n"
    "| shape | DTW | SEA | Fréchet | v RMSE | unit MSE | spurious | stalled / slow | "
    "train (s) | status | v0 (mm/s) | R (mm) |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    "$shape_rows"
    "| **mean** | $dtw | $sea | $frechet | $rmse | $mse | $spurious (total) | "
    "$stalled / $slow | $train_mean | | | |\n"
)
SHAPE_ROW = Template(
    "| $shape | $dtw | $sea | $frechet | $rmse | $mse | $spurious/$grid_starts | "
    "$stalled / $slow | $train | $status | $v0 | $radius |\n"
)


def render_lasa_report(results: dict[str, Any]) -> str:
    """``lasa.md`` from the content of ``lasa.json`` (``results``)."""
    return LASA_REPORT.substitute(lasa_report_data(results))


def lasa_report_data(results: dict[str, Any]) -> dict[str, Any]:
    """The placeholders of :data:`LASA_REPORT` from ``results``."""
    cfg = results["config"]
    s = cfg["settings"]
    machine = results["machine"]
    summary = results["summary"]
    return {
        "shapes": len(cfg["shapes"]),
        "train_demos": cfg["train_demos"],
        "subsample": s["train_subsample"],
        "test_demos": cfg["test_demos"],
        "seed": cfg["seed"],
        "quick": ", **quick mode** (tiny budgets: not a benchmark)" if cfg["quick"] else "",
        "platform": machine["platform"],
        "cpus": machine["cpu_count"],
        "torch_threads": machine["torch_threads"],
        "date": machine["date"],
        "speed": cfg["speed"],
        "tolerance": s["tolerance"],
        "grid_size": s["grid_size"],
        "stall_window": f"{s['stall_window']:g}",
        "stall_speed": f"{s['stall_speed']:g}",
        "summary_rows": "".join(
            SUMMARY_ROW.substitute(_summary_row(m, summ)) for m, summ in summary.items()
        ),
        "standard_tolerance": f"{s.get('standard_tolerance', 0.5):g}",
        "standard_rows": "".join(
            STANDARD_ROW.substitute(_standard_row(m, summ))
            for m, summ in summary.items()
            if "standard" in summ
        ),
        "methods": "".join(
            METHOD_SECTION.substitute(_method_section(m, rows, cfg, summary[m]))
            for m, rows in results["results"].items()
        ),
    }


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, float):
        return f"{v:.{digits}g}" if abs(v) < 1e4 else f"{v:.0f}"
    return str(v)


def _errors(r: dict[str, Any]) -> dict[str, str]:
    """The five error columns of a shape row or a summary."""
    return {
        "dtw": _fmt(r["dtw"]),
        "sea": _fmt(r["swept_area"]),
        "frechet": _fmt(r["frechet"]),
        "rmse": _fmt(r["velocity_rmse"]),
        "mse": _fmt(r["unit_vector_mse"]),
    }


def _summary_row(method: str, summ: dict[str, Any]) -> dict[str, Any]:
    return {
        "method": method,
        **_errors(summ),
        "spurious": summ["spurious_total"],
        "stalled": summ["spurious_stalled_total"],
        "slow": summ["spurious_slow_total"],
        "shapes_with_spurious": len(summ["shapes_with_spurious"]),
        "train_mean": _fmt(summ["train_time_mean"]),
        "train_max": _fmt(summ["train_time_max"]),
        "wall_time": _fmt(summ["wall_time"]),
    }


def _standard_row(method: str, summ: dict[str, Any]) -> dict[str, Any]:
    st = summ["standard"]
    return {
        "method": method,
        "dtw": _fmt(st["dtw_n"]),
        "sea": _fmt(st["swept_area"]),
        "frechet": _fmt(st["frechet"]),
        "rmse": _fmt(st["velocity_rmse"]),
        "mse": _fmt(st["unit_vector_mse"]),
        "spurious": st["spurious_total"],
        "cpu_mean": _fmt(summ.get("train_cpu_time_mean")),
        "cpu_max": _fmt(summ.get("train_cpu_time_max")),
    }


def _method_section(
    method: str, rows: dict[str, Any], cfg: dict[str, Any], summ: dict[str, Any]
) -> dict[str, Any]:
    return {
        "method": method,
        "settings": json.dumps(cfg["method_settings"][method]),
        "shape_rows": "".join(SHAPE_ROW.substitute(_shape_row(k, r)) for k, r in rows.items()),
        **_errors(summ),
        "spurious": summ["spurious_total"],
        "stalled": summ["spurious_stalled_total"],
        "slow": summ["spurious_slow_total"],
        "train_mean": _fmt(summ["train_time_mean"]),
    }


def _shape_row(shape: str, r: dict[str, Any]) -> dict[str, Any]:
    return {
        "shape": shape,
        **_errors(r),
        "spurious": r["spurious"],
        "grid_starts": r["grid_starts"],
        "stalled": r.get("spurious_stalled"),
        "slow": r.get("spurious_slow"),
        "train": _fmt(r["train_time"]),
        "status": r["status"],
        "v0": _fmt(r["speed"]["max_speed"]),
        "radius": _fmt(r["speed"]["taper_radius"]),
    }


__all__ = [
    "LASA_REPORT",
    "METHOD_SECTION",
    "STANDARD_ROW",
    "lasa_report_data",
    "render_lasa_report",
]
