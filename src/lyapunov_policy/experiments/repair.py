"""The ``repair`` stage of :func:`~lyapunov_policy.experiments.reproduce.reproduce`: no trap
left without refinement (issue 20, item 5).

After training, the falsifier (:func:`~lyapunov_policy.guarantees.falsify.falsify`) searches
the trained Lyapunov policy for what would leave a user's run short of the goal: rollouts with
the evaluation's obstacle avoidance from every free point of the dense grid that get stuck or
collide, and points of the free workspace where V ≤ 0 or V has a local minimum (a critical
point whose Hessian is positive definite; saddles, where the flows round the two sides of an
obstacle part, do not trap a run). When it finds any, counterexample-guided refinement
(:func:`~lyapunov_policy.guarantees.refine.refine`, the one refinement loop) plans
demonstrations from them and retrains, for at most ``repair_rounds`` rounds and
:data:`REPAIR_DEFAULTS`'s time budget; the evaluation then evaluates the repaired policy
(``lyapunov_repaired.lp``; ``lyapunov.lp`` stays as trained). When the first search finds
nothing the stage costs that one search and changes nothing.

The stage is recorded in ``state.json`` under a key of the trained model's bytes, the training
data and the stage's settings: a rerun with the same inputs reuses its record (and
``lyapunov_repaired.lp``) without searching again.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.errors import LyapunovPolicyError
from lyapunov_policy.experiments.stages import ReproduceSettings, demos_fingerprint, save_state, say
from lyapunov_policy.files import fingerprint
from lyapunov_policy.policy import Policy, load_policy
from lyapunov_policy.scene.scene import Scene

#: The counterexample kinds the repair stage searches for and plans demonstrations from: the
#: ones that stop a run (``no_decrease`` is left to ``--guarantees``: on a large flat V it
#: does not stop a run, and refinement does not remove it; ``left_limits`` is the
#: modulation's).
REPAIR_KINDS = ("nonpositive", "critical", "stuck", "collided")
#: What the repair stage asks of refine() unless ``repair={...}`` says otherwise: 200
#: retraining epochs per round from the trained weights, at most 20 new demonstrations per
#: round, at most 10 minutes for the whole stage (the first search included), demonstrations
#: also from where the stuck runs ended (the trap itself, backed off into free space), and the
#: round with the fewest counterexamples kept (a round can make things worse).
REPAIR_DEFAULTS: dict[str, Any] = {
    "epochs": 200,
    "max_starts": 20,
    "time_budget": 600.0,
    "from_ends": True,
    "keep_best": True,
}
#: The falsifier settings of the repair stage (under ``falsify={...}``): only the kinds above
#: and only local minima of V among the critical points; the rollouts start from every free
#: grid point (the dense grid of the evaluation), not a subsample (``max_rollouts = None``, set
#: on the base settings: a ``None`` override means "the default").
REPAIR_FALSIFY: dict[str, Any] = {"kinds": REPAIR_KINDS, "critical": "minimum"}
#: The file of the repaired policy in the output directory.
REPAIRED_FILE = "lyapunov_repaired.lp"


def _refine_overrides(s: ReproduceSettings) -> dict[str, Any]:
    return {"kinds": REPAIR_KINDS, "seed": s.seed, **REPAIR_DEFAULTS, **s.repair}


def _falsify_overrides(s: ReproduceSettings) -> dict[str, Any]:
    return {"seed": s.seed, **REPAIR_FALSIFY, **s.falsify}


def _falsify_settings(s: ReproduceSettings) -> Any:
    """The repair stage's :class:`~lyapunov_policy.guarantees.falsify.FalsifySettings`."""
    from lyapunov_policy.guarantees.falsify import FalsifySettings, falsify_settings

    return falsify_settings(FalsifySettings(max_rollouts=None), **_falsify_overrides(s))


def check_repair(s: ReproduceSettings) -> None:
    """Build the repair stage's refine and falsifier settings from ``s`` before any work, so
    a bad one raises :class:`~lyapunov_policy.errors.SettingsError` before the demonstrations
    are collected."""
    from lyapunov_policy.guarantees.refine import refine_settings

    refine_settings(**{**_refine_overrides(s), "rounds": s.repair_rounds})
    _falsify_settings(s)


