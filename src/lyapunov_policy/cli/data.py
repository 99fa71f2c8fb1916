"""``split`` (a dataset into training and held-out trajectories) and ``inspect`` (what a file
holds: a model ``.lp``, a demonstrations or rollouts ``.npz``, a certificate ``.json``)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from lyapunov_policy.cli._conventions import summarize
from lyapunov_policy.cli._outputs import check_outputs
from lyapunov_policy.cli._types import bounded_float
from lyapunov_policy.cli._types import seed as _seed
from lyapunov_policy.errors import (
    CertificateError,
    DatasetError,
    LyapunovPolicyError,
    ModelFileError,
)

_FRACTION = bounded_float(0.0, 1.0, lo_open=True)
INSPECTED = ".lp models, .npz demonstrations or rollouts, .json certificates"


def register(sub: Any) -> None:
    p = sub.add_parser(
        "split",
        help="split a demonstrations file into training and held-out trajectories",
        description="Split a demonstrations file (.npz) by whole trajectories, reproducibly "
        "by --seed (Demonstrations.split): the held-out share goes to --holdout, the rest to "
        "-o. Exit status 2 on bad input.",
    )
    p.add_argument("demos", help="demonstrations file (.npz)")
    p.add_argument(
        "--fraction",
        type=_FRACTION,
        default=0.2,
        help="share of the trajectories held out, in (0, 1) (default 0.2; at least one "
        "trajectory on each side)",
    )
    p.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    p.add_argument("-o", "--output", required=True, help="training demonstrations to write")
    p.add_argument("--holdout", required=True, help="held-out demonstrations to write")
    p.add_argument("--force", action="store_true", help="allow an output to replace the input")
    p.set_defaults(func=_cmd_split)

    q = sub.add_parser(
        "inspect",
        help="describe a file: model (.lp), demonstrations or rollouts (.npz), certificate",
        description="Print what a file holds without loading its model: a policy (.lp: "
        "kind, dimension, goal, network, settings, training status, scene, training state, "
        "size), demonstrations (.npz: trajectories, points, dt, goal, scene, metadata), "
        "rollouts (.npz: runs, outcome counts) or a certificate (.json). Exit status 2 for "
        "anything else.",
    )
    q.add_argument("file", help=f"file to describe ({INSPECTED})")
    q.set_defaults(func=_cmd_inspect)


# -- split ------------------------------------------------------------------------------------
def _cmd_split(args: argparse.Namespace) -> int:
    from lyapunov_policy.demos.dataset import load_demonstrations

    check_outputs(
        [("-o/--output", args.output, "file"), ("--holdout", args.holdout, "file")],
        [args.demos],
        force=args.force,
    )
    demos = load_demonstrations(args.demos)
    if args.fraction >= 1.0:
        raise DatasetError(f"--fraction must be < 1, got {args.fraction}")
    train, held = demos.split(args.fraction, seed=args.seed)
    train.save(args.output)
    held.save(args.holdout)
    summary = {
        "input": args.demos,
        "trajectories": demos.n_trajectories,
        "training": {"path": args.output, "trajectories": train.n_trajectories},
        "holdout": {"path": args.holdout, "trajectories": held.n_trajectories},
        "fraction": args.fraction,
        "seed": args.seed,
    }
    summarize(args, summary)
    if not args.json:
        print(
            f"split: {demos.n_trajectories} trajectories -> {train.n_trajectories} for "
            f"training ({args.output}), {held.n_trajectories} held out ({args.holdout}); "
            f"seed {args.seed}"
        )
    return 0


# -- inspect ----------------------------------------------------------------------------------
def _cmd_inspect(args: argparse.Namespace) -> int:
    from lyapunov_policy.files import jsonable

    path = Path(args.file)
    if not path.is_file():
        raise LyapunovPolicyError(f"{path}: no such file")
    suffix = path.suffix.lower()
    readers = {".lp": _inspect_model, ".npz": _inspect_npz, ".json": _inspect_json}
    if suffix not in readers:
        raise LyapunovPolicyError(
            f"{path}: cannot inspect a {suffix or 'suffix-less'} file (inspect reads {INSPECTED})"
        )
    info = {"file": str(path), "size_bytes": path.stat().st_size, **readers[suffix](path)}
    summarize(args, jsonable(info))
    if not args.json:
        _print_tree(info)
    return 0


def _print_tree(info: dict[str, Any], indent: str = "") -> None:
    for k, v in info.items():
        if isinstance(v, dict) and v:
            print(f"{indent}{k}:")
            _print_tree(v, indent + "  ")
        else:
            print(f"{indent}{k}: {_short(v)}")


def _short(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list) and all(isinstance(x, float) for x in v):
        return "[" + ", ".join(f"{x:.6g}" for x in v) + "]"
    return str(v)


def _scene_name(text: str) -> str | None:
    """The ``name`` of a scene TOML text (None for no scene or none given)."""
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover - Python 3.10 only
        import tomli as tomllib

    if not text.strip():
        return None
    try:
        name = tomllib.loads(text).get("name")
    except tomllib.TOMLDecodeError:
        return "(unreadable scene text)"
    return str(name) if name is not None else "(unnamed)"


# .lp
def _inspect_model(path: Path) -> dict[str, Any]:
    from safetensors import safe_open

    from lyapunov_policy.policy import FILE_FORMAT, TRAINING_PREFIX

    try:
        with safe_open(str(path), framework="numpy") as f:
            meta = f.metadata() or {}
            shapes = {k: list(f.get_slice(k).get_shape()) for k in f.keys()}
            goals = {k: f.get_tensor(k).tolist() for k in shapes if k.split(".")[-1] == "goal"}
    except Exception as exc:  # safetensors raises its own error types for a corrupt file
        raise ModelFileError(f"{path}: not a readable policy file ({exc})") from None
    if meta.get("format") != FILE_FORMAT:
        raise ModelFileError(f"{path}: not a {FILE_FORMAT} model file (no format tag)")
    try:
        config = json.loads(meta.get("config", ""))
    except json.JSONDecodeError as exc:
        raise ModelFileError(f"{path}: the model config is corrupt ({exc})") from None
    training = [k for k in shapes if TRAINING_PREFIX in k]
    out: dict[str, Any] = {
        "type": "model",
        "kind": meta.get("kind", ""),
        "format_version": meta.get("format_version", "1"),
        "library_version": meta.get("version"),
        "training_state": bool(training),
        "inference_only": meta.get("inference_only") == "true",
    }
    out.update(_model_fields(meta.get("kind", ""), config, shapes, goals, ""))
    out["arrays"] = len(shapes)
    return out


def _model_fields(
    kind: str, config: dict[str, Any], shapes: dict[str, list[int]], goals: dict, prefix: str
) -> dict[str, Any]:
    """Dimension, goal, network, settings, status and scene of one (possibly inner) model."""
    out: dict[str, Any] = {}
    goal = goals.get(f"{prefix}goal", config.get("goal"))
    if goal is not None:
        out["dimension"] = len(goal)
        out["goal"] = goal
    if kind == "lyapunov":
        out["hidden_widths"] = config.get("hidden")
        net = [s for k, s in shapes.items() if k.startswith(f"{prefix}net.")]
        out["parameters"] = int(sum(_size(s) for s in net))
    elif kind == "seds":
        out["components"] = config.get("components")
    info = config.get("info") or {}
    if isinstance(info, dict) and "status" in info:
        out["training_status"] = info["status"]
        if "violations" in info:
            out["violations"] = info["violations"]
    if config.get("trained_on"):
        rec = config["trained_on"]
        out["trained_on"] = {k: rec.get(k) for k in ("name", "fingerprint") if k in rec}
    if kind == "modulated":
        out["scene"] = _scene_name(str(config.get("scene", "")))
        inner_kind = str(config.get("inner_kind", ""))
        inner = config.get("inner_config") or {}
        nominal = _model_fields(inner_kind, inner, shapes, goals, prefix + "inner.")
        out["nominal"] = {"kind": inner_kind, **nominal}
    if config.get("settings"):
        out["settings"] = config["settings"]
    return out


def _size(shape: list[int]) -> int:
    n = 1
    for s in shape:
        n *= int(s)
    return n


# .npz
def _inspect_npz(path: Path) -> dict[str, Any]:
    import numpy as np

    try:
        with np.load(path, allow_pickle=False) as f:
            names = set(f.files)
            meta = json.loads(str(f["meta"])) if "meta" in names else {}
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: cannot read as .npz ({type(exc).__name__}: {exc})") from None
    if {"positions", "lengths", "dt"} <= names:
        return _inspect_demos(path)
    if isinstance(meta, dict) and meta.get("format") == "lyapunov-policy-rollouts":
        return _inspect_rollouts(path)
    raise DatasetError(
        f"{path}: neither a demonstrations nor a rollouts file (arrays: "
        f"{', '.join(sorted(names)) or 'none'})"
    )


def _inspect_demos(path: Path) -> dict[str, Any]:
    import numpy as np

    from lyapunov_policy.demos.dataset import load_demonstrations

    d = load_demonstrations(path)
    per = d.metadata.get("dt_per_demo")
    out: dict[str, Any] = {
        "type": "demonstrations",
        "trajectories": d.n_trajectories,
        "points": len(d.positions),
        "dimension": d.dimension,
        "points_per_trajectory": {
            "min": int(d.lengths.min()),
            "median": float(np.median(d.lengths)),
            "max": int(d.lengths.max()),
        },
        "dt": d.dt,
        "goal": d.goal.tolist(),
        "largest_end_error": float(d.end_errors().max()),
        "lower": d.positions.min(axis=0).tolist(),
        "upper": d.positions.max(axis=0).tolist(),
        "scene": _scene_name(d.scene),
        "metadata_keys": sorted(d.metadata),
    }
    if isinstance(per, list) and per:
        out["dt_per_demo"] = {"min": float(min(per)), "max": float(max(per))}
    return out


def _inspect_rollouts(path: Path) -> dict[str, Any]:
    from lyapunov_policy.evaluation.rollout import load_rollouts

    r = load_rollouts(path)
    closest = float(r.closest.min()) if len(r) else float("inf")
    return {
        "type": "rollouts",
        "runs": len(r),
        "dimension": int(r.starts.shape[1]),
        "dt": r.dt,
        "steps": r.steps,
        "tolerance": r.tolerance,
        "goal": r.goal.tolist(),
        "trajectories_recorded": r.positions is not None,
        "outcomes": r.summary(),
        "closest_approach": closest,
        "obstacles": list(r.obstacle_names),
        "info": {k: v for k, v in r.info.items() if isinstance(v, str | int | float)},
    }


# .json
def _inspect_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CertificateError(f"{path}: not valid JSON ({exc})") from None
    if not (isinstance(data, dict) and {"counts", "rho", "certified_fraction"} <= set(data)):
        raise CertificateError(
            f"{path}: not a certificate (certificate.json or certificate_summary.json of "
            "`lyapunov-policy certify`)"
        )
    leaves = data.get("leaves") or {}
    return {
        "type": "certificate" if leaves else "certificate summary",
        "scene": data.get("scene"),
        "leaves": len(leaves.get("status", [])) if leaves else sum(data["counts"].values()),
        "counts": data["counts"],
        "certified_fraction": data.get("certified_fraction"),
        "certified_fraction_lower": data.get("certified_fraction_lower"),
        "rho": data.get("rho"),
        "rho_sublevel": data.get("rho_sublevel"),
        "counterexamples": data.get("counterexamples"),
        "elapsed_s": data.get("elapsed"),
    }
