"""Cost and coverage of the certificate and the falsifier on the hallway.

For a policy file (default: a randomly initialised Table A1 network, which V ≈ ‖u‖ + small φ
makes easy), each depth and each cell bound (``taylor``: second-order forms, the default;
``interval``: first-order IBP), prints the certified fraction of the free cells and its lower
bound (boundary cells counted as free), ρ, the leaf counts and the wall time of
:func:`~lyapunov_policy.guarantees.certify.certify`, quoted against a baseline measured in the same
run:
a float64 point evaluation of V and ∇V (the policy's own batch kernel) at as many points as
cells the certificate evaluated. ``--linear`` picks the modes of the linear relaxations
(``off``: the Taylor or interval forms alone, the baseline; ``fallback``, the default: on the
cells those leave open; ``always``). Each configuration runs in its own process, so the peak
resident memory (``getrusage``) is that run's; the load average is printed beside the times
(the machine may be shared). Then one falsifier run (``--falsify``).

    python benchmarks/bench_certify.py [--model hallway.lp] [--depths 3 4 5] [--scene hallway]
        [--bounds taylor interval] [--linear off fallback always] [--boundary-depth 2]
        [--falsify]
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import platform
import resource
import time
from typing import Any

import numpy as np
import torch

from lyapunov_policy import load_policy, load_scene
from lyapunov_policy.guarantees.certify import certify
from lyapunov_policy.guarantees.falsify import falsify
from lyapunov_policy.learning.lyapunov import LyapunovNet, LyapunovPolicy
from lyapunov_policy.policy import SpeedProfile


def _policy(model: str | None, scene: Any) -> Any:
    if model:
        return load_policy(model)
    torch.manual_seed(0)
    net = LyapunovNet(scene.goal, scene.scale, dtype=torch.float64)
    return LyapunovPolicy(net, SpeedProfile.for_scene(scene.velocity_limit, scene.scale))


def _one(args: argparse.Namespace, depth: int, bound: str, linear: str, queue: Any) -> None:
    """One certificate in this (child) process; puts its row on ``queue``."""
    scene = load_scene(args.scene)
    policy = _policy(args.model, scene)
    t0 = time.perf_counter()
    cert = certify(
        policy, scene, depth=depth, bound=bound, linear=linear,
        boundary_depth=args.boundary_depth, time_budget=args.time_budget,
    )  # fmt: skip
    t_cert = time.perf_counter() - t0
    n = int(cert.info["cells_evaluated"])
    x = np.random.default_rng(0).uniform(scene.lower, scene.upper, (n, scene.dimension))
    t0 = time.perf_counter()
    policy.value_and_gradient(x)
    t_base = time.perf_counter() - t0
    c = cert.counts()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2  # GB (Linux: KiB)
    queue.put(
        f"| {depth} | {bound} | {linear} | {n} | {100 * cert.certified_fraction:.2f} | "
        f"{100 * cert.certified_fraction_lower:.2f} | {cert.rho:.4g} | {c['refuted']} | "
        f"{c['undecided']} | {t_cert:.1f} | {t_cert / t_base:.0f} | {rss:.2f} | "
        f"{os.getloadavg()[0]:.1f} |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", help="policy file (.lp); default: a random Table A1 network")
    ap.add_argument("--scene", default="hallway")
    ap.add_argument("--depths", type=int, nargs="+", default=[3, 4, 5])
    ap.add_argument("--bounds", nargs="+", default=["taylor", "interval"])
    ap.add_argument("--linear", nargs="+", default=["off", "fallback"])
    ap.add_argument("--boundary-depth", type=int, default=2)
    ap.add_argument("--time-budget", type=float, help="s per certificate")
    ap.add_argument("--falsify", action="store_true", help="also time one falsifier run")
    args = ap.parse_args()
    label = args.model or "random (128, 128, 128)"
    print(f"# bench_certify: {label} on {args.scene}; {platform.processor() or platform.machine()}")
    print(
        "| depth | bound | linear | cells | certified % | ≥ % of free area | ρ | refuted | "
        "undecided | time s | × point eval | peak RSS GB | load |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    ctx = multiprocessing.get_context("spawn")
    for depth in args.depths:
        for bound in args.bounds:
            for linear in args.linear:
                queue = ctx.Queue()
                proc = ctx.Process(target=_one, args=(args, depth, bound, linear, queue))
                proc.start()
                row = queue.get()
                proc.join()
                print(row, flush=True)
    if args.falsify:
        scene = load_scene(args.scene)
        policy = _policy(args.model, scene)
        t0 = time.perf_counter()
        found = falsify(policy, scene)
        print(
            f"falsify: {found.counts()} from {found.n_grid} grid points, {found.n_rollouts} "
            f"rollouts, {time.perf_counter() - t0:.1f} s"
        )


if __name__ == "__main__":
    main()
