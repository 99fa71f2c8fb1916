"""Cost and coverage of the certificate and the falsifier on the hallway.

For a policy file (default: a randomly initialised Table A1 network, which V ≈ ‖u‖ + small φ
makes easy), each depth and each cell bound (``taylor``: second-order forms, the default;
``interval``: first-order IBP), prints the certified fraction of the free cells and its lower
bound (boundary cells counted as free), ρ, the leaf counts and the wall time of
:func:`~lyapunov_policy.guarantees.certify.certify`, quoted against a baseline measured in the same
run:
a float64 point evaluation of V and ∇V (the policy's own batch kernel) at as many points as
cells the certificate evaluated. Then one falsifier run (``--falsify``).

    python benchmarks/bench_certify.py [--model hallway.lp] [--depths 3 4 5] [--scene hallway]
        [--bounds taylor interval] [--boundary-depth 2] [--falsify]
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import torch

from lyapunov_policy import load_policy, load_scene
from lyapunov_policy.guarantees.certify import certify
from lyapunov_policy.guarantees.falsify import falsify
from lyapunov_policy.learning.lyapunov import LyapunovNet, LyapunovPolicy
from lyapunov_policy.policy import SpeedProfile


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", help="policy file (.lp); default: a random Table A1 network")
    ap.add_argument("--scene", default="hallway")
    ap.add_argument("--depths", type=int, nargs="+", default=[3, 4, 5])
    ap.add_argument("--bounds", nargs="+", default=["taylor", "interval"])
    ap.add_argument("--boundary-depth", type=int, default=2)
    ap.add_argument("--falsify", action="store_true", help="also time one falsifier run")
    args = ap.parse_args()
    scene = load_scene(args.scene)
    if args.model:
        policy = load_policy(args.model)
        label = args.model
    else:
        torch.manual_seed(0)
        net = LyapunovNet(scene.goal, scene.scale, dtype=torch.float64)
        policy = LyapunovPolicy(net, SpeedProfile.for_scene(scene.velocity_limit, scene.scale))
        label = "random (128, 128, 128)"
    print(f"# bench_certify: {label} on {scene.name}; {platform.processor() or platform.machine()}")
    print(
        "| depth | bound | cells | certified % | ≥ % of free area | ρ | refuted | undecided "
        "| time s | × point eval |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    rng = np.random.default_rng(0)
    for depth in args.depths:
        for bound in args.bounds:
            t0 = time.perf_counter()
            cert = certify(
                policy, scene, depth=depth, bound=bound, boundary_depth=args.boundary_depth
            )
            t_cert = time.perf_counter() - t0
            n = int(cert.info["cells_evaluated"])
            x = rng.uniform(scene.lower, scene.upper, (n, scene.dimension))
            t0 = time.perf_counter()
            policy.value_and_gradient(x)  # type: ignore[attr-defined]
            t_base = time.perf_counter() - t0
            c = cert.counts()
            print(
                f"| {depth} | {bound} | {n} | {100 * cert.certified_fraction:.2f} | "
                f"{100 * cert.certified_fraction_lower:.2f} | {cert.rho:.4g} | "
                f"{c['refuted']} | {c['undecided']} | {t_cert:.2f} | {t_cert / t_base:.0f} |",
                flush=True,
            )
    if args.falsify:
        t0 = time.perf_counter()
        found = falsify(policy, scene)
        print(
            f"falsify: {found.counts()} from {found.n_grid} grid points, {found.n_rollouts} "
            f"rollouts, {time.perf_counter() - t0:.1f} s"
        )


if __name__ == "__main__":
    main()
