"""Inference speed of the Lyapunov policy: hand-written NumPy kernels vs plain torch autograd.

Targets (issue 4): one state (direction and V) in <= 50 µs for the 2D network (1 kHz control
loop with obstacles), and >= 10⁶ states/s batched for field plots. Both are measured against
plain torch autograd (V = net(x); ∇V = autograd.grad) in the same run, and printed as a table
with ratios.

    python benchmarks/bench_inference.py [--model model.lp] [--batch 200000] [--quick]

Without ``--model`` a freshly initialised 2D network of the paper's size (128, 128, 128) is
timed (the cost does not depend on the weights).
"""

from __future__ import annotations

import argparse
import itertools
import os
import platform
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch

from lyapunov_policy import load_policy
from lyapunov_policy.learning.lyapunov import LyapunovNet, LyapunovPolicy
from lyapunov_policy.policy import SpeedProfile


def per_call_us(fn: Callable[[], object], calls: int, repeats: int = 5) -> float:
    """Median over ``repeats`` of the mean time of one call, µs."""
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(calls):
            fn()
        times.append((time.perf_counter() - t) / calls * 1e6)
    return statistics.median(times)


def throughput(fn: Callable[[], object], n_states: int, repeats: int = 3) -> float:
    """Best states/s over ``repeats`` runs of ``fn`` (which evaluates ``n_states`` states)."""
    fn()
    best = 0.0
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = max(best, n_states / (time.perf_counter() - t))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", help="a saved Lyapunov policy (.lp); default: a fresh 2D network")
    ap.add_argument("--batch", type=int, default=200_000, help="states in the batched runs")
    ap.add_argument("--quick", action="store_true", help="fewer calls (a smoke run)")
    args = ap.parse_args()

    if args.model:
        loaded = load_policy(args.model)
        if not isinstance(loaded, LyapunovPolicy):
            raise SystemExit(f"{args.model} is a {loaded.kind!r} policy, not a Lyapunov one")
        policy = loaded
    else:
        torch.manual_seed(0)
        policy = LyapunovPolicy(LyapunovNet([0.9, 0.1], 1.0), SpeedProfile(0.5, 0.05))
    d = policy.dimension
    rng = np.random.default_rng(0)
    x1 = policy.goal + rng.uniform(-0.5, 0.5, size=d) * policy.scale
    xb = policy.goal + rng.uniform(-0.5, 0.5, size=(args.batch, d)) * policy.scale
    calls = 500 if args.quick else 5000

    # -- plain torch autograd baselines ---------------------------------------------------------
    net64 = policy.net  # float64, eval mode
    net32 = LyapunovNet(policy.goal, policy.scale, policy.net.hidden, dtype=torch.float32)
    net32.load_arrays(policy.net.arrays())
    net32.requires_grad_(False)

    def autograd_single() -> tuple[np.ndarray, float]:
        x = torch.tensor(x1[None, :], requires_grad=True)
        v = net64(x)
        (g,) = torch.autograd.grad(v.sum(), x)
        g = g[0]
        return (-g / torch.linalg.vector_norm(g)).numpy(), float(v.detach())

    def autograd_batch() -> None:
        for i in range(0, len(xb), 65536):
            x = torch.tensor(xb[i : i + 65536], dtype=torch.float32, requires_grad=True)
            v = net32(x)
            torch.autograd.grad(v.sum(), x)

    # Same results as the NumPy kernels (checked, so that the timings compare like with like).
    d_ref, v_ref = autograd_single()
    d_np, v_np = policy.query(x1)
    assert np.allclose(d_ref, d_np, atol=1e-10) and abs(v_ref - v_np) < 1e-10

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # one state: intra-op threads only add synchronisation
    autograd_us = per_call_us(autograd_single, max(calls // 5, 50))
    torch.set_num_threads(threads)
    single = {
        "torch autograd (float64, 1 thread)": autograd_us,
        "NumPy query(x): direction + V": per_call_us(lambda: policy.query(x1), calls),
        "policy(x): velocity, (d,) in": per_call_us(lambda: policy(x1), calls),
        "policy.value(x)": per_call_us(lambda: policy.value(x1), calls),
    }
    n = len(xb)
    batch = {
        f"torch autograd (float32, {threads} threads)": throughput(autograd_batch, n),
        "NumPy V+∇V float64": throughput(lambda: policy.value_and_gradient(xb), n),
        "NumPy V+∇V float32": throughput(
            lambda: policy.value_and_gradient(xb, precision="float32"), n
        ),
        "policy(x) velocities (float64)": throughput(lambda: policy(xb), n),
        "NumPy V only float64": throughput(lambda: policy.value(xb), n),
    }

    # -- the FLOP floor: NumPy's matmul rate on the network's own hidden sizes ---------------------
    widths = [d, *policy.hidden]
    macs = sum(a * b for a, b in itertools.pairwise(widths)) + widths[-1]  # forward (+ output)
    macs += sum(a * b for a, b in itertools.pairwise(widths))  # backward (input gradient)
    flop_per_state = 2 * macs
    h = policy.hidden[0]
    a32 = np.random.default_rng(1).standard_normal((4096, h)).astype(np.float32)
    w32 = np.random.default_rng(2).standard_normal((h, h)).astype(np.float32)
    o32 = np.empty_like(a32)
    gflops = (
        throughput(lambda: [np.matmul(a32, w32, out=o32) for _ in range(50)], 50)
        * (2 * 4096 * h * h)
        / 1e9
    )
    floor = gflops * 1e9 / flop_per_state  # states/s if every FLOP ran at the matmul rate
    fast_rate = None
    try:
        from lyapunov_policy.deploy.fast import FastLyapunov

        fast = FastLyapunov(policy, "float32")
        fast_rate = throughput(lambda: fast.value_and_gradient(xb), n)
        batch["compiled V+∇V float32 (deploy.fast.FastLyapunov)"] = fast_rate
    except ImportError:
        pass

    print(
        f"# bench_inference: {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} CPUs, torch {torch.__version__} ({torch.get_num_threads()} threads), "
        f"numpy {np.__version__}; network {d}D hidden {policy.net.hidden}; "
        f"{time.strftime('%Y-%m-%d %H:%M')}"
    )
    base = single["torch autograd (float64, 1 thread)"]
    print("\n| single state | µs per call | speed-up vs autograd | target |")
    print("|---|---:|---:|---|")
    for name, us in single.items():
        target = "<= 50 µs" if "query" in name else ""
        print(f"| {name} | {us:.1f} | {base / us:.1f}x | {target} |")
    base_b = batch[f"torch autograd (float32, {threads} threads)"]
    print(f"\n| batched ({n} states) | states/s | speed-up vs autograd | target |")
    print("|---|---:|---:|---|")
    for name, rate in batch.items():
        target = ">= 1e6 /s" if "V+∇V" in name else ""
        print(f"| {name} | {rate:.3g} | {rate / base_b:.1f}x | {target} |")
    print(
        f"\n| FLOP floor | value |\n|---|---:|\n| NumPy float32 matmul ({4096}x{h} @ {h}x{h}) "
        f"| {gflops:.1f} GFLOP/s |\n| FLOP per state (fwd + bwd MACs x 2) | {flop_per_state} |"
        f"\n| floor | {floor:.3g} states/s |"
    )
    f32 = batch["NumPy V+∇V float32"]
    print(f"| NumPy V+∇V float32 | {f32 / floor:.0%} of the floor |")
    if fast_rate is not None:
        print(f"| compiled V+∇V float32 | {fast_rate / floor:.0%} of the floor (target >= 70%) |")


if __name__ == "__main__":
    main()
