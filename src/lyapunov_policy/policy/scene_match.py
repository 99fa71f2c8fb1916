"""The scene a policy was trained for: its record in the model file and :func:`check_scene`.

A policy trained from demonstrations that carry a scene remembers it (``trained_on``: the
scene's name, dimension, goal and a geometry :func:`scene_fingerprint`); :func:`check_scene`
refuses a scene with another goal or dimension
(:class:`~lyapunov_policy.errors.SceneMismatchError`) and warns when only the geometry differs.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from lyapunov_policy.errors import ModelFileError, SceneMismatchError, SceneMismatchWarning
from lyapunov_policy.files import fingerprint
from lyapunov_policy.policy.checks import MAX_DIMENSION, _kind, config_number
from lyapunov_policy.policy.contract import Policy, training_scene


def scene_fingerprint(scene: Any) -> str:
    """16 hex digits over what makes a scene's geometry: goal, limits, robot and obstacle
    vertices (:func:`~lyapunov_policy.files.fingerprint`; names and settings do not count)."""
    hulls = [np.asarray(scene.robot.vertices, dtype=np.float64)]
    hulls += [np.asarray(o.hull.vertices, dtype=np.float64) for o in scene.obstacles]
    sizes = np.array([h.shape[0] for h in hulls], dtype=np.int64)
    parts = [np.asarray(a, dtype=np.float64) for a in (scene.goal, scene.lower, scene.upper)]
    return fingerprint(*parts, sizes, *hulls, digits=16)


def scene_record(scene: Any) -> dict[str, Any]:
    """What a model file remembers of its training scene: name, dimension, goal, fingerprint."""
    return {
        "name": str(scene.name),
        "dimension": int(scene.dimension),
        "goal": [float(v) for v in np.asarray(scene.goal).ravel()],
        "fingerprint": scene_fingerprint(scene),
    }


def read_scene_record(record: Any) -> dict[str, Any] | None:
    """A model file's ``trained_on`` entry, checked (None stays None)."""
    if record is None:
        return None
    if not isinstance(record, dict):
        raise ModelFileError(f"config field 'trained_on' must be a table, got {_kind(record)}")
    name, fp = record.get("name"), record.get("fingerprint")
    if not isinstance(name, str) or not isinstance(fp, str):
        raise ModelFileError("config field 'trained_on' needs a string name and fingerprint")
    d = config_number(record, "dimension", "trained_on", 1, maximum=MAX_DIMENSION, integer=True)
    goal = record.get("goal")
    if not isinstance(goal, list) or len(goal) != d:
        raise ModelFileError(f"config field 'trained_on.goal' must be {d} numbers")
    g = [config_number(dict(enumerate(goal)), i, "trained_on.goal") for i in range(d)]
    return {"name": name, "dimension": d, "goal": g, "fingerprint": fp}


def check_scene(policy: Policy, scene: Any, allow_mismatch: bool = False) -> None:
    """Refuse to use ``policy`` on ``scene`` when they cannot belong together.

    Another dimension always raises :class:`SceneMismatchError` (the policy cannot run there);
    another goal (the policy's own, which every policy has, so old files are checked too)
    raises it unless ``allow_mismatch`` (then it warns); a recorded training scene whose
    geometry (:func:`scene_fingerprint`) differs warns :class:`SceneMismatchWarning`.
    """
    record = training_scene(policy)
    trained = f" (trained on scene {record['name']!r})" if record is not None else ""
    if policy.dimension != scene.dimension:
        raise SceneMismatchError(
            f"the policy is {policy.dimension}D{trained} but scene {scene.name!r} is "
            f"{scene.dimension}D; a policy runs only in its own dimension"
        )
    goal = np.asarray(scene.goal, dtype=np.float64)
    if not np.allclose(policy.goal, goal, rtol=0.0, atol=1e-6 * max(float(scene.scale), 1e-9)):
        message = (
            f"the policy's goal {np.round(policy.goal, 6).tolist()}{trained} differs from the "
            f"goal {np.round(goal, 6).tolist()} of scene {scene.name!r}: it would converge to "
            "its own goal"
        )
        if not allow_mismatch:
            raise SceneMismatchError(
                f"{message}; pass --scene-mismatch ok (check_scene(..., allow_mismatch=True)) "
                "to use it anyway"
            )
        warnings.warn(message, SceneMismatchWarning, stacklevel=2)
    elif record is not None and record["fingerprint"] != scene_fingerprint(scene):
        warnings.warn(
            f"scene {scene.name!r} differs from the scene {record['name']!r} the policy was "
            "trained on (same goal and dimension, other limits, robot or obstacles): its "
            "training results need not carry over",
            SceneMismatchWarning,
            stacklevel=2,
        )
