"""Cost of a modulated control step and of a batched rollout, 2D scene with 4-8 obstacles.

Single state (B = 1): one call ``policy(x)`` = network direction + every obstacle distance +
modulation, against the unmodulated policy and against a naive implementation (coal
``signed_distance`` per obstacle in a Python loop, then the same product of modulations in
NumPy per obstacle), all in the same run. Batched: a rollout of N starts × T steps (default
10⁴ × 500) with ``record=False`` and ``record=True``, against the unmodulated rollout (which
still queries every obstacle distance for its collision bookkeeping). Targets: ≤ 100 µs per
single-state step; ≤ 30 s for 10⁴ × 500 on 2 cores.

The policy is a randomly initialised 2D :class:`lyapunov_policy.lyapunov.LyapunovPolicy` when
that module imports (Table A1 widths), else :class:`AttractorPolicy`; the table says which.

    python benchmarks/bench_policy.py [--obstacles 6] [--starts 10000] [--steps 500] [--quick]
"""

from __future__ import annotations

import argparse
import platform
import time
from typing import Any

import numpy as np

from lyapunov_policy.geometry import signed_distance
from lyapunov_policy.modulation import avoid
from lyapunov_policy.policy import AttractorPolicy, Policy, SpeedProfile
from lyapunov_policy.rollout import rollout
from lyapunov_policy.scene import Scene, parse_scene