def repair_stage(
    scene: Scene,
    policies: dict[str, Policy],
    train_demos: Demonstrations,
    out: Path,
    s: ReproduceSettings,
    state: dict[str, Any],
    flags: tuple[bool, bool],
    modulation: dict[str, Any],
    times: dict[str, float],
) -> tuple[dict[str, Any] | None, list[Path]]:
    """:func:`run_repair` on ``policies["lyapunov"]`` (replaced by the policy to evaluate) as
    :func:`~lyapunov_policy.experiments.reproduce.reproduce` runs it; ``flags``: (force,
    progress). Returns the ``metrics["repair"]`` record (None without a Lyapunov policy) and
    the files written; the stage's time goes into ``times["repair_s"]`` when it ran."""
    if "lyapunov" not in policies:
        return None, []
    t = time.perf_counter()
    policies["lyapunov"], record = run_repair(
        scene, policies["lyapunov"], train_demos, out, s, state, *flags, modulation
    )
    if record["status"] not in ("off", "skipped"):
        times["repair_s"] = time.perf_counter() - t
    return record, [out / REPAIRED_FILE] if record.get("model") == REPAIRED_FILE else []


def run_repair(
    scene: Scene,
    policy: Policy,
    train_demos: Demonstrations,
    out: Path,
    s: ReproduceSettings,
    state: dict[str, Any],
    force: bool,
    progress: bool,
    modulation: dict[str, Any],
) -> tuple[Policy, dict[str, Any]]:
    """The repair stage for the trained Lyapunov ``policy`` (module docstring).

    ``modulation``: the ModulationSettings overrides of the evaluation (the falsifier's rollouts
    use the same avoidance). Returns the policy to evaluate (``policy`` itself unless the stage
    changed it) and the ``metrics["repair"]`` record; records the stage in ``state`` and
    ``state.json``. Off (``{"status": "off"}``) when ``s.repair_rounds`` is 0, and skipped
    with ``s.guarantees`` (its refinement covers these kinds and more).
    """
    if s.repair_rounds == 0 or s.guarantees:
        why = "repair_rounds = 0" if s.repair_rounds == 0 else "guarantees refine instead"
        return policy, {"status": "off" if s.repair_rounds == 0 else "skipped", "reason": why}
    from lyapunov_policy.learning.lyapunov import LyapunovPolicy

    if not isinstance(policy, LyapunovPolicy):
        raise LyapunovPolicyError(
            f"the repair stage needs a Lyapunov network policy, lyapunov.lp holds {policy.kind!r}"
        )
    key = _key(scene, train_demos, out, s, modulation)
    previous = state.get("repair", {})
    if not force and previous.get("key") == key:
        reused = _reuse(policy, previous["record"], out, progress)
        if reused is not None:
            save_state(out, state, "repair")
            return reused
    t = time.perf_counter()
    repaired, record = _repair(scene, policy, train_demos, out, s, progress, modulation)
    record["wall_time_s"] = time.perf_counter() - t
    state["repair"] = {"key": key, "record": record}
    save_state(out, state, "repair")
    return repaired, {**record, "reused": False}


def _key(
    scene: Scene,
    train_demos: Demonstrations,
    out: Path,
    s: ReproduceSettings,
    modulation: dict[str, Any],
) -> str:
    """The reuse key: the trained model's bytes, the training data, the scene and the stage's
    settings."""
    stage = {
        "rounds": s.repair_rounds,
        "refine": _refine_overrides(s),
        "falsify": _falsify_overrides(s),
        "modulation": modulation,
    }
    return fingerprint(
        (out / "lyapunov.lp").read_bytes(),
        demos_fingerprint(train_demos),
        scene.source,
        json.dumps(stage, sort_keys=True, default=str),
        digits=16,
    )


