"""``run``: drive a robot (simulated or a real Meca500) with a policy file, supervised."""

from __future__ import annotations

import argparse
from typing import Any

from lyapunov_policy.cli._conventions import explain, scene_help, summarize
from lyapunov_policy.cli._outputs import check_outputs
from lyapunov_policy.cli._types import finite_positive_float
from lyapunov_policy.cli._types import non_negative_float as _non_negative_float
from lyapunov_policy.errors import ModelFileError, SettingsError

ROBOTS = ("mujoco", "pybullet", "meca500")
#: Fastest control rate, Hz, and longest run, s, the CLI accepts.
MAX_RATE = 10_000.0
MAX_DURATION = 1e6


def register(sub: Any) -> None:
    p = sub.add_parser(
        "run",
        help="run a 3D policy on a robot at a fixed rate under the safety supervisor "
        "(docs/robot.md)",
    )
    p.add_argument("model", help="policy file (.lp)")
    p.add_argument("--scene", default="shelf", help=scene_help() + " (default shelf)")
    p.add_argument("--robot", choices=ROBOTS, default="mujoco", help="back end (default mujoco)")
    p.add_argument(
        "--address", default="192.168.0.100", help="meca500: the robot's IP (or IP:port)"
    )
    p.add_argument(
        "--rate", type=finite_positive_float(MAX_RATE), default=100.0, help="control rate, Hz"
    )
    p.add_argument(
        "--duration", type=finite_positive_float(MAX_DURATION), default=30.0, help="at most, s"
    )
    p.add_argument("--dry-run", action="store_true", help="connect to nothing; log the commands")
    p.add_argument("--log", default=None, help="per-cycle log (.npz; .csv writes both)")
    p.add_argument(
        "--start",
        default=None,
        help="start: six joints q1,...,q6 (rad) or a payload position x,y,z (m); "
        "default the robot's rest (simulators, dry run) or where the robot is",
    )
    p.add_argument("--avoid", action="store_true", help="modulate the policy around the scene")
    p.add_argument(
        "--stop-distance", type=_non_negative_float, default=None, help="supervisor stop, m"
    )
    p.add_argument("--no-home", action="store_true", help="meca500: refuse an unhomed robot")
    p.add_argument("--reset-error", action="store_true", help="meca500: reset an error first")
    p.set_defaults(func=_cmd_run)


def _start(text: str | None, model: Any) -> Any:
    import numpy as np

    from lyapunov_policy.arm.ik import IKSettings, solve_ik

    if text is None:
        return None
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise SettingsError(
            f"--start: expected numbers separated by commas, got {text!r}"
        ) from None
    if len(values) == model.n_joints:
        return values
    if len(values) == 3:
        ik = solve_ik(model, values[None], settings=IKSettings(free_yaw=False))
        if not ik.success[0]:
            raise SettingsError(f"--start {text}: the arm does not reach it")
        return ik.q[0]
    raise SettingsError(f"--start: give {model.n_joints} joints or 3 coordinates, got {text!r}")


def _cmd_run(args: argparse.Namespace) -> int:
    from lyapunov_policy.arm.meca500 import meca500
    from lyapunov_policy.avoidance.modulation import ModulatedPolicy, avoid
    from lyapunov_policy.control.loop import run_policy
    from lyapunov_policy.control.supervisor import SupervisorSettings
    from lyapunov_policy.policy import load_policy
    from lyapunov_policy.scene.scene import load_scene

    check_outputs([("--log", args.log, "file")], [args.model, args.scene])
    policy = load_policy(args.model)
    scene = load_scene(args.scene)
    if policy.dimension != scene.dimension or scene.dimension != 3:
        raise ModelFileError(
            f"{args.model}: a {policy.dimension}D policy cannot run on the "
            f"{scene.dimension}D scene {scene.name!r} (run drives a 3D payload)"
        )
    if isinstance(policy, ModulatedPolicy) and policy.scene.name != scene.name:
        raise ModelFileError(
            f"{args.model}: modulated for scene {policy.scene.name!r}, not {scene.name!r}"
        )
    if args.avoid:
        policy = avoid(policy, scene)
    model = meca500()
    start = _start(args.start, model)
    sup = SupervisorSettings().replace(stop_distance=args.stop_distance)
    robot = _robot(args, model, scene, start)
    with robot:
        res = run_policy(
            policy, scene, robot, rate_hz=args.rate, duration_s=args.duration,
            dry_run=args.dry_run, log_path=args.log, supervisor=sup, start=start,
        )  # fmt: skip
    s = res.summary()
    j = s["jitter_s"]
    print(
        f"run {scene.name!r} on {'dry run' if res.dry_run else args.robot}: "
        f"{explain('run', s['status'])} after "
        f"{s['cycles']} cycles ({s['duration_s']:.3f} s), {s['final_distance_m']:.4g} m to the goal"
    )
    print(
        f"  min clearance {s['min_clearance_m']:.4g} m, contacts {s['contacts']}, missed "
        f"deadlines {s['missed_deadlines']}, jitter p50/p99/max {j['p50'] * 1e6:.0f}/"
        f"{j['p99'] * 1e6:.0f}/{j['max'] * 1e6:.0f} µs"
    )
    if args.log:
        print(f"  wrote {args.log}")
    summarize(args, {"scene": scene.name, "robot": args.robot, "log": args.log, **s})
    if res.stop is not None:
        from lyapunov_policy.control.robot import RobotBackendError

        raise RobotBackendError(f"stopped ({res.stop.reason.value}): {res.stop.message}")
    return 0


def _robot(args: argparse.Namespace, model: Any, scene: Any, start: Any) -> Any:
    from lyapunov_policy.control.robot import DryRunRobot

    if args.dry_run:
        return DryRunRobot(model, start)
    if args.robot == "mujoco":
        from lyapunov_policy.control.mujoco_robot import MujocoRobot

        return MujocoRobot(model, scene, start=start)
    if args.robot == "pybullet":
        from lyapunov_policy.control.pybullet_robot import PybulletRobot

        return PybulletRobot(model, scene, start=start)
    from lyapunov_policy.control.meca500 import Meca500Robot

    if start is not None:
        raise SettingsError("--start does not apply to a real Meca500: it starts where it is")
    return Meca500Robot(model, args.address, home=not args.no_home, reset_error=args.reset_error)
