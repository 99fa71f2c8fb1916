"""The ``guarantees`` stage of :func:`~lyapunov_policy.experiments.reproduce.reproduce`.

The Lyapunov policy is refined by counterexample-guided demonstrations
(:func:`~lyapunov_policy.guarantees.refine.refine`), the refined policy is certified
(:func:`~lyapunov_policy.guarantees.certify.certify`) and, unless ``dense_starts`` is 0, rolled
out with avoidance from a dense grid of free starts
(:func:`~lyapunov_policy.evaluation.dense.dense_check`). :func:`run_guarantees` writes
``lyapunov_refined.lp``, ``certificate_summary.json`` and (2D) ``certificate.png`` and returns
the ``metrics["guarantees"]`` record.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.errors import LyapunovPolicyError
from lyapunov_policy.experiments.stages import ReproduceSettings, say
from lyapunov_policy.files import jsonable, write_text
from lyapunov_policy.policy import Policy
from lyapunov_policy.scene.scene import Scene

if TYPE_CHECKING:
    from lyapunov_policy.learning.lyapunov import LyapunovPolicy

#: What the guarantees stage asks of refine() unless told otherwise: a modest budget (two
#: rounds, 200 retraining epochs each, at most 4 minutes: the budget also caps each retraining,
#: which is what stops the rounds on cross, 2,210 training demonstrations).
REFINE_DEFAULTS: dict[str, Any] = {"rounds": 2, "time_budget": 240.0, "epochs": 200}
#: Counterexample kinds refinement cannot fix: rollouts that leave the workspace box are a
#: property of the modulation, not of V (the default modulation treats the box faces as
#: half-spaces, so it finds none; with the paper's modulation it can). They do not seed
#: demonstrations unless ``refine={"kinds": ...}`` says so.
REFINE_EXCLUDED_KINDS = ("left_limits",)
#: What the guarantees stage asks of certify() unless told otherwise: the default base grid
#: (scene.scale / 16) split 6 times where undecided, 8 times on the obstacles' boundaries
#: (second-order bounds: 10 to 25 s on hallway or cross on 2 shared cores), and a 3-minute
#: guard after which no cell is split further (an unknown scene's worst case).
CERTIFY_DEFAULTS: dict[str, Any] = {"depth": 6, "boundary_depth": 2, "time_budget": 180.0}
#: What the arm task (3D, task space) asks of certify() unless told otherwise: 5 mm cells where
#: undecided (the 20 mm base grid split twice), no further splits on the obstacles' boundaries
#: (in 3D the boundary strips would hold most of the cells), the linear relaxations on every
#: cell (on a 3 → 256 × 4 network they certify 10 mm cells the Taylor forms alone do not), the
#: issue's budget of 30 minutes and 8 GB.
ARM_CERTIFY_DEFAULTS: dict[str, Any] = {
    "depth": 2,
    "boundary_depth": 0,
    "linear": "always",
    "time_budget": 1800.0,
    "max_memory_gb": 8.0,
}
#: The certificate summary's entries that go into ``metrics["guarantees"]["certificate"]``.
CERTIFICATE_KEYS = (
    "certified_fraction",
    "certified_fraction_lower",
    "rho",
    "rho_sublevel",
    "rho_free",
    "region_of_attraction_area",
    "region_of_attraction_fraction",
    "invariant_area",
    "invariant_fraction",
    "free_area",
    "counts",
    "areas",
    "counterexamples",
)


def run_guarantees(
    scene: Scene,
    policy: Policy,
    train_demos: Demonstrations,
    out: Path,
    s: ReproduceSettings,
    times: dict[str, float],
    progress: bool,
) -> tuple[Policy, dict[str, Any], list[Path]]:
    """Refine ``policy`` on the training demonstrations, then certify the result.

    Writes ``lyapunov_refined.lp``, ``certificate_summary.json`` and (2D) ``certificate.png``;
    returns the refined policy, the ``metrics["guarantees"]`` record and the files written.
    Stage wall times go into ``times`` (``refine_s``, ``certify_s``, ``dense_s``). Raises
    :class:`~lyapunov_policy.errors.LyapunovPolicyError` unless ``policy`` is a Lyapunov
    network policy.
    """
    from lyapunov_policy.learning.lyapunov import LyapunovPolicy

    if not isinstance(policy, LyapunovPolicy):
        raise LyapunovPolicyError(
            f"guarantees need a Lyapunov network policy, lyapunov.lp holds {policy.kind!r}"
        )
    t = time.perf_counter()
    refined = _refine(scene, policy, train_demos, out, s, progress)
    times["refine_s"] = time.perf_counter() - t
    t = time.perf_counter()
    cert, summary, files = _certify(scene, refined.policy, out, s, progress)
    times["certify_s"] = time.perf_counter() - t
    record = _record(refined, cert, summary)
    if scene.dimension == 3:  # the arm task: are the demonstrations' starts in the region?
        record["certificate"]["start_region"] = _start_region(cert, refined.policy, train_demos)
    if s.dense_starts > 0:
        t = time.perf_counter()
        record["dense"] = _dense(scene, refined.policy, s, progress)
        times["dense_s"] = time.perf_counter() - t
        record["settings"]["dense_starts"] = s.dense_starts
    return refined.policy, record, files


def run_arm_guarantees(
    scene: Scene,
    policy: Policy,
    train_demos: Demonstrations,
    out: Path,
    progress: bool,
    seed: int = 0,
    refine: dict[str, Any] | None = None,
    certify: dict[str, Any] | None = None,
) -> tuple[Policy, dict[str, Any], list[Path]]:
    """The guarantees of the arm task: the task-space Lyapunov policy refined on the training
    demonstrations (the payload's positions), then certified with
    :data:`ARM_CERTIFY_DEFAULTS` under ``certify``; no dense rollouts (the arm's own
    simulation does that). Returns what :func:`run_guarantees` does; the record gets the
    stage wall times (``refine_s``, ``certify_s``). Raises
    :class:`~lyapunov_policy.errors.LyapunovPolicyError` for a policy that is not a Lyapunov
    network or a scene that is not 3D.
    """
    if scene.dimension != 3:
        raise LyapunovPolicyError(
            f"run_arm_guarantees is for 3D arm scenes; {scene.name!r} is {scene.dimension}D"
        )
    s = ReproduceSettings(
        seed=seed,
        guarantees=True,
        refine=dict(refine or {}),
        certify={**ARM_CERTIFY_DEFAULTS, **(certify or {})},
        dense_starts=0,
    )
    times: dict[str, float] = {}
    refined, record, files = run_guarantees(scene, policy, train_demos, out, s, times, progress)
    record["wall_times_s"] = times
    return refined, record, files


def _start_region(cert: Any, policy: Policy, demos: Demonstrations) -> dict[str, Any]:
    """Whether the demonstrations' starts lie in the certified sublevel sets: the region of
    attraction {x in a certified cell : V(x) < ρ} and {x in a certified cell :
    V(x) < ρ_free} (every free cell below ρ_free is certified), and in the certified region
    of attraction S ∪ {V < ρ} (``in_invariant``); their count, how many do, the largest V
    among them."""
    starts = demos.positions[np.concatenate([[0], np.cumsum(demos.lengths)[:-1]])]
    values = policy.batch_value(starts)
    in_rho = cert.in_region(starts, values)
    in_free = cert.in_region(starts, values, level="rho_free")
    in_inv = cert.in_region(starts, values, level="attraction")
    return jsonable(
        {
            "starts": len(starts),
            "in_region": int(in_rho.sum()),
            "contained": bool(in_rho.all()),
            "in_free_sublevel": int(in_free.sum()),
            "contained_free": bool(in_free.all()),
            "in_invariant": int(in_inv.sum()),
            "max_value": float(values.max()),
            "rho": cert.rho,
            "rho_free": cert.rho_free,
        }
    )


def arm_guarantees_stage(
    on: bool,
    scene: Scene,
    policies: dict[str, Policy],
    train_demos: Demonstrations,
    out: Path,
    progress: bool,
    seed: int,
) -> tuple[dict[str, Any] | None, list[Path]]:
    """The hook of :func:`~lyapunov_policy.experiments.reproduce_arm.reproduce_arm`: with ``on``
    and a trained ``"lyapunov"`` policy, :func:`run_arm_guarantees` replaces it in ``policies``
    by the refined one; returns (``metrics["guarantees"]`` or None, the files written)."""
    if not on or "lyapunov" not in policies:
        return None, []
    policies["lyapunov"], record, files = run_arm_guarantees(
        scene, policies["lyapunov"], train_demos, out, progress, seed=seed
    )
    return record, files


def _refine(
    scene: Scene,
    policy: LyapunovPolicy,
    train_demos: Demonstrations,
    out: Path,
    s: ReproduceSettings,
    progress: bool,
) -> Any:
    """Refine ``policy`` (:data:`REFINE_DEFAULTS` under ``s.refine``), save
    ``lyapunov_refined.lp``; returns the :func:`~lyapunov_policy.guarantees.refine.refine`
    result."""
    from lyapunov_policy.guarantees.falsify import KINDS
    from lyapunov_policy.guarantees.refine import refine

    kinds = tuple(k for k in KINDS if k not in REFINE_EXCLUDED_KINDS)
    overrides = {"kinds": kinds, "seed": s.seed, **REFINE_DEFAULTS, **s.refine}
    say(
        f"refining lyapunov: up to {overrides['rounds']} rounds of falsify → plan → "
        f"retrain on {train_demos.n_trajectories} training trajectories",
        progress,
    )
    refined = refine(
        policy,
        scene,
        train_demos,
        falsify_with={"seed": s.seed, **s.falsify},
        progress=progress,
        **overrides,
    )
    refined.policy.save(out / "lyapunov_refined.lp")
    for row in refined.rounds:
        say(
            f"  round {row['round']}: {row['total']} counterexamples, {row['planned']} "
            f"demonstrations added, training {row['train_status']}",
            progress,
        )
    say(
        f"  refinement {refined.status}: {refined.demonstrations_added} demonstrations added; "
        f"counterexamples left {refined.final.counts()}",
        progress,
    )
    return refined


def _certify(
    scene: Scene, policy: Policy, out: Path, s: ReproduceSettings, progress: bool
) -> tuple[Any, dict[str, Any], list[Path]]:
    """Certify ``policy`` (:data:`CERTIFY_DEFAULTS` under ``s.certify``); writes
    ``certificate_summary.json`` and (2D) ``certificate.png``. Returns (certificate, its
    summary, files)."""
    from lyapunov_policy.guarantees.certify import certify

    overrides = {**CERTIFY_DEFAULTS, **s.certify}
    say(f"certifying the refined lyapunov policy ({overrides})", progress)
    cert = certify(policy, scene, progress=progress, **overrides)
    summary = cert.summary()
    write_text(out / "certificate_summary.json", json.dumps(jsonable(summary), indent=1))
    files = [out / "lyapunov_refined.lp", out / "certificate_summary.json"]
    if scene.dimension == 2:
        from lyapunov_policy.plotting.certificate import plot_certificate

        path = out / "certificate.png"
        plot_certificate(cert, scene, policy, path=str(path), resolution=s.field_resolution)
        files.append(path)
    say(
        f"  {100 * cert.certified_fraction:.2f}% of the free cells certified "
        f"(>= {100 * cert.certified_fraction_lower:.2f}% of the free area), "
        f"rho {cert.rho:.4g}, rho_sublevel {cert.rho_sublevel:.4g}",
        progress,
    )
    return cert, summary, files


def _record(refined: Any, cert: Any, summary: dict[str, Any]) -> dict[str, Any]:
    """``metrics["guarantees"]`` (without the dense check) from the refinement and certificate."""
    return {
        "refinement": {
            "status": refined.status,
            "rounds": refined.rounds,
            "rounds_run": len(refined.rounds),
            "counterexamples_per_round": [r["total"] for r in refined.rounds],
            "demonstrations_added": refined.demonstrations_added,
            "demonstrations": refined.demos.n_trajectories,
            "final_counterexamples": refined.final.counts(),
            "final_falsifier": {
                "grid_points": refined.final.n_grid,
                "rollouts": refined.final.n_rollouts,
            },
            "wall_time_s": refined.wall_time,
        },
        # as metrics.json holds it (a non-finite level, e.g. no open leaf: null)
        "certificate": jsonable({k: summary[k] for k in CERTIFICATE_KEYS})
        | {"wall_time_s": cert.elapsed},
        "settings": {"refine": refined.settings, "certify": summary["settings"]},
    }


def _dense(scene: Scene, policy: Policy, s: ReproduceSettings, progress: bool) -> dict[str, Any]:
    """:func:`~lyapunov_policy.evaluation.dense.dense_check` of ``policy`` with the avoidance of
    the evaluation stage; returns its ``as_dict()``."""
    from lyapunov_policy.evaluation.dense import dense_check

    # the same avoidance as the evaluation stage of reproduce()
    modulation = {"influence": 0.1 * scene.scale, **s.modulation}
    say(
        f"dense check: rollouts of the refined lyapunov policy with avoidance from "
        f">= {s.dense_starts} free starts",
        progress,
    )
    dense = dense_check(policy, scene, n_min=s.dense_starts, modulation=modulation)
    say(
        f"  {dense.reached}/{dense.runs} reached, {dense.collided} collided, {dense.stuck} "
        f"stuck, {dense.left_limits} left the limits ({dense.wall_time:.1f} s)",
        progress,
    )
    return dense.as_dict()


__all__ = [
    "ARM_CERTIFY_DEFAULTS",
    "CERTIFICATE_KEYS",
    "CERTIFY_DEFAULTS",
    "REFINE_DEFAULTS",
    "REFINE_EXCLUDED_KINDS",
    "arm_guarantees_stage",
    "run_arm_guarantees",
    "run_guarantees",
]
