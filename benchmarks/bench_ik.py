"""IK back ends (issue 19 item 4): the builtin damped least squares against mink (MuJoCo) and
pink (Pinocchio) QP IK, on the Meca500 (the shelf arm, free yaw) and the Franka Panda
(panda-shelf, 7 joints, full orientation), measured in the same run.

* reach: ``--targets`` random reachable targets, each the payload pose of a random joint
  configuration within the limits (the held orientation is that configuration's, its tilt for
  the Meca500's free yaw), solved from a random seed within the limits with the same budget
  (100 iterations of at most 0.2 rad); success = within 1 mm and 0.01 rad. Columns: success,
  median / p90 final position error, median iterations, time per solve p50/p99/max.
* track: the payload follows a path one control period (dt = 10 ms) at a time with
  :meth:`IKBackend.step` (the tracker's step: via point -> joints within limits and speeds):
  a 4 cm circle around the rest position at the scene's speed and at 3× it, and the straight
  line from the rest position to the scene's goal at the scene's speed. Columns: max / mean
  ‖payload − path‖, the largest joint speed over its limit (≤ 1: respected), the largest
  joint-limit overrun (rad), time per step p50/p99/max (one configuration).
* batch: the tracker steps all runs at once: µs per run-step for 64 configurations.
* guard: the Meca500's payload driven with the attractor at the shelf goal (straight through
  the top board), its links kept off by the LinkGuard (the tracker on builtin or mink steps)
  or by mink's collision limit in the QP: runs reached / with a link touching (clearance
  <= 0), the smallest link clearance (coal), wall time.

Ratios are against the builtin in the same run; times are wall-clock (p50/p99/max) and CPU
(process time, p50: what the ratios use, as it holds up on a loaded machine); tracking errors
under 1 µm count as 1 µm in the ratios. ``python benchmarks/bench_ik.py [--targets 200]``
"""

from __future__ import annotations

import argparse
import copy
import datetime
import importlib.metadata
import os
import platform
import time
from collections.abc import Callable

import numpy as np

from lyapunov_policy import load_scene
from lyapunov_policy.arm.from_scene import robot_from_scene
from lyapunov_policy.arm.ik_backends import IK_BACKENDS, ik_backend
from lyapunov_policy.arm.meca500 import meca500
from lyapunov_policy.arm.robot import FloatArray, RobotModel

DT = 0.01  # s, the scenes' control period
TOL, OTOL = 1e-3, 1e-2  # success: m, rad
ERR_FLOOR = 1e-6  # m: tracking errors below it count as it in the ratios


def _pct(t: list[float]) -> str:
    a = np.asarray(t) * 1e6
    return f"{np.median(a):.0f}/{np.percentile(a, 99):.0f}/{a.max():.0f}"


def reach(robot: RobotModel, n: int, seed: int) -> dict[str, dict[str, float | str]]:
    """Success, final error, iterations and solve times of every back end on n targets."""
    rng = np.random.default_rng(seed)
    qt = rng.uniform(robot.lower, robot.upper, (n, robot.n_joints))
    qs = rng.uniform(robot.lower, robot.upper, (n, robot.n_joints))
    rows: dict[str, dict[str, list[float]]] = {
        b: {"ok": [], "err": [], "it": [], "t": [], "cpu": []} for b in IK_BACKENDS
    }
    for k in range(n):
        posed = copy.copy(robot)  # the same arm holding this target's orientation
        posed.payload_rotation = robot.flange(qt[k])[:3, :3]
        x = posed.payload_position(qt[k])
        for b in IK_BACKENDS:
            be = ik_backend(b, posed)
            t0, c0 = time.perf_counter(), time.process_time()
            r = be.solve(x, qs[k], tolerance=TOL, orientation_tolerance=OTOL)
            rows[b]["t"].append(time.perf_counter() - t0)
            rows[b]["cpu"].append(time.process_time() - c0)
            rows[b]["ok"].append(float(r.success[0]))
            rows[b]["err"].append(float(r.position_error[0]))
            rows[b]["it"].append(r.iterations)
    out: dict[str, dict[str, float | str]] = {}
    for b, r in rows.items():
        err = np.asarray(r["err"])
        out[b] = {
            "success": 100 * float(np.mean(r["ok"])),
            "err50": float(np.median(err)),
            "err90": float(np.percentile(err, 90)),
            "it": float(np.median(r["it"])),
            "t": _pct(r["t"]),
            "cpu50": float(np.median(r["cpu"])),
        }
    return out


