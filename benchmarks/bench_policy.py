"""Cost of a modulated control step and of a batched rollout, 2D scene with 4-8 obstacles.

Single state (B = 1): one call ``policy(x)`` = network direction + every obstacle distance +
modulation, against the unmodulated policy and against a naive implementation (coal
``signed_distance`` per obstacle in a Python loop, then the same product of modulations in
NumPy per obstacle), all in the same run. Batched: a rollout of N starts × T steps (default
10⁴ × 500) with ``record=False`` and ``record=True``, against the unmodulated rollout (which
still queries every obstacle distance for its collision bookkeeping). Targets: ≤ 100 µs per
single-state step; ≤ 30 s for 10⁴ × 500 on 2 cores.

The policy is a randomly initialised 2D :class:`lyapunov_policy.learning.lyapunov.LyapunovPolicy`
when
that module imports (Table A1 widths), else :class:`AttractorPolicy`; the table says which.

    python benchmarks/bench_policy.py [--obstacles 6] [--starts 10000] [--steps 500] [--quick]
"""

from __future__ import annotations

import argparse
import platform
import time
from typing import Any

import numpy as np

from lyapunov_policy.avoidance.modulation import ModulatedPolicy, avoid, clearance_kernel
from lyapunov_policy.evaluation.rollout import rollout
from lyapunov_policy.policy import AttractorPolicy, Policy, SpeedProfile
from lyapunov_policy.scene.geometry import TranslationalClearance, signed_distance
from lyapunov_policy.scene.scene import Scene, parse_scene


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


def make_policy(scene: Scene, attractor: bool = False) -> tuple[Policy, str]:
    speed = SpeedProfile.for_scene(scene.velocity_limit, scene.scale)
    if attractor:
        return AttractorPolicy(scene.goal, speed), "AttractorPolicy"
    try:
        import torch

        from lyapunov_policy.learning.lyapunov import LyapunovNet, LyapunovPolicy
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
            if un < 0:  # moving away: M_j = I
                u = (1.0 + g) * u + (1.0 - g - 1.0 - g) * un * n
            speed = max(speed, float(np.linalg.norm(u)))
        scale = 1.0
        for c, g in zip(contacts, inv, strict=True):
            un = float(u @ c.normal)
            if c.distance >= 0 and un < -(1.0 - g) * speed:
                scale = min(scale, (1.0 - g) * speed / -un)
        u = u * scale
        return u / max(1.0, float(np.max(np.abs(u) / self.scene.velocity_limit)))


