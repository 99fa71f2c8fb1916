"""``rollout`` (batched rollouts of a policy file) and ``plot-field`` (the vector-field figure)."""

from __future__ import annotations

import argparse
from typing import Any, Literal

from lyapunov_policy.cli._conventions import (
    add_avoidance_arguments,
    modulation_given,
    modulation_overrides,
    scene_help,
    summarize,
)
from lyapunov_policy.cli._outputs import check_outputs
from lyapunov_policy.cli._types import MAX_RESOLUTION, bounded_float, bounded_int
from lyapunov_policy.cli._types import dt as _dt
from lyapunov_policy.cli._types import positive as _positive
from lyapunov_policy.cli._types import steps as _steps
from lyapunov_policy.errors import ModelFileError

#: The two start sets of ``rollout --starts``, in words.
STARTS = {
    "grid": "valid cells of the demonstration grid",
    "dense": "valid cells of the dense evaluation grid",
}
#: Exit code of ``rollout`` and ``evaluate`` when some run collided or did not reach the goal.
EXIT_FAILED = 1
EXIT_HELP = (
    "Exit status: 0 when every run reached the goal without a collision, 1 when some run "
    "collided or did not reach it (the summary line says how many; the output is still "
    "written), 2 for a bad input (e.g. a scene whose goal or dimension differs from the "
    "model's: see --scene-mismatch), 130 when interrupted."
)


def register(sub: Any) -> None:
    p = sub.add_parser(
        "rollout",
        help="integrate a policy from every valid start cell and save the rollouts (.npz)",
        description="Integrate a policy from every valid start cell and save the rollouts. "
        + EXIT_HELP,
    )
    p.add_argument("model", help="policy file (.lp)")
    _common(p)
    p.add_argument(
        "--starts",
        choices=("grid", "dense"),
        default="grid",
        help="valid cells of the demonstration grid (grid) or of the finer evaluation grid "
        "(dense); default grid",
    )
    p.add_argument("--dt", type=_dt, default=None, help="Euler step, s (default: the scene's)")
    p.add_argument(
        "--steps", type=_steps, default=None, help="steps per run (default: the scene's)"
    )
    p.add_argument(
        "--tolerance",
        type=_positive(float),
        default=None,
        help="goal tolerance, m (default: the scene's)",
    )
    p.add_argument(
        "--summary-only",
        action="store_true",
        help="keep only per-run summaries, not the trajectories (much smaller file)",
    )
    p.add_argument(
        "--start-time",
        type=bounded_float(0.0, 1e6),
        default=0.0,
        help="moving obstacles: the time of the first step, s (default 0); the starts are those "
        "free then",
    )
    p.add_argument(
        "--animation",
        default=None,
        help="also write an animation of (up to 30) runs over the scene, moving obstacles "
        "included (.gif or .mp4, by suffix; needs the trajectories: not with --summary-only)",
    )
    p.add_argument("-o", "--output", required=True, help="rollouts file to write (.npz)")
    p.set_defaults(func=_cmd_rollout)

    q = sub.add_parser(
        "plot-field",
        help="draw V, the policy's streamlines, obstacles and goal over a 2D scene (PNG)",
    )
    q.add_argument("model", help="policy file (.lp)")
    _common(q)
    q.add_argument("--rollouts", default=None, help="rollouts file (.npz) to draw on top")
    q.add_argument(
        "--resolution",
        type=bounded_int(8, MAX_RESOLUTION),
        default=150,
        help="grid cells along x (default 150)",
    )
    q.add_argument(
        "--time",
        type=bounded_float(0.0, 1e6),
        default=None,
        help="moving obstacles: draw the field at this time, s (default 0)",
    )
    q.add_argument(
        "-o", "--output", required=True, help="figure to write (.pdf, .svg or .png, by suffix)"
    )
    q.add_argument(
        "--dpi", type=bounded_float(10, 2000), default=200, help="PNG resolution, dpi (200)"
    )
    q.set_defaults(func=_cmd_plot_field)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--scene",
        default=None,
        help=scene_help() + " (default: the scene a modulated model carries)",
    )
    p.add_argument(
        "--avoid", action="store_true", help="modulate the policy around the scene's obstacles"
    )
    add_scene_mismatch(p)
    add_avoidance_arguments(p, "with --avoid")


def add_scene_mismatch(p: argparse.ArgumentParser) -> None:
    """The ``--scene-mismatch`` option of every command that uses a model with a scene."""
    p.add_argument(
        "--scene-mismatch",
        choices=("error", "ok"),
        default="error",
        help="a scene whose goal differs from the model's is an error (default); ok: use it "
        "anyway, with a warning (another dimension is always an error)",
    )