def paths(
    robot: RobotModel, scene_name: str
) -> list[tuple[str, Callable[[float], FloatArray], int]]:
    """Task-space paths (name, t -> x(t) (3,) m, steps of DT): a 4 cm horizontal circle around
    the rest position at the scene's speed and at 3× it (one lap), the line from the rest
    position to the scene's goal at the scene's speed."""
    scene = load_scene(scene_name)
    speed = float(np.min(scene.velocity_limit))
    centre = robot.payload_position(robot.clip(robot.rest))
    radius = 0.04

    def circle(v: float) -> Callable[[float], FloatArray]:
        w = v / radius
        return lambda t: centre + radius * np.array([np.cos(w * t) - 1.0, np.sin(w * t), 0.0])

    a, b = centre, scene.goal
    length = float(np.linalg.norm(b - a))

    def line(t: float) -> FloatArray:
        return a + (b - a) * min(1.0, speed * t / length)

    lap = 2 * np.pi * radius / speed / DT
    return [
        (f"circle {speed:g} m/s", circle(speed), round(lap)),
        (f"circle {3 * speed:g} m/s", circle(3 * speed), round(lap / 3)),
        (f"line to goal {speed:g} m/s", line, round(length / speed / DT)),
    ]


def track(robot: RobotModel, scene_name: str) -> dict[str, dict[str, dict[str, float | str]]]:
    """Tracking error, limit respect and step time of every back end on each path."""
    start = ik_backend("builtin", robot)
    out: dict[str, dict[str, dict[str, float | str]]] = {}
    for name, path, steps in paths(robot, scene_name):
        q0 = start.solve(path(0.0)).q
        out[name] = {}
        for b in IK_BACKENDS:
            be = ik_backend(b, robot)
            q, errs, times, cpu, speed, over = q0.copy(), [], [], [], 0.0, 0.0
            for k in range(steps):
                x = path((k + 1) * DT)
                t0, c0 = time.perf_counter(), time.process_time()
                qn = be.step(q, x[None], DT)
                times.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
                speed = max(speed, float(np.max(np.abs(qn - q) / (robot.max_speed * DT))))
                over = max(over, float(np.max(np.maximum(robot.lower - qn, qn - robot.upper))))
                q = qn
                errs.append(float(np.linalg.norm(robot.payload_position(q)[0] - x)))
            out[name][b] = {
                "max": max(errs),
                "mean": float(np.mean(errs)),
                "speed": speed,
                "over": max(over, 0.0),
                "t": _pct(times),
                "cpu50": float(np.median(cpu)),
            }
    return out


def batch(robot: RobotModel, count: int = 64, reps: int = 5) -> dict[str, float]:
    """µs per run-step of one tracking step for ``count`` configurations at once."""
    rng = np.random.default_rng(1)
    q = robot.clip(robot.rest + rng.normal(0.0, 0.1, (count, robot.n_joints)))
    x = robot.payload_position(q) + rng.normal(0.0, 0.002, (count, 3))
    out = {}
    for b in IK_BACKENDS:
        be = ik_backend(b, robot)
        be.step(q, x, DT)
        c0 = time.process_time()
        for _ in range(reps):
            be.step(q, x, DT)
        out[b] = (time.process_time() - c0) / reps / count * 1e6
    return out


def guarded(starts: FloatArray, steps: int = 400) -> dict[str, dict[str, float]]:
    """The Meca500's payload driven with the attractor straight at the shelf goal (through the
    top board) from ``starts`` (B, 3): the tracker (track_batch) with the LinkGuard on the
    builtin or mink steps, and the same control law with mink's collision limit in the QP in
    place of the LinkGuard (no such tracker setting: the loop is here)."""
    from lyapunov_policy.arm.clearance import robot_clearance
    from lyapunov_policy.arm.ik import solve_ik
    from lyapunov_policy.arm.sim import MujocoSimulator, track_batch
    from lyapunov_policy.policy import AttractorPolicy, SpeedProfile

    scene, robot = load_scene("shelf"), meca500()
    sim = MujocoSimulator(robot, scene, width=64, height=48)
    policy = AttractorPolicy(scene.goal, SpeedProfile.for_scene(scene.velocity_limit, scene.scale))
    tol, out = scene.evaluation.tolerance, {}
    for label, ik in (("builtin + LinkGuard", "builtin"), ("mink + LinkGuard", "mink")):
        res = track_batch(sim, policy, starts, record=True, steps=steps, ik=ik)
        assert res.joints is not None
        gap = robot_clearance(robot, scene, res.joints.reshape(-1, robot.n_joints))[:, :-1]
        gap = gap.reshape(len(res.joints), len(starts), -1).min(axis=(0, 2))  # (B,) links, m
        out[label] = {"reached": int(res.reached.sum()), "collided": int((gap <= 0).sum()),
                      "gap": float(gap.min()), "wall": res.wall_time}  # fmt: skip
    t0 = time.perf_counter()
    be = ik_backend("mink", robot, scene=scene)
    q = solve_ik(robot, starts, free_yaw=False).q
    path, reached = [q.copy()], np.zeros(len(q), dtype=bool)
    for _ in range(steps):
        p = robot.payload_position(q)
        reached |= np.linalg.norm(p - scene.goal, axis=1) <= tol
        q = be.step(q, p + np.asarray(policy(p)) * DT, DT)
        path.append(q.copy())
    wall = time.perf_counter() - t0
    joints = np.concatenate(path)
    gap = robot_clearance(robot, scene, joints)[:, :-1].reshape(len(path), len(starts), -1)
    out["mink collision limit"] = {
        "reached": int(reached.sum()),
        "collided": int((gap.min(axis=(0, 2)) <= 0.0).sum()),
        "gap": float(gap.min()),
        "wall": wall,
    }
    sim.close()
    return out