class Timed(Policy):
    """Wraps a policy and accumulates the wall time spent in its kernels (s)."""

    kind = ""

    def __init__(self, inner: Policy) -> None:
        self.inner, self.goal, self.seconds = inner, inner.goal, 0.0

    def batch_velocity(self, x: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        v = self.inner.batch_velocity(x)
        self.seconds += time.perf_counter() - t0
        return v

    def batch_value(self, x: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        v = self.inner.batch_value(x)
        self.seconds += time.perf_counter() - t0
        return v


def per_call_us(fn: Any, xs: np.ndarray, repeat: int) -> tuple[float, float]:
    """Best-of-``repeat`` mean µs per call of fn(x) over the positions xs (N, d): wall-clock
    and process CPU time (the latter is robust to other jobs on a shared machine)."""
    best, best_cpu = np.inf, np.inf
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        for x in xs:
            fn(x)
        best = min(best, (time.perf_counter() - t0) / len(xs))
        best_cpu = min(best_cpu, (time.process_time() - c0) / len(xs))
    return best * 1e6, best_cpu * 1e6


def free_starts(scene: Scene, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = np.empty((0, 2))
    while len(out) < n:
        x = rng.uniform(scene.lower, scene.upper, (2 * n, 2))
        out = np.vstack([out, x[scene.is_free(x)]])
    return out[:n]


def timed_rollout(policy: Policy, scene: Scene, starts: np.ndarray, **kw: Any) -> dict[str, Any]:
    """One rollout; wall and CPU seconds, the share spent in the wrapped policy's kernels."""
    inner = policy.policy if isinstance(policy, ModulatedPolicy) else policy
    assert isinstance(inner, Timed)
    inner.seconds = 0.0
    t0, c0 = time.perf_counter(), time.process_time()
    r = rollout(policy, scene, starts, **kw)
    wall = time.perf_counter() - t0
    return {
        "wall": wall,
        "cpu": time.process_time() - c0,
        "policy": inner.seconds,
        "summary": r.summary(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--obstacles", type=int, nargs="+", default=[4, 8], help="single-state runs")
    ap.add_argument("--rollout-obstacles", type=int, nargs="+", default=[6])
    ap.add_argument("--starts", type=int, default=10_000)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--calls", type=int, default=2000, help="single-state calls per timing")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--basis", default="reference", choices=("normal", "reference"))
    ap.add_argument(
        "--attractor", action="store_true", help="use AttractorPolicy even if lyapunov imports"
    )
    ap.add_argument("--show", default=None, help="save a picture of the bench scene here (PNG)")
    ap.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    args = ap.parse_args()
    if args.quick:
        args.starts, args.steps, args.calls, args.repeat = 1000, 100, 300, 1

    print(f"# bench_policy  {platform.node()}  {platform.processor() or platform.machine()}")
    print(f"# {time.strftime('%Y-%m-%d %H:%M')}, numpy {np.__version__}, basis {args.basis}")
    single = []
    for n_obs in args.obstacles:
        scene = bench_scene(n_obs)
        policy, label = make_policy(scene, args.attractor)
        mod = avoid(policy, scene, basis=args.basis)
        naive = NaiveModulated(policy, scene)
        xs = free_starts(scene, args.calls, seed=1)
        if args.basis == "normal":  # the naive reference computes the same velocities
            err = max(float(np.abs(naive(x) - mod(x)).max()) for x in xs[:200])
            # coal's GJK/EPA stops at its tolerance (~1e-6 m); the NumPy kernel is exact
            assert err < 1e-3, f"naive and fast modulation differ by {err} m/s"
            print(f"# {n_obs} obstacles: naive vs fast velocity, max difference {err:.1e} m/s")
        print(f"# {n_obs} obstacles: policy {label}")
        big = free_starts(scene, 10_000, seed=3)
        # the general 3D-capable kernel against the scene's own (the planar one in 2D)
        clearance = TranslationalClearance(scene.robot, scene.obstacle_hulls)
        planar = clearance_kernel(scene)
        dist = []
        for fn in (clearance, planar):
            t0 = time.perf_counter()
            for _ in range(args.repeat):
                fn(big)
            dist.append((time.perf_counter() - t0) / args.repeat / len(big) * 1e6)
        single.append(
            {
                "n": n_obs,
                "plain": per_call_us(policy, xs, args.repeat),
                "mod": per_call_us(mod, xs, args.repeat),
                "naive": per_call_us(naive, xs, max(1, args.repeat - 1)),
                "dist": dist,
            }
        )
        if args.show:
            from lyapunov_policy.plotting.field import plot_field
            from lyapunov_policy.plotting.scene import new_figure, save_figure

            fig, ax = new_figure(scene)
            plot_field(policy, scene, ax=ax, avoid=True, basis=args.basis, resolution=80)
            save_figure(fig, args.show.replace(".png", f"_{n_obs}.png"))

    runs = []
    for n_obs in args.rollout_obstacles:
        scene = bench_scene(n_obs)
        starts = free_starts(scene, args.starts, seed=2)
        kw: dict[str, Any] = {"steps": args.steps, "record": False}
        network, label = make_policy(scene, args.attractor)
        candidates = [(label, network)]
        if not isinstance(network, AttractorPolicy):
            candidates.append(("AttractorPolicy", make_policy(scene, True)[0]))
        for name, inner in candidates:
            timed = Timed(inner)
            mod = avoid(timed, scene, basis=args.basis)
            row = {
                "n": n_obs,
                "policy": name.split(" (")[0],
                "plain": timed_rollout(timed, scene, starts, **kw),
                "mod": timed_rollout(mod, scene, starts, **kw),
                "mod_novalue": timed_rollout(mod, scene, starts, **kw, track_value=False),
            }
            if name == "AttractorPolicy":
                row["mod_record"] = timed_rollout(mod, scene, starts, steps=args.steps)
            runs.append(row)
            print(f"# rollouts, {n_obs} obstacles, {name}: done")

    print()
    print("## single state (B = 1): µs per control step, wall (CPU)")
    print(
        "| obstacles | unmodulated | modulated | naive coal loop | mod / unmod | naive / mod "
        "| batched distances µs/state: TranslationalClearance / PlanarClearance |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in single:
        (pw, pc), (mw, mc), (nw, nc), (dt_, dp) = r["plain"], r["mod"], r["naive"], r["dist"]
        print(
            f"| {r['n']} | {pw:.1f} ({pc:.1f}) | {mw:.1f} ({mc:.1f}) | {nw:.1f} ({nc:.1f}) "
            f"| {mw / pw:.2f} | {nw / mw:.1f} | {dt_:.2f} / {dp:.2f} ({dt_ / dp:.1f}×) |"
        )
    print()
    print(f"## rollout of {args.starts} starts × {args.steps} steps, s wall (CPU; in the policy)")
    print(
        "| obstacles | policy | unmodulated | modulated | modulated, no V | modulated, record "
        "| mod / unmod | reached / collided / stuck: unmod → mod |"
    )
    print("|---|---|---|---|---|---|---|---|")

    def cell(t: dict[str, Any] | None) -> str:
        if t is None:
            return "–"
        return f"{t['wall']:.1f} ({t['cpu']:.1f}; {t['policy']:.1f})"

    for r in runs:
        sp, sm = r["plain"]["summary"], r["mod"]["summary"]
        print(
            f"| {r['n']} | {r['policy']} | {cell(r['plain'])} | {cell(r['mod'])} "
            f"| {cell(r['mod_novalue'])} | {cell(r.get('mod_record'))} "
            f"| {r['mod']['wall'] / r['plain']['wall']:.2f} "
            f"| {sp['reached']} / {sp['collided']} / {sp['stuck']} → "
            f"{sm['reached']} / {sm['collided']} / {sm['stuck']} |"
        )


if __name__ == "__main__":
    main()
