"""``report.md`` of :func:`~lyapunov_policy.experiments.reproduce.reproduce`: data + template.

:func:`report_data` gathers the numbers of ``metrics.json`` into a dict of formatted strings
(one entry per placeholder; a table or a list is one entry of whole lines, each ending in a
newline) and :data:`REPORT` (with :data:`REPAIR` for the repair stage, :data:`GUARANTEES` and
:data:`DENSE` for the guarantees stage) renders them; :func:`render_report` does both.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from string import Template
from typing import Any

import numpy as np

from lyapunov_policy.experiments.stages import METHODS
from lyapunov_policy.files import jsonable
from lyapunov_policy.scene.scene import Scene

REPORT = Template(
    "# Experiment report: $name\n"
    "\n"
    "lyapunov-policy $version, $date, $machine.\n"
    "\n"
    "Scene: $description ($path); $trajectories demonstrations ($training training, "
    "$validation validation; $failed_starts starts failed in trajectory optimization).\n"
    "\n"
    "## Verdict\n"
    "\n"
    "$verdicts"
    "\n"
    "## Metrics\n"
    "\n"
    "Convergence: share of rollouts that end within the goal tolerance "
    "(validation-demonstration starts / dense grid of valid starts). "
    "Collisions: share of rollouts whose minimum signed distance to an obstacle went "
    "below 0 (and below d_safe), worst value. Lyapunov: share of "
    "validation pairs / dense-grid points (one rollout step each) where V > 0 and "
    "V(x') ≤ (1 − ε)V(x). MSE: unit-vector MSE on validation demonstrations.\n"
    "\n"
    "| method | avoidance | converged (val) | converged (grid) | stuck (grid) "
    "| collided < 0 (grid) | below d_safe (grid) | worst sd [m] "
    "| Lyapunov ok (val pairs) | Lyapunov ok (grid) "
    "| MSE median | MSE mean |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    "$metric_rows"
    "\n"
    "## Training\n"
    "\n"
    "| method | status | violations | wall time [s] | reused |\n"
    "|---|---|---|---|---|\n"
    "$training_rows"
    "$repair"
    "$guarantees"
    "\n"
    "## Wall times\n"
    "\n"
    "| stage | seconds |\n"
    "|---|---|\n"
    "$wall_rows"
    "\n"
    "## Figures\n"
    "\n"
    "$figures"
    "## Where it fails\n"
    "\n"
    "$failures"
    "\n"
    "## Settings\n"
    "\n"
    "```json\n"
    "$settings\n"
    "```\n"
    "\n"
    "Files: $files.\n"
)
METRIC_ROW = Template(
    "| $method | $avoid | $val | $grid ($reached/$runs) | $stuck | $below0 | $below_safe "
    "| $worst | $lyap_val | $lyap_grid | $mse_median | $mse_mean |\n"
)
TRAINING_ROW = Template("| $method | $status | $violations | $wall_time | $reused |\n")
FIGURE = Template("![$file]($file)\n\n$caption\n\n")
GUARANTEES = Template(
    "\n"
    "## Guarantees\n"
    "\n"
    "The Lyapunov policy evaluated above is the *refined* one (`lyapunov_refined.lp`; "
    "`lyapunov.lp` is the policy as trained). Refinement: the falsifier searched the free "
    "workspace (dense grid, gradient-based adversarial search on V, and rollouts with the "
    "falsifier's default obstacle modulation) for counterexamples; trajectory optimization "
    "planned new training demonstrations from the clustered ones and the network was "
    "retrained from its weights.\n"
    "\n"
    "- refinement: $status after $rounds_run round(s), $added demonstrations added "
    "($demonstrations training trajectories in all), $wall_time s\n"
    "\n"
    "| round | counterexamples found | starts tried | demonstrations added "
    "| training | counterexamples after |\n"
    "|---|---|---|---|---|---|\n"
    "$rounds"
    "\n"
    "Falsifier on the final policy ($grid_points free grid points, $rollouts rollouts): "
    "$final_total counterexamples — $final_kinds. The falsifier samples: finding nothing "
    "would be evidence, not proof; the certificate below is the proof.\n"
    "\n"
    "Certificate (sound, by interval arithmetic through the network, not by sampling): on "
    "every *certified* cell of the free workspace, V > 0 and one Euler step of the nominal "
    "policy (no obstacle modulation) at the rollout dt decreases V by the factor (1 − ε). "
    "Every rollout of the nominal policy that starts in a certified cell with V < ρ stays in "
    "certified cells (inside the limits, at least d_safe from every obstacle) until it "
    "reaches the goal cells; {V < ρ_sublevel} within the workspace lies entirely in "
    "certified or goal cells.\n"
    "\n"
    "- certified: $certified of the free cells (cells proven free; at least $certified_lower "
    "of the free area, counting the boundary cells as free) ($n_certified certified, "
    "$n_refuted refuted, $n_undecided undecided, $n_goal goal cells; $n_boundary boundary and "
    "$n_blocked blocked cells are not free)\n"
    "- ρ = $rho: certified region of attraction covers at least $roa of the free area; "
    "ρ_sublevel = $rho_sublevel\n"
    "- $counterexamples refuted cell centres (points where V ≤ 0 or V does not decrease); "
    "certification took $cert_time s\n"
    "$dense"
)
REPAIR = Template(
    "\n"
    "## Repair\n"
    "\n"
    "After training, the falsifier searched the Lyapunov policy for stuck runs and collisions "
    "(rollouts with the evaluation's obstacle avoidance from $rollouts free grid points) and "
    "for points of the free workspace where V ≤ 0 or V has a local minimum ($grid_points grid "
    "points and a gradient-based search; $search_time s). Where it found any, trajectory "
    "optimization planned new training demonstrations from them and the network was retrained "
    "from its weights (at most $max_rounds rounds).\n"
    "\n"
    "- repair: $summary\n"
    "$rounds"
)
REPAIR_ROUND_ROW = Template(
    "| $round | $total ($kinds) | $starts | $planned | $train_status | $after | $time |\n"
)
ROUND_ROW = Template("| $round | $total ($kinds) | $starts | $planned | $train_status | $after |\n")
DENSE = Template(
    "\n"
    "Dense check (sampling): the refined policy rolled out with obstacle avoidance as in the "
    "evaluation ($how; `docs/modulation.md`) from every free point of a regular grid.\n"
    "\n"
    "- dense check: $runs free starts (grid step $step m, $steps steps of $dt s): reached "
    "$reached ($reached_pct), collided $collided, stuck $stuck, left the limits $left_limits; "
    "closest approach $closest m; rollouts took $wall_time s\n"
)
#: Captions of the figures ``report.md`` shows (by file name).
CAPTIONS = {
    "demos.png": "Demonstrations (red), goal (green), obstacles (grey).",
    "field_lyapunov.png": "Lyapunov policy: V (colour, contours), streamlines with avoidance.",
    "field_seds.png": "SEDS: V = ‖x − x*‖² (colour, contours), streamlines with avoidance.",
    "mse_boxplot.png": "Unit-vector MSE on validation demonstrations (log scale).",
    "lyapunov_values.png": "V / V(x_0) along validation demonstrations and rollouts.",
    "certificate.png": "Certificate of the refined Lyapunov policy: certified (green), "
    "refuted (red), undecided (grey) and goal (blue) cells; V = ρ (solid), "
    "V = ρ_sublevel (dashed).",
}


def render_report(scene: Scene, metrics: dict[str, Any], files: list[str]) -> str:
    """The Markdown report (metric table, figures, settings, verdicts) of ``metrics``."""
    return REPORT.substitute(report_data(scene, metrics, files))


def report_data(scene: Scene, metrics: dict[str, Any], files: list[str]) -> dict[str, str]:
    """The placeholders of :data:`REPORT` from ``metrics`` (``files``: names in the outdir)."""
    res = metrics["results"]
    demos = metrics["demonstrations"]
    methods = [m for m in METHODS if m in res]
    g = metrics.get("guarantees")
    return {
        "name": scene.name,
        "version": metrics["library_version"],
        "date": metrics["date"],
        "machine": metrics["machine"],
        "description": scene.description or scene.name,
        "path": f"{scene.path}",
        "trajectories": demos["trajectories"],
        "training": demos["training"],
        "validation": demos["validation"],
        "failed_starts": demos["failed_starts"],
        "verdicts": _lines(_verdict(m, res, metrics["models"].get(m, {})) for m in methods),
        "metric_rows": "".join(METRIC_ROW.substitute(_metric_row(r)) for r in res.values()),
        "training_rows": "".join(
            TRAINING_ROW.substitute(_training_row(m, rec)) for m, rec in metrics["models"].items()
        ),
        "repair": _repair_section(metrics.get("repair")),
        "guarantees": "" if g is None else GUARANTEES.substitute(guarantees_data(g)),
        "wall_rows": _lines(
            f"| {k.removesuffix('_s')} | {v:.1f} |" for k, v in metrics["wall_times_s"].items()
        ),
        "figures": "".join(
            FIGURE.substitute(file=f, caption=CAPTIONS.get(f, ""))
            for f in files
            if f.endswith(".png")
        ),
        "failures": _lines(_failures(res, methods) or ["- nothing: every check passed."]),
        "settings": json.dumps(jsonable(metrics["settings"]), indent=2),
        "files": ", ".join(f"`{f}`" for f in files),
    }


def _lines(lines: Any) -> str:
    """Each of ``lines`` followed by a newline (a block of :data:`REPORT`)."""
    return "".join(f"{line}\n" for line in lines)


def _metric_row(r: dict[str, Any]) -> dict[str, Any]:
    cv, cg = r["convergence"]["validation_starts"], r["convergence"]["grid"]
    kg = r["collisions"]["grid"]
    lv, lg = r["lyapunov"]["validation_pairs"], r["lyapunov"]["grid"]
    p = r["prediction"]
    return {
        "method": r["method"],
        "avoid": "on" if r["avoid"] else "off",
        "val": _pct(cv["fraction"]),
        "grid": _pct(cg["fraction"]),
        "reached": cg["reached"],
        "runs": cg["runs"],
        "stuck": cg["stuck"],
        "below0": _pct(kg["fraction_below_0"]),
        "below_safe": _pct(kg["fraction_below_d_safe"]),
        "worst": _num(kg["worst_distance"]),
        "lyap_val": _pct(lv["both_fraction"]),
        "lyap_grid": _pct(lg["both_fraction"]),
        "mse_median": _num(p.get("median")),
        "mse_mean": _num(p.get("mean")),
    }


def _training_row(method: str, rec: dict[str, Any]) -> dict[str, Any]:
    viol = dict(rec.get("violations") or {})
    pairs = viol.pop("pairs", None)
    text = ", ".join(f"{k} {v}" for k, v in viol.items()) or "none"
    if pairs is not None:
        text += f" (of {pairs} training pairs)"
    return {
        "method": method,
        "status": rec.get("status"),
        "violations": text,
        "wall_time": _num(rec.get("wall_time_s"), ".1f"),
        "reused": rec.get("reused"),
    }


def _failures(res: dict[str, Any], methods: Sequence[str]) -> list[str]:
    """The "Where it fails" bullets: stuck and colliding grid starts, Lyapunov failures."""
    lines = []
    for label, r in res.items():
        cg = r["convergence"]["grid"]
        if cg["stuck_starts"]:
            lines.append(
                f"- {label}: stuck from {cg['stuck']} grid starts, e.g. {cg['stuck_starts'][:5]}"
            )
        kg = r["collisions"]["grid"]
        if kg["collided_starts"]:
            lines.append(
                f"- {label}: collisions from {kg['count_below_0']} grid starts, "
                f"e.g. {kg['collided_starts'][:5]}"
            )
    for m in methods:
        lv = res[m]["lyapunov"]["validation_pairs"]
        if lv["decrease_failures"] or lv["positive_failures"]:
            lines.append(
                f"- {m}: Lyapunov conditions fail on validation pairs at "
                f"{(lv['positive_failures'] + lv['decrease_failures'])[:5]}"
            )
    return lines


def guarantees_data(g: dict[str, Any]) -> dict[str, Any]:
    """The placeholders of :data:`GUARANTEES` from ``metrics["guarantees"]``."""
    ref, cert = g["refinement"], g["certificate"]
    counts = cert["counts"]
    final = ref["final_counterexamples"]
    dense = g.get("dense")
    return {
        "status": ref["status"],
        "rounds_run": ref["rounds_run"],
        "added": ref["demonstrations_added"],
        "demonstrations": ref["demonstrations"],
        "wall_time": _num(ref["wall_time_s"], ".1f"),
        "rounds": "".join(ROUND_ROW.substitute(_round_row(r)) for r in ref["rounds"]),
        "grid_points": ref["final_falsifier"]["grid_points"],
        "rollouts": ref["final_falsifier"]["rollouts"],
        "final_total": sum(final.values()),
        "final_kinds": ", ".join(f"{k} {v}" for k, v in final.items()),
        "certified": _pct(cert["certified_fraction"]),
        "certified_lower": _pct(cert.get("certified_fraction_lower")),
        **{f"n_{k}": v for k, v in counts.items()},  # certified, refuted, ..., blocked
        "rho": _num(cert["rho"], ".4g"),
        "roa": _pct(cert["region_of_attraction_fraction"]),
        "rho_sublevel": _num(cert["rho_sublevel"], ".4g"),
        "counterexamples": cert["counterexamples"],
        "cert_time": _num(cert["wall_time_s"], ".1f"),
        "dense": DENSE.substitute(dense_data(dense)) if dense else "",
    }


def _repair_section(r: dict[str, Any] | None) -> str:
    """The "Repair" section of ``metrics["repair"]`` (none for a run without the stage)."""
    if r is None:
        return ""
    if r["status"] in ("off", "skipped"):
        return f"\n## Repair\n\n- repair: {r['status']} ({r['reason']}).\n"
    return REPAIR.substitute(repair_data(r))


def repair_data(r: dict[str, Any]) -> dict[str, Any]:
    """The placeholders of :data:`REPAIR` from ``metrics["repair"]`` (a stage that ran)."""
    reused = " (reused from an earlier run)" if r.get("reused") else ""
    if r["rounds_run"] == 0:
        summary = f"nothing found; `lyapunov.lp` is evaluated as trained{reused}"
    else:
        summary = (
            f"{r['status']} after {r['rounds_run']} round(s): found {_kinds(r['found'])}; the "
            f"policy of round {r.get('kept_round', r['rounds_run'])} is kept (the one with the "
            f"fewest left: {_kinds(r['final'])}), {r['demonstrations_added']} demonstrations "
            f"added ({r['demonstrations']} training trajectories in all); `{r['model']}` is "
            f"evaluated above{reused}"
        )
    summary += f"; {_num(r.get('wall_time_s'), '.1f')} s"
    rows = "".join(
        REPAIR_ROUND_ROW.substitute(_round_row(row) | {"time": _num(row.get("time"), ".1f")})
        for row in r["rounds"]
    )
    if rows:
        rows = (
            "\n| round | found | starts tried | demonstrations added | training "
            "| found after | elapsed [s] |\n|---|---|---|---|---|---|---|\n" + rows
        )
    search = r["search"]
    return {
        "rollouts": search["rollouts"],
        "grid_points": search["grid_points"],
        "search_time": _num(search["time_s"], ".1f"),
        "max_rounds": r["settings"]["rounds"],
        "summary": summary,
        "rounds": rows,
    }


def _round_row(r: dict[str, Any]) -> dict[str, Any]:
    after = r.get("after")
    return {
        "round": r["round"],
        "total": r["total"],
        "kinds": _kinds(r["counterexamples"]),
        "starts": r["starts"],
        "planned": r["planned"],
        "train_status": r["train_status"],
        "after": "—" if after is None else f"{sum(after.values())} ({_kinds(after)})",
    }


def dense_data(dense: dict[str, Any]) -> dict[str, Any]:
    """The placeholders of :data:`DENSE` from ``metrics["guarantees"]["dense"]``."""
    runs = max(int(dense["runs"]), 1)
    mod = dense.get("modulation", {})
    how = [f"{mod.get('basis', '?')} basis"]
    how.append("escape on" if mod.get("escape") else "no escape (the paper's modulation)")
    if mod.get("step_bound"):
        how.append(
            f"each Euler step bounded (κ = {mod.get('kappa')}) so that it cannot cross into "
            "an obstacle" + (" or out of the workspace" if mod.get("limits") else "")
        )
    elif mod.get("limits"):
        how.append("steps bounded at the workspace limits only")
    return {
        "how": "; ".join(how),
        "runs": dense["runs"],
        "step": _num(dense["step"], ".4g"),
        "steps": dense["steps"],
        "dt": _num(dense["dt"]),
        "reached": dense["reached"],
        "reached_pct": _pct(dense["reached"] / runs),
        "collided": dense["collided"],
        "stuck": dense["stuck"],
        "left_limits": dense["left_limits"],
        "closest": _num(dense["closest"], ".3g"),
        "wall_time": _num(dense["wall_time_s"], ".1f"),
    }


def _kinds(counts: dict[str, int]) -> str:
    text = ", ".join(f"{k} {v}" for k, v in counts.items() if v)
    return text or "none"


def _pct(x: float | None) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{100 * x:.2f}%"


def _num(x: float | None, fmt: str = ".3g") -> str:
    return "n/a" if x is None else format(x, fmt)


def _verdict(method: str, results: dict[str, Any], model: dict[str, Any]) -> str:
    """One bullet: does ``method`` converge, avoid collisions, satisfy the Lyapunov conditions."""
    plain, avoid = results[method], results[f"{method}+avoid"]
    ga, gp = avoid["convergence"]["grid"], plain["convergence"]["grid"]
    va = avoid["convergence"]["validation_starts"]
    ca = avoid["collisions"]["grid"]
    lv = plain["lyapunov"]["validation_pairs"]
    lg = plain["lyapunov"]["grid"]
    parts = []
    conv_all = ga["reached"] == ga["runs"] and va["reached"] == va["runs"]
    parts.append(
        "converges from every start with avoidance"
        if conv_all
        else f"does NOT converge from every start with avoidance ({ga['runs'] - ga['reached']} of "
        f"{ga['runs']} grid starts and {va['runs'] - va['reached']} of {va['runs']} validation "
        "starts fail)"
    )
    coll = ca["count_below_0"] + avoid["collisions"]["validation_starts"]["count_below_0"]
    parts.append(
        "collision-free with avoidance"
        if coll == 0
        else f"NOT collision-free with avoidance ({coll} rollouts penetrate an obstacle, worst "
        f"sd {_num(ca['worst_distance'])} m)"
    )
    no_avoid_coll = plain["collisions"]["grid"]["count_below_0"]
    parts.append(
        f"without avoidance {gp['reached']}/{gp['runs']} grid rollouts reach the goal and "
        f"{no_avoid_coll} collide"
    )
    if lv["both_fraction"] == 1.0:
        valid = "a valid Lyapunov function on every validation pair"
    else:
        valid = (
            f"NOT a valid Lyapunov function on {_pct(1 - lv['both_fraction'])} of validation pairs"
        )
    valid += f" (and on {_pct(lg['both_fraction'])} of dense-grid points)"
    parts.append(valid)
    if model.get("status") == "violated":
        parts.append("training ended with violated constraints")
    return f"- **{method}**: " + "; ".join(parts) + "."


__all__ = [
    "CAPTIONS",
    "DENSE",
    "GUARANTEES",
    "REPAIR",
    "REPORT",
    "dense_data",
    "guarantees_data",
    "render_report",
    "repair_data",
    "report_data",
]
