"""``report.md`` of :func:`~lyapunov_policy.experiments.reproduce_arm.reproduce_arm`: data +
template.

:func:`arm_report_data` gathers the numbers of ``metrics.json`` into a dict of formatted strings
(a table or a list is one entry of whole lines, each ending in a newline) and
:data:`ARM_REPORT` renders them; :func:`render_arm_report` does both.
"""

from __future__ import annotations

from string import Template
from typing import Any

from lyapunov_policy.experiments.report import GUARANTEES, guarantees_data
from lyapunov_policy.scene.scene import Scene

ARM_REPORT = Template(
    "# $name: arm experiment ($robot, $joints joints)\n"
    "\n"
    "$date · lyapunov-policy $version · $machine · total $total_min min\n"
    "\n"
    "## Demonstrations\n"
    "\n"
    "$succeeded/$starts joint-space trajectory optimizations verified (grid of $grid_starts "
    "reachable starts), collected in $collect_time s on $workers workers$reused; $training for "
    "training, $validation for validation. Smallest verified clearance of any link or the "
    "payload: $clearance_mm mm.\n"
    "\n"
    "## Models\n"
    "\n"
    "| method | status | training time |\n"
    "|---|---|---|\n"
    "$model_rows"
    "\n"
    "## Task space (payload only, library signed distances)\n"
    "\n"
    "| variant | validation reached | grid reached | grid collided (sd < 0) | "
    "Lyapunov conditions (val. pairs) | median unit MSE |\n"
    "|---|---|---|---|---|---|\n"
    "$task_rows"
    "$guarantees"
    "\n"
    "## Simulation ($backend, contacts of the payload and every link)\n"
    "\n"
    "| method | starts | runs | reached | runs with contacts | contacts by part | "
    "runs the link guard acted in | max yaw (°) | max tracking error (mm) |\n"
    "|---|---|---|---|---|---|---|---|---|\n"
    "$sim_rows"
    "\n"
    "Pushes: $push_cm cm, horizontal, random direction (turned in 45° steps where it would "
    "shove the payload into an obstacle or out of the limits), at step $push_step "
    "($push_runs runs; pushed: $pushed; a run that ended before that step or had no free "
    "direction is not pushed). Rendering: $rendering.\n"
    "\n"
    "## Wall times\n"
    "\n"
    "| stage | s |\n"
    "|---|---|\n"
    "$wall_rows"
    "\n"
    "## Files\n"
    "\n"
    "$files"
)
TASK_ROW = Template(
    "| $label | $val of $val_runs | $grid of $grid_runs | $collided | $lyapunov | $mse |\n"
)
SIM_ROW = Template(
    "| $method | $name | $runs | $reached ($reached_pct) | $collided | $parts | $guarded | "
    "$max_yaw | $tracking_mm |\n"
)
#: The simulated run sets of a method, in report order: (key in metrics, name in the report).
SIM_SETS = (
    ("avoid_grid", "grid, avoidance"),
    ("avoid_random", "random, avoidance"),
    ("no_avoid_random", "random, no avoidance"),
    ("perturbed", "random, avoidance, pushed"),
)


def render_arm_report(scene: Scene, metrics: dict[str, Any], files: list[str]) -> str:
    """``report.md`` of :func:`~lyapunov_policy.experiments.reproduce_arm.reproduce_arm` from
    its ``metrics`` (``files``: names in the outdir)."""
    return ARM_REPORT.substitute(arm_report_data(scene, metrics, files))


def arm_report_data(scene: Scene, metrics: dict[str, Any], files: list[str]) -> dict[str, Any]:
    """The placeholders of :data:`ARM_REPORT` from ``metrics``."""
    d = metrics["demonstrations"]
    col = d["collection"]
    sim = metrics["simulation"]
    times = metrics["wall_times_s"]
    s = metrics["settings"]
    return {
        "name": scene.name,
        "robot": metrics["robot"],
        "joints": metrics.get("joints", "?"),  # (metrics written before it was recorded)
        "date": metrics["date"],
        "version": metrics["library_version"],
        "machine": metrics["machine"],
        "total_min": f"{times['total_s'] / 60:.1f}",
        "succeeded": col["succeeded"],
        "starts": col["starts"],
        "grid_starts": d["grid_starts"],
        "collect_time": f"{col['wall_time_s']:.0f}",
        "workers": col["workers"],
        "reused": " (reused)" if col.get("reused") else "",
        "training": d["training"],
        "validation": d["validation"],
        "clearance_mm": f"{1000 * col['min_clearance_m']:.1f}",
        "model_rows": _lines(
            f"| {m} | {rec['status']} | {rec['wall_time_s']:.1f} s"
            + (" (reused)" if rec.get("reused") else "")
            + " |"
            for m, rec in metrics["models"].items()
        ),
        "task_rows": "".join(
            TASK_ROW.substitute(_task_row(label, r)) for label, r in metrics["results"].items()
        ),
        "backend": sim["backend"],
        "sim_rows": "".join(
            SIM_ROW.substitute(_sim_row(m, name, sim[m][key]))
            for m in metrics["models"]
            for key, name in SIM_SETS
            if sim[m].get(key) is not None
        ),
        "push_cm": f"{100 * s['perturbation_m']:.0f}",
        "push_step": s["perturb_step"],
        "push_runs": len(sim.get("perturbed_starts", [])),  # ran: at most the random starts
        "pushed": ", ".join(
            f"{m} {sim[m]['perturbed'].get('pushed_runs', 0)}"
            for m in metrics["models"]
            if sim.get(m, {}).get("perturbed") is not None
        )
        or "–",
        "rendering": metrics["rendering"],
        "guarantees": _guarantees(metrics.get("guarantees")),
        "wall_rows": _lines(f"| {k.removesuffix('_s')} | {v:.1f} |" for k, v in times.items()),
        "files": _lines(f"- `{f}`" for f in files),
    }


