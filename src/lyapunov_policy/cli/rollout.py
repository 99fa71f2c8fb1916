"""``rollout`` (batched rollouts of a policy file) and ``plot-field`` (the vector-field figure)."""

from __future__ import annotations

import argparse
from typing import Any

from lyapunov_policy.cli._types import positive as _positive
from lyapunov_policy.errors import ModelFileError


def register(sub: Any) -> None:
    p = sub.add_parser(
        "rollout",
        help="integrate a policy from every valid start cell and save the rollouts (.npz)",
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
    p.add_argument(
        "--dt", type=_positive(float), default=None, help="Euler step, s (default: the scene's)"
    )
    p.add_argument(
        "--steps", type=_positive(int), default=None, help="steps per run (default: the scene's)"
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
        "--resolution", type=_positive(int), default=150, help="grid cells along x (default 150)"
    )
    q.add_argument("-o", "--output", required=True, help="image file to write (.png)")
    q.set_defaults(func=_cmd_plot_field)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--scene",
        default=None,
        help="built-in scene name or scene .toml (default: the scene a modulated model carries)",
    )
    p.add_argument(
        "--avoid", action="store_true", help="modulate the policy around the scene's obstacles"
    )
    p.add_argument(
        "--margin", type=float, default=None, help="with --avoid: grow the obstacles by this, m"
    )
    p.add_argument(
        "--influence",
        type=_positive(float),
        default=None,
        help="with --avoid: fade the modulation out at this distance from each obstacle, m",
    )
    p.add_argument(
        "--basis",
        choices=("normal", "reference"),
        default=None,
        help="with --avoid: first basis vector of the modulation (default reference)",
    )


def _load(args: argparse.Namespace) -> tuple[Any, Any]:
    from lyapunov_policy.avoidance.modulation import ModulatedPolicy, avoid
    from lyapunov_policy.policy import load_policy
    from lyapunov_policy.scene.scene import load_scene

    policy = load_policy(args.model)
    if args.scene is not None:
        scene = load_scene(args.scene)
    elif isinstance(policy, ModulatedPolicy):
        scene = policy.scene
    else:
        raise ModelFileError(f"{args.model}: a {policy.kind} policy carries no scene; pass --scene")
    tuned = (args.margin, args.basis, args.influence)
    if any(t is not None for t in tuned) and not args.avoid:
        raise ModelFileError("--margin, --basis and --influence only apply with --avoid")
    if args.avoid:
        if isinstance(policy, ModulatedPolicy):
            raise ModelFileError(f"{args.model}: the policy is already modulated; drop --avoid")
        policy = avoid(
            policy, scene, margin=args.margin, basis=args.basis, influence=args.influence
        )
    return policy, scene


def _cmd_rollout(args: argparse.Namespace) -> int:
    from lyapunov_policy.evaluation.rollout import rollout

    policy, scene = _load(args)
    starts = scene.valid_starts() if args.starts == "grid" else scene.dense_starts()
    result = rollout(
        policy,
        scene,
        starts,
        dt=args.dt,
        steps=args.steps,
        tolerance=args.tolerance,
        record=not args.summary_only,
    )
    result.save(args.output)
    s = result.summary()
    print(
        f"rollout {scene.name!r} ({policy.kind}): {s['runs']} starts ({args.starts} grid), "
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
    return 0


def _cmd_plot_field(args: argparse.Namespace) -> int:
    from lyapunov_policy.evaluation.rollout import load_rollouts
    from lyapunov_policy.plotting.field import plot_field
    from lyapunov_policy.plotting.scene import new_figure, save_figure

    policy, scene = _load(args)
    if scene.dimension != 2:
        raise ModelFileError(f"plot-field draws 2D scenes; {scene.name!r} is 3D")
    runs = load_rollouts(args.rollouts) if args.rollouts else None
    fig, ax = new_figure(scene, size=6.0)
    plot_field(policy, scene, ax=ax, rollouts=runs, resolution=args.resolution)
    save_figure(fig, args.output)
    print(f"wrote {args.output}")
    return 0
