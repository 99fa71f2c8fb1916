"""Demonstration collection: solved/verified fraction and timing, whole-segment clearance vs
clearance at the via points only, measured in the same run.

For each scene (hallway: every valid start; cross: its ≈2762 valid starts) and each
formulation, runs :func:`lyapunov_policy.demos.collect.collect` on ``--workers`` processes and
prints a
table: starts, IPOPT successes, verified (coal: via points and segment sub-samples ≥ d_safe −
1e-6), wall time (including the pool start-up), median/p90 IPOPT time and iterations per solve,
median/p90 time per start (guess + IPOPT + verification), CPU time per start (load-independent;
CPU total / workers is what the wall time would be on idle cores) and the smallest verified
clearance.
Then the ratios segment / via_points of wall time and median IPOPT time.

Targets: hallway all starts solved and verified; cross ≥ 99.5 % solved and verified in ≤ 90 s
wall on 2 cores, with full-path clearance (formulation "segment").

    python benchmarks/bench_trajopt.py [--scenes hallway cross] [--workers 2] [--limit K]
                                       [--save-dir DIR]   # datasets + PNGs of the segment runs
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import io
import os
import platform
from pathlib import Path

from lyapunov_policy import load_scene
from lyapunov_policy.demos.collect import CollectionError, collect
from lyapunov_policy.plotting.demos import save_demonstrations_plot

TARGETS = {"hallway": (1.0, None), "cross": (0.995, 90.0)}  # verified fraction, wall s


def run(scene, formulation, workers, limit):
    # collect() lists every failure on stderr; the via-point-only run fails on purpose.
    quiet = contextlib.redirect_stderr(io.StringIO()) if formulation == "via_points" else None
    try:
        with quiet or contextlib.nullcontext():
            demos = collect(
                scene, workers=workers, limit=limit, progress=False, formulation=formulation
            )
    except CollectionError as exc:
        print(f"  {scene.name}/{formulation}: {exc}")
        return None, None
    return demos, demos.metadata


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", default=["hallway", "cross"])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--limit", type=int, default=None, help="evenly spread starts per scene")
    parser.add_argument("--save-dir", type=Path, default=None)
    args = parser.parse_args()

    print(
        f"bench_trajopt  {datetime.date.today()}  {platform.processor() or platform.machine()}  "
        f"{os.cpu_count()} CPUs, {args.workers} workers, Python {platform.python_version()}"
    )
    header = (
        f"{'scene':8s} {'formulation':11s} {'starts':>6s} {'IPOPT ok':>8s} {'verified':>8s} "
        f"{'wall s':>7s} {'IPOPT ms med/p90':>16s} {'iter med/p90':>12s} "
        f"{'per start ms med/p90':>20s} {'CPU ms/start':>12s} {'min sd mm':>9s}"
    )
    print(header)
    print("-" * len(header))
    rows = {}
    for name in args.scenes:
        scene = load_scene(name)
        for formulation in ("segment", "via_points"):
            demos, meta = run(scene, formulation, args.workers, args.limit)
            if meta is None:
                continue
            rows[name, formulation] = meta
            t = meta["timing"]
            n = meta["n_starts"]
            ipopt_ok = n - meta["n_solver_failed"]
            print(
                f"{name:8s} {formulation:11s} {n:6d} {ipopt_ok:8d} {meta['n_solved']:8d} "
                f"{t['wall_time']:7.1f} "
                f"{1e3 * t['solve_time_median']:7.1f}/{1e3 * t['solve_time_p90']:<8.1f} "
                f"{t['iterations_median']:5.0f}/{t['iterations_p90']:<6.0f} "
                f"{1e3 * t['plan_time_median']:9.1f}/{1e3 * t['plan_time_p90']:<10.1f} "
                f"{1e3 * t['cpu_time_total'] / n:12.1f} "
                f"{1e3 * meta['min_clearance']:9.3f}"
            )
            if formulation == "segment" and args.save_dir is not None:
                args.save_dir.mkdir(parents=True, exist_ok=True)
                demos.save(args.save_dir / f"{name}_demos.npz")
                save_demonstrations_plot(demos, args.save_dir / f"{name}_demos.png")
    print()
    for name in args.scenes:
        seg, via = rows.get((name, "segment")), rows.get((name, "via_points"))
        if seg and via:
            wall = seg["timing"]["wall_time"] / via["timing"]["wall_time"]
            med = seg["timing"]["solve_time_median"] / via["timing"]["solve_time_median"]
            print(
                f"{name}: segment / via_points  wall {wall:.2f}x  median IPOPT {med:.2f}x; "
                f"via-point-only solutions failing verification (corner cutting): "
                f"{via['n_unverified']} of {via['n_starts']}"
            )
        if seg:
            cpu = seg["timing"]["cpu_time_total"] / args.workers
            print(
                f"{name}: CPU time of the plans / {args.workers} workers = {cpu:.1f} s (the wall "
                "time on otherwise idle cores, less pool start-up; the wall time above includes "
                "waiting for cores that other processes hold)"
            )
            frac_target, wall_target = TARGETS.get(name, (None, None))
            frac = seg["n_solved"] / seg["n_starts"]
            ok = frac_target is None or frac >= frac_target
            if wall_target is not None:
                ok = ok and seg["timing"]["wall_time"] <= wall_target
            limit = f" (limit {args.limit})" if args.limit else ""
            print(
                f"{name}: target {frac_target} verified"
                + (f" in <= {wall_target} s" if wall_target else "")
                + f"{limit}: {100 * frac:.2f} % in {seg['timing']['wall_time']:.1f} s -> "
                + ("PASS" if ok else "MISS")
            )
            if seg["failures"]:
                for f in seg["failures"][:10]:
                    print(f"  failed start {f['start']}: {f['reason']}")


if __name__ == "__main__":
    main()
