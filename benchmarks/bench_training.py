"""Training the Lyapunov network on the built-in scenes: time to a valid V, accuracy, floor.

Targets (issue 4): hallway — the constraints of eq. 13 hold on every training pair within
60 s wall on 2 cores; cross — within 5 min. Reported per scene: the time to the first epoch
with every constraint satisfied, the total time and status (converged / budget / violated), the
unit-vector MSE mean ‖π/‖π‖ − v/‖v‖‖² on held-out demonstrations (20%, whole trajectories) and
on the training ones, and the distance from the compute floor: the FLOPs of one epoch divided
by this CPU's matrix-multiply rate, both measured in the same run. SEDS
(``training.train(method="seds")``) is fitted to the same data for comparison when available.

Demonstrations come from ``lyapunov_policy.demos.collect.collect(load_scene(name))`` and are cached
in ``--cache`` (default ``results/bench``) so that later runs skip the trajectory optimization.

    python benchmarks/bench_training.py [--scenes hallway cross] [--no-seds] [--threads 2]
"""

from __future__ import annotations

import argparse
import itertools
import os
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from lyapunov_policy import Demonstrations, load_demonstrations, load_scene
from lyapunov_policy.learning.lyapunov import fit_lyapunov
from lyapunov_policy.learning.train import train

TARGET_S = {"hallway": 60.0, "cross": 300.0}


def demonstrations(scene_name: str, cache: Path) -> Demonstrations | None:
    path = cache / f"{scene_name}_demos.npz"
    if path.is_file():
        return load_demonstrations(path)
    try:
        from lyapunov_policy.demos.collect import collect
    except ImportError as exc:
        print(f"# {scene_name}: lyapunov_policy.demos.collect is not available ({exc}); skipped")
        return None
    t = time.perf_counter()
    demos = collect(load_scene(scene_name), progress=False)
    demos.save(path)
    print(
        f"# {scene_name}: collected {demos.n_trajectories} demos in {time.perf_counter() - t:.0f} s"
    )
    return demos


def unit_mse(policy, demos: Demonstrations) -> float:
    """mean ‖π(x)/‖π(x)‖ − v/‖v‖‖² over the pairs with a non-zero demonstrated velocity."""
    x, _, v = demos.pairs()
    keep = np.linalg.norm(v, axis=1) > 0
    p = policy(x[keep])
    up = p / np.maximum(np.linalg.norm(p, axis=1, keepdims=True), 1e-300)
    uv = v[keep] / np.linalg.norm(v[keep], axis=1, keepdims=True)
    return float(np.mean(np.sum((up - uv) ** 2, axis=1)))


def matmul_rate(hidden: tuple[int, ...], rows: int, dtype: torch.dtype) -> float:
    """FLOP/s of torch matmuls of the network's hidden shape, (rows, H) @ (H, H)."""
    h = max(hidden)
    a = torch.randn(rows, h, dtype=dtype)
    w = torch.randn(h, h, dtype=dtype)
    for _ in range(3):
        a @ w
    best = 0.0
    for _ in range(5):
        reps = 20
        t = time.perf_counter()
        for _ in range(reps):
            a @ w
        best = max(best, reps * 2 * rows * h * h / (time.perf_counter() - t))
    return best


def epoch_flops(dimension: int, hidden: tuple[int, ...], points: int) -> float:
    """FLOPs of one epoch: forward F, input-gradient pass F, their backward 4F, the check F."""
    sizes = (dimension, *hidden, 1)
    f = 2.0 * sum(a * b for a, b in itertools.pairwise(sizes))
    return 7.0 * f * points


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["hallway", "cross"])
    ap.add_argument("--cache", type=Path, default=Path("results/bench"))
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-seds", action="store_true", help="skip the SEDS comparison")
    args = ap.parse_args()
    args.cache.mkdir(parents=True, exist_ok=True)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    warnings.simplefilter("default")

    print(
        f"# bench_training: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"torch {torch.__version__} ({torch.get_num_threads()} threads); "
        f"{time.strftime('%Y-%m-%d %H:%M')}"
    )
    rows = []
    for name in args.scenes:
        demos = demonstrations(name, args.cache)
        if demos is None:
            continue
        training, held_out = demos.split(0.2, seed=args.seed)
        budget = TARGET_S.get(name, 300.0)
        res = fit_lyapunov(training, seed=args.seed, time_budget=budget, progress=False)
        info = res.info
        hidden = tuple(res.policy.net.hidden)
        rate = matmul_rate(hidden, int(info["batch_size"]), torch.float32)
        flops = epoch_flops(demos.dimension, hidden, len(training.positions))
        floor = flops / rate
        per_epoch = res.wall_time / max(int(info["epochs"]), 1)
        feas = info["time_to_feasible"]
        row = {
            "scene": name,
            "method": f"lyapunov {hidden}",
            "pairs": res.violations["pairs"],
            "status": res.status,
            "violations": res.violations["positivity"] + res.violations["decrease"],
            "feasible_s": feas,
            "wall_s": res.wall_time,
            "target_s": budget,
            "epochs": info["epochs"],
            "held_out_mse": unit_mse(res.policy, held_out),
            "train_mse": unit_mse(res.policy, training),
            "floor": f"{floor * 1e3:.0f} ms/epoch ({flops / 1e9:.1f} GFLOP @ {rate / 1e9:.0f} "
            f"GFLOP/s); measured {per_epoch * 1e3:.0f} ms = {per_epoch / floor:.1f}x",
        }
        rows.append(row)
        print(f"# {name}: lyapunov {res.status} {row}", file=sys.stderr)
        if not args.no_seds:
            try:
                seds = train(training, method="seds", seed=args.seed, progress=False)
            except ImportError as exc:
                print(f"# SEDS not available ({exc})")
            else:
                rows.append(
                    {
                        "scene": name,
                        "method": f"seds K={seds.info.get('components', '?')}",
                        "pairs": res.violations["pairs"],
                        "status": seds.status,
                        "violations": sum(seds.violations.values()),
                        "feasible_s": None,
                        "wall_s": seds.wall_time,
                        "target_s": None,
                        "epochs": len(seds.history),
                        "held_out_mse": unit_mse(seds.policy, held_out),
                        "train_mse": unit_mse(seds.policy, training),
                        "floor": "",
                    }
                )

    print(
        "\n| scene | method | train pairs | status | violations | valid V at (s) | wall (s) "
        "| target (s) | epochs | held-out unit MSE | train unit MSE | floor vs measured |"
    )
    print("|---|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---|")
    for r in rows:
        feas = "-" if r["feasible_s"] is None else f"{r['feasible_s']:.1f}"
        target = "-" if r["target_s"] is None else f"{r['target_s']:.0f}"
        print(
            f"| {r['scene']} | {r['method']} | {r['pairs']} | {r['status']} | {r['violations']} "
            f"| {feas} | {r['wall_s']:.1f} | {target} | {r['epochs']} | {r['held_out_mse']:.4f} "
            f"| {r['train_mse']:.4f} | {r['floor']} |"
        )


if __name__ == "__main__":
    main()
