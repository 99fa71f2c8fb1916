"""The pipeline the example scripts share: demonstrations → training → avoidance → evaluation
→ export → the torch-free runtime. Each example builds or loads its scene and calls
:func:`run`; ``--quick`` shrinks every budget so that a run takes seconds (a smoke test), the
default settings take about a minute on two cores.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

import lyapunov_policy as lp
from lyapunov_policy.demos.collect import collect
from lyapunov_policy.deploy.export import export
from lyapunov_policy.deploy.runtime import load
from lyapunov_policy.files import jsonable

#: (demonstrations, hidden widths, epochs, evaluation starts) for the normal and quick runs.
BUDGETS = {
    "normal": {"demos": 30, "hidden": (64, 64), "epochs": 600, "grid_starts": 300},
    "quick": {"demos": 6, "hidden": (16, 16), "epochs": 20, "grid_starts": 20},
}


def arguments(description: str) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--outdir", default=None, help="folder for the files (default results/NAME)")
    p.add_argument("--quick", action="store_true", help="tiny budgets: a smoke test in seconds")
    p.add_argument("--workers", type=int, default=None, help="processes for collection")
    return p.parse_args()


def run(scene: lp.Scene, outdir: str | Path | None, quick: bool, workers: int | None) -> dict:
    """Run the pipeline on ``scene``; write demos.npz, lyapunov.lp, modulated.lp, policy.npz
    (the runtime bundle) and summary.json to ``outdir``; return the summary."""
    budget = BUDGETS["quick" if quick else "normal"]
    out = Path(outdir or f"results/{scene.name}")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    demos = collect(scene, limit=budget["demos"], workers=workers, progress=False)
    demos.save(out / "demos.npz")
    train, held_out = demos.split(0.25, seed=0)
    print(f"[{scene.name}] {demos.n_trajectories} demonstrations ({train.n_trajectories} train)")

    result = lp.train(train, hidden=budget["hidden"], epochs=budget["epochs"])
    result.policy.save(out / "lyapunov.lp")
    policy = lp.avoid(result.policy, scene)
    policy.save(out / "modulated.lp")
    print(f"[{scene.name}] training: {result.status}")

    ev = lp.evaluate(policy, scene, held_out, max_grid_starts=budget["grid_starts"])
    grid, hits = ev.convergence["grid"], ev.collisions["grid"]
    print(
        f"[{scene.name}] {grid['reached']} of {grid['runs']} grid starts reached the goal, "
        f"{hits['count_below_0']} collided"
    )

    export(out / "modulated.lp", out / "policy.npz")
    runtime = load(out / "policy.npz")
    x = np.asarray(held_out.starts[0], dtype=np.float64)
    for _ in range(scene.evaluation.steps):
        x = x + scene.evaluation.dt * runtime(x)
    summary: dict[str, Any] = {
        "scene": scene.name,
        "demonstrations": demos.n_trajectories,
        "training_status": result.status,
        "convergence": ev.convergence,
        "collisions": ev.collisions,
        "runtime_end_distance": float(np.linalg.norm(x - scene.goal)),
        "wall_time_s": time.perf_counter() - t0,
    }
    (out / "summary.json").write_text(json.dumps(jsonable(summary), indent=2))
    print(f"[{scene.name}] wrote {out} in {summary['wall_time_s']:.1f} s")
    return summary