def bench_scene(n_obstacles: int) -> Scene:
    """A unit-square scene with ``n_obstacles`` convex obstacles (boxes, a triangle, hexagons)
    spread over a grid, goal bottom right."""
    rng = np.random.default_rng(n_obstacles)
    lines = [
        'name = "bench"',
        "dimension = 2",
        "goal = [0.92, 0.08]",
        "lower = [0.0, 0.0]",
        "upper = [1.0, 1.0]",
        "velocity_limit = [0.5, 0.5]",
        "safety_distance = 0.02",
        "[robot]",
        "vertices = [[-0.03, -0.03], [0.03, -0.03], [0.03, 0.03], [-0.03, 0.03]]",
    ]
    cols = int(np.ceil(np.sqrt(n_obstacles)))
    for j in range(n_obstacles):
        cx = 0.2 + 0.6 * (j % cols) / max(cols - 1, 1)
        cy = 0.25 + 0.55 * (j // cols) / max((n_obstacles - 1) // cols, 1)
        sides = (4, 3, 6)[j % 3]
        if sides == 4:
            angle = rng.uniform(0, np.pi)
            w, h = rng.uniform(0.06, 0.18, 2)
            lines.append(f'[[obstacles]]\nname = "o{j}"')
            lines.append(f"box = {{ center = [{cx}, {cy}], size = [{w}, {h}], angle = {angle} }}")
        else:
            t = np.linspace(0, 2 * np.pi, sides, endpoint=False) + rng.uniform(0, 1)
            pts = np.column_stack([cx + 0.08 * np.cos(t), cy + 0.08 * np.sin(t)])
            verts = ", ".join(f"[{a:.6f}, {b:.6f}]" for a, b in pts)
            lines.append(f'[[obstacles]]\nname = "o{j}"\nvertices = [{verts}]')
    return parse_scene("\n".join(lines), where="<bench>")


def make_policy(scene: Scene) -> tuple[Policy, str]:
    speed = SpeedProfile.for_scene(scene.velocity_limit, scene.scale)
    try:
        import torch

        from lyapunov_policy.lyapunov import LyapunovNet, LyapunovPolicy
    except ImportError:
        return AttractorPolicy(scene.goal, speed), "AttractorPolicy"
    torch.manual_seed(0)
    net = LyapunovNet(scene.goal, scene.scale)
    return LyapunovPolicy(net, speed), f"LyapunovPolicy (random init, hidden {net.hidden})"


class NaiveModulated:
    """Reference: coal per obstacle in a Python loop, the same ordered product in NumPy."""

    def __init__(self, policy: Policy, scene: Scene) -> None:
        self.policy, self.scene = policy, scene
        self.refs = [o.hull.world_reference for o in scene.obstacles]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        u = self.policy(x)
        placed = self.scene.robot.at(x)
        contacts = [signed_distance(placed, o.hull) for o in self.scene.obstacles]
        inv = []
        for c, ref in zip(contacts, self.refs, strict=True):
            rho = float(np.linalg.norm(x - ref))
            inv.append(min(max((rho - c.distance) / max(rho, 1e-12), 0.0), 100.0))
        order = np.argsort([c.distance for c in contacts], kind="stable")
        speed = float(np.linalg.norm(u))
        for j in order[::-1]:
            n, g = contacts[j].normal, inv[j]
            un = float(u @ n)
            lam_r = 1.0 if un >= 0 else 1.0 - g
            u = (1.0 + g) * u + (lam_r - 1.0 - g) * un * n
            speed = max(speed, float(np.linalg.norm(u)))
        scale = 1.0
        for c, g in zip(contacts, inv, strict=True):
            un = float(u @ c.normal)
            if c.distance >= 0 and un < -(1.0 - g) * speed:
                scale = min(scale, (1.0 - g) * speed / -un)
        u = u * scale
        return u / max(1.0, float(np.max(np.abs(u) / self.scene.velocity_limit)))


def per_call_us(fn: Any, xs: np.ndarray, repeat: int) -> float:
    """Best-of-``repeat`` mean µs per call of fn(x) over the positions xs (N, d)."""
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for x in xs:
            fn(x)
        best = min(best, (time.perf_counter() - t0) / len(xs))
    return best * 1e6


def free_starts(scene: Scene, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = np.empty((0, 2))
    while len(out) < n:
        x = rng.uniform(scene.lower, scene.upper, (2 * n, 2))
        out = np.vstack([out, x[scene.is_free(x)]])
    return out[:n]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--obstacles", type=int, nargs="+", default=[4, 8])
    ap.add_argument("--starts", type=int, default=10_000)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--calls", type=int, default=2000, help="single-state calls per timing")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--basis", default="normal", choices=("normal", "reference"))
    ap.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    args = ap.parse_args()
    if args.quick:
        args.starts, args.steps, args.calls, args.repeat = 1000, 100, 300, 1

    print(f"# bench_policy  {platform.node()}  {platform.processor() or platform.machine()}")
    print(f"# {time.strftime('%Y-%m-%d %H:%M')}, numpy {np.__version__}, basis {args.basis}")
    rows = []
    for n_obs in args.obstacles:
        scene = bench_scene(n_obs)
        policy, label = make_policy(scene)
        mod = avoid(policy, scene, basis=args.basis)
        naive = NaiveModulated(policy, scene)
        xs = free_starts(scene, args.calls, seed=1)
        # the naive reference computes the same velocities (normal basis)
        if args.basis == "normal":
            err = max(float(np.abs(naive(x) - mod(x)).max()) for x in xs[:200])
            # coal's GJK/EPA stops at its tolerance (~1e-6 m); the batched kernel is exact
            assert err < 1e-3, f"naive and fast modulation differ by {err} m/s"
            print(f"# {n_obs} obstacles: naive vs fast velocity, max difference {err:.1e} m/s")
        us_plain = per_call_us(policy, xs, args.repeat)
        us_mod = per_call_us(mod, xs, args.repeat)
        us_naive = per_call_us(naive, xs, max(1, args.repeat - 1))

        starts = free_starts(scene, args.starts, seed=2)
        t0 = time.perf_counter()
        r_plain = rollout(policy, scene, starts, steps=args.steps, record=False)
        t_plain = time.perf_counter() - t0
        t0 = time.perf_counter()
        r_mod = rollout(mod, scene, starts, steps=args.steps, record=False)
        t_mod = time.perf_counter() - t0
        t0 = time.perf_counter()
        rollout(mod, scene, starts, steps=args.steps, record=True)
        t_rec = time.perf_counter() - t0
        s_plain, s_mod = r_plain.summary(), r_mod.summary()
        rows.append((n_obs, us_plain, us_mod, us_naive, t_plain, t_mod, t_rec, s_plain, s_mod))
        print(f"# {n_obs} obstacles: policy {label}")

    print()
    print("## single state (B = 1), µs per control step")
    print("| obstacles | unmodulated | modulated | naive coal loop | mod / unmod | naive / mod |")
    print("|---|---|---|---|---|---|")
    for n_obs, up, um, un, *_ in rows:
        print(f"| {n_obs} | {up:.1f} | {um:.1f} | {un:.1f} | {um / up:.2f} | {un / um:.1f} |")
    print()
    print(f"## rollout of {args.starts} starts × {args.steps} steps (dt = scene's), s")
    print(
        "| obstacles | unmodulated | modulated | modulated, record=True | mod / unmod "
        "| reached / collided / stuck (unmod) | reached / collided / stuck (mod) |"
    )
    print("|---|---|---|---|---|---|---|")
    for n_obs, _, _, _, tp, tm, tr, sp, sm in rows:
        print(
            f"| {n_obs} | {tp:.2f} | {tm:.2f} | {tr:.2f} | {tm / tp:.2f} "
            f"| {sp['reached']} / {sp['collided']} / {sp['stuck']} "
            f"| {sm['reached']} / {sm['collided']} / {sm['stuck']} |"
        )


if __name__ == "__main__":
    main()