def _guarantees(g: dict[str, Any] | None) -> str:
    """The guarantees section (refinement and certificate in task space, as in 2D) and where
    the training starts lie, or "" without ``--guarantees``."""
    if g is None:
        return ""
    data = guarantees_data(g)
    roa = g["certificate"]["region_of_attraction_fraction"]
    if roa is not None and 0 <= roa < 5e-5:  # "0.00%" would read as "none at all"
        data["roa"] = f"{100 * roa:.2g}% (ρ is small: a tiny sublevel set)"
    text = GUARANTEES.substitute(data)
    if not g["refinement"]["rounds"]:
        text = text.replace(
            _ROUND_HEADER,
            "No refinement round ran: the falsifier found no counterexample of the searched "
            "kinds in the trained policy.\n",
        )
    cert = g["certificate"]
    if "invariant_fraction" in cert:
        text += (
            f"\nCertified invariant set S (certified cells whose one-step reach boxes stay "
            f"in S or goal cells; every nominal rollout from S reaches the goal cells): "
            f"{_pct(cert['invariant_fraction'])} of the free area.\n"
        )
    region = cert.get("start_region")
    if region:
        text += (
            f"\nTraining starts in the certified region {{V < ρ}}: {region['in_region']} of "
            f"{region['starts']}; in {{V < ρ_free}} (every free cell below it certified): "
            f"{region['in_free_sublevel']} of {region['starts']} (largest V at a start "
            f"{region['max_value']:.4g}; ρ {region['rho']}, ρ_free {region['rho_free']})"
        )
        if "in_invariant" in region:
            text += f"; in S ∪ {{V < ρ}}: {region['in_invariant']} of {region['starts']}"
        text += ".\n"
    return text


#: The header of the refinement rounds' table of :data:`GUARANTEES` (left out without rounds).
_ROUND_HEADER = (
    "| round | counterexamples found | starts tried | demonstrations added "
    "| training | counterexamples after |\n"
    "|---|---|---|---|---|---|\n"
)


def _lines(lines: Any) -> str:
    """Each of ``lines`` followed by a newline (a block of :data:`ARM_REPORT`)."""
    return "".join(f"{line}\n" for line in lines)


def _pct(x: float) -> str:
    return f"{100 * x:.1f}%"


def _task_row(label: str, r: dict[str, Any]) -> dict[str, Any]:
    cg, cv = r["convergence"]["grid"], r["convergence"]["validation_starts"]
    return {
        "label": label,
        "val": _pct(cv["fraction"]),
        "val_runs": cv["runs"],
        "grid": _pct(cg["fraction"]),
        "grid_runs": cg["runs"],
        "collided": _pct(r["collisions"]["grid"]["fraction_below_0"]),
        "lyapunov": _pct(r["lyapunov"]["validation_pairs"]["both_fraction"]),
        "mse": f"{r['prediction']['median']:.3g}",
    }


def _sim_row(method: str, name: str, r: dict[str, Any]) -> dict[str, Any]:
    parts = ", ".join(f"{k}: {v}" for k, v in sorted(r["contacts_by_part"].items()))
    return {
        "method": method,
        "name": name,
        "runs": r["runs"],
        "reached": r["reached"],
        "reached_pct": _pct(r["reached_fraction"]),
        "collided": r["collided"],
        "parts": parts or "–",
        "guarded": r.get("runs_guarded", "–"),
        "max_yaw": f"{r.get('max_yaw_deg', 0.0):.1f}",
        "tracking_mm": f"{1e3 * r['max_tracking_error_m']:.2f}",
    }


__all__ = ["ARM_REPORT", "SIM_SETS", "arm_report_data", "render_arm_report"]