def _versions() -> str:
    names = ("mink", "pin-pink", "mujoco", "pin", "qpsolvers", "daqp", "numpy")
    got = []
    for n in names:
        try:
            got.append(f"{n} {importlib.metadata.version(n)}")
        except importlib.metadata.PackageNotFoundError:
            got.append(f"{n} -")
    return ", ".join(got)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--targets", type=int, default=200, help="random targets per arm")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    print(
        f"bench_ik  {now}  {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs "
        f"(load average {load}), Python {platform.python_version()}\n{_versions()}\n"
    )
    arms = [("meca500", meca500(), "shelf")]
    panda_scene = load_scene("panda-shelf")
    arms.append(("panda", robot_from_scene(panda_scene), "panda-shelf"))
    for label, robot, scene_name in arms:
        r = reach(robot, args.targets, args.seed)
        print(f"### {label}: reach ({args.targets} random targets, 1 mm / 0.01 rad)\n")
        print("| backend | success % | err p50 m | err p90 m | iters p50 | solve µs p50/p99/max "
              "| CPU µs p50 | CPU × builtin |")  # fmt: skip
        print("|---|---|---|---|---|---|---|---|")
        base = float(r["builtin"]["cpu50"])
        for b, v in r.items():
            print(
                f"| {b} | {v['success']:.1f} | {v['err50']:.2e} | {v['err90']:.2e} | "
                f"{v['it']:.0f} | {v['t']} | {float(v['cpu50']) * 1e6:.0f} | "
                f"{float(v['cpu50']) / base:.2f} |"
            )
        print(f"\n### {label}: track (dt {DT * 1e3:g} ms, one configuration)\n")
        print("| path | backend | err max m | err mean m | speed/limit max | limit overrun rad "
              "| step µs p50/p99/max | CPU µs p50 | err × builtin | CPU × builtin |")  # fmt: skip
        print("|---|---|---|---|---|---|---|---|---|---|")
        for name, rows in track(robot, scene_name).items():
            e0, c0 = float(rows["builtin"]["max"]), float(rows["builtin"]["cpu50"])
            for b, v in rows.items():
                print(
                    f"| {name} | {b} | {v['max']:.2e} | {v['mean']:.2e} | {v['speed']:.3f} | "
                    f"{v['over']:.1e} | {v['t']} | {float(v['cpu50']) * 1e6:.0f} | "
                    f"{max(float(v['max']), ERR_FLOOR) / max(e0, ERR_FLOOR):.2f} | "
                    f"{float(v['cpu50']) / c0:.2f} |"
                )
        bt = batch(robot)
        cells = ", ".join(f"{b} {v:.0f} µs ({v / bt['builtin']:.1f}×)" for b, v in bt.items())
        print(f"\nbatch of 64: CPU per run-step {cells}\n")
    starts = np.array([[0.3, 0.0, 0.25], [0.25, 0.05, 0.25], [0.3, -0.06, 0.24], [0.2, 0.1, 0.2]])
    print(f"### meca500: links guarded, attractor at the shelf ({len(starts)} starts, 400 steps)\n")
    print("| case | reached | runs with a link touching | smallest link clearance m | wall s |")
    print("|---|---|---|---|---|")
    for label, v in guarded(starts).items():
        print(f"| {label} | {v['reached']} | {v['collided']} | {v['gap']:.4f} | {v['wall']:.1f} |")


if __name__ == "__main__":
    main()