def failure_line(runs: int, collided: int, not_reached: int) -> str | None:
    """The summary line of a run with failures (None: none), for exit status 1."""
    if not (collided or not_reached):
        return None
    return (
        f"FAILED: {collided} of {runs} runs collided, {not_reached} of {runs} did not reach "
        f"the goal (exit status {EXIT_FAILED})"
    )


def _load(args: argparse.Namespace) -> tuple[Any, Any]:
    from lyapunov_policy.avoidance.modulation import ModulatedPolicy, avoid
    from lyapunov_policy.policy import check_scene, load_policy
    from lyapunov_policy.scene.scene import load_scene

    policy = load_policy(args.model)
    if args.scene is not None:
        scene = load_scene(args.scene)
        check_scene(policy, scene, allow_mismatch=args.scene_mismatch == "ok")
    elif isinstance(policy, ModulatedPolicy):
        scene = policy.scene
    else:
        raise ModelFileError(f"{args.model}: a {policy.kind} policy carries no scene; pass --scene")
    tuned = modulation_given(args)
    if tuned and not args.avoid:
        raise ModelFileError(f"{', '.join(tuned)} only apply with --avoid")
    if args.avoid:
        if isinstance(policy, ModulatedPolicy):
            raise ModelFileError(f"{args.model}: the policy is already modulated; drop --avoid")
        policy = avoid(policy, scene, **modulation_overrides(args))
    return policy, scene


def _cmd_rollout(args: argparse.Namespace) -> int:
    from lyapunov_policy.evaluation.rollout import rollout

    outputs: list[tuple[str, str | None, Literal["file", "directory"]]] = [
        ("--output", args.output, "file")
    ]
    if args.animation is not None:
        from lyapunov_policy.arm.render import check_animation_path

        if args.summary_only:
            raise ModelFileError("--animation needs the trajectories: drop --summary-only")
        check_animation_path(args.animation)
        outputs.append(("--animation", args.animation, "file"))
    check_outputs(outputs, [args.model, args.scene])
    policy, scene = _load(args)
    at_start = scene.at(args.start_time)  # moving obstacles: starts free at the first step
    starts = at_start.valid_starts() if args.starts == "grid" else at_start.dense_starts()
    result = rollout(
        policy,
        scene,
        starts,
        dt=args.dt,
        steps=args.steps,
        tolerance=args.tolerance,
        record=not args.summary_only,
        start_time=args.start_time,
    )
    result.save(args.output)
    if args.animation is not None:
        from lyapunov_policy.plotting.animation import animate_rollouts

        animate_rollouts(scene, result, args.animation)
        print(f"  wrote {args.animation}")
    s = result.summary()
    print(
        f"rollout {scene.name!r} ({policy.kind}): {s['runs']} starts ({STARTS[args.starts]}), "
        f"dt {result.dt} s, {result.steps} steps, tolerance {result.tolerance} m"
    )
    print(f"  reached {s['reached']}, collided {s['collided']}, stuck {s['stuck']}")
    print(
        f"  position-limit violations {s['position_violations']}, velocity-limit violations "
        f"{s['velocity_violations']}, diverged {s['diverged']}"
    )
    closest = float(result.closest.min()) if len(result) else float("inf")
    print(f"  closest approach {closest:.4g} m; {result.info['wall_time']:.2f} s")
    print(f"  wrote {args.output}")
    summarize(
        args,
        {
            "scene": scene.name,
            "kind": policy.kind,
            "starts": args.starts,
            "dt": result.dt,
            "steps": result.steps,
            "tolerance": result.tolerance,
            **s,
            "closest_approach": closest,
            "wall_time_s": result.info["wall_time"],
            "output": str(args.output),
        },
    )
    failed = failure_line(s["runs"], s["collided"], s["runs"] - s["reached"])
    if failed:
        print(failed)
        return EXIT_FAILED
    return 0


def _cmd_plot_field(args: argparse.Namespace) -> int:
    from lyapunov_policy.evaluation.rollout import load_rollouts
    from lyapunov_policy.plotting.field import plot_field
    from lyapunov_policy.plotting.output import check_figure_path, save_figure
    from lyapunov_policy.plotting.scene import new_figure

    check_outputs([("--output", args.output, "file")], [args.model, args.scene, args.rollouts])
    check_figure_path(args.output)  # a .jpg fails here, before anything is computed
    policy, scene = _load(args)
    if scene.dimension != 2:
        raise ModelFileError(f"plot-field draws 2D scenes; {scene.name!r} is 3D")
    runs = load_rollouts(args.rollouts) if args.rollouts else None
    fig, ax = new_figure(scene, size=6.0)
    plot_field(policy, scene, ax=ax, rollouts=runs, resolution=args.resolution, time=args.time)
    save_figure(fig, args.output, dpi=args.dpi)
    print(f"wrote {args.output}")
    summarize(args, {"scene": scene.name, "kind": policy.kind, "output": str(args.output)})
    return 0