def _reuse(
    policy: Policy, record: dict[str, Any], out: Path, progress: bool
) -> tuple[Policy, dict[str, Any]] | None:
    """The recorded result of an earlier run of the stage with the same key, or None when its
    repaired model is missing or unreadable (then the stage runs again)."""
    if record.get("rounds_run", 0) == 0:
        say("repair: reusing the earlier search (it found nothing to repair)", progress)
        return policy, {**record, "reused": True}
    try:
        repaired = load_policy(out / REPAIRED_FILE)
    except LyapunovPolicyError as exc:
        say(f"{out / REPAIRED_FILE} is unreadable ({exc}); repairing again", progress)
        return None
    say(f"repair: reusing {out / REPAIRED_FILE}", progress)
    return repaired, {**record, "reused": True}


def _repair(
    scene: Scene,
    policy: Any,
    train_demos: Demonstrations,
    out: Path,
    s: ReproduceSettings,
    progress: bool,
    modulation: dict[str, Any],
) -> tuple[Policy, dict[str, Any]]:
    """Search; when anything is found, refine and save :data:`REPAIRED_FILE`. Returns the
    policy to evaluate and the stage's record (without its wall time)."""
    from lyapunov_policy.avoidance.modulation import ModulatedPolicy
    from lyapunov_policy.guarantees.falsify import falsify
    from lyapunov_policy.guarantees.refine import refine
    from lyapunov_policy.settings import settings_dict

    fs = _falsify_settings(s)
    say(
        f"repair: searching for stuck runs and collisions (rollouts with avoidance from every "
        f"free grid point) and for minima of V in free space ({', '.join(REPAIR_KINDS)})",
        progress,
    )
    t = time.perf_counter()
    found = falsify(ModulatedPolicy(policy, scene, **modulation), scene, fs)
    search_s = time.perf_counter() - t
    record: dict[str, Any] = {
        "found": found.counts(),
        "search": {"grid_points": found.n_grid, "rollouts": found.n_rollouts, "time_s": search_s},
        "settings": {
            "rounds": s.repair_rounds,
            "refine": _refine_overrides(s),
            "falsify": settings_dict(fs),
        },
    }
    if not len(found.of_kind(*REPAIR_KINDS)):
        say(f"  nothing found ({search_s:.1f} s): lyapunov.lp is evaluated as trained", progress)
        record.update(status="clean", rounds_run=0, rounds=[], demonstrations_added=0)
        record.update(demonstrations=train_demos.n_trajectories)
        record.update(final=found.counts(), model="lyapunov.lp")
        return policy, record
    say(f"  found {_kinds(found.counts())}: refining ({s.repair_rounds} rounds at most)", progress)
    overrides = _refine_overrides(s)
    if overrides.get("time_budget") is not None:  # the stage's budget includes the search
        overrides["time_budget"] = max(float(overrides["time_budget"]) - search_s, 1.0)
    overrides["rounds"] = s.repair_rounds
    refined = refine(
        policy, scene, train_demos, falsify_with=fs, progress=progress, modulation=modulation,
        first=found, **overrides,
    )  # fmt: skip
    refined.policy.save(out / REPAIRED_FILE)
    for row in refined.rounds:
        after = row.get("after")
        say(
            f"  round {row['round']}: {row['total']} found, {row['planned']} demonstrations "
            f"added, training {row['train_status']}, after: "
            f"{'—' if after is None else _kinds(after)}",
            progress,
        )
    say(
        f"  repair {refined.status}: {refined.demonstrations_added} demonstrations added; "
        f"left: {_kinds(refined.final.counts())}; {REPAIRED_FILE} is evaluated",
        progress,
    )
    record.update(
        status=refined.status,
        rounds_run=len(refined.rounds),
        rounds=refined.rounds,
        demonstrations_added=refined.demonstrations_added,
        demonstrations=refined.demos.n_trajectories,
        kept_round=refined.kept_round,
        final=refined.final.counts(),
        model=REPAIRED_FILE,
    )
    return refined.policy, record


def _kinds(counts: dict[str, int]) -> str:
    return ", ".join(f"{v} {k}" for k, v in counts.items() if v) or "nothing"


__all__ = [
    "REPAIRED_FILE",
    "REPAIR_DEFAULTS",
    "REPAIR_FALSIFY",
    "REPAIR_KINDS",
    "check_repair",
    "repair_stage",
    "run_repair",
]
