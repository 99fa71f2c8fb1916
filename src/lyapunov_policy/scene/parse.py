"""Reading scene TOML: every key checked, errors naming the file, the key and the problem.

The readers here turn the sections of a scene file into validated values (the workspace, the
robot and obstacle hulls, settings; the values and hull tables themselves are read by
:mod:`~lyapunov_policy.scene.hull_tables`, re-exported here); :func:`~lyapunov_policy.
scene.scene.parse_scene` puts them together into a :class:`~lyapunov_policy.scene.scene.Scene`.
Every problem raises :class:`~lyapunov_policy.errors.SceneError` (``docs/scenes.md`` lists the
keys, ``docs/limits.md`` the limits on sizes and scales that are checked here).
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy import limits
from lyapunov_policy.errors import SceneError, SettingsError
from lyapunov_policy.scene.hull import ConvexHull

# Context, check_keys, hull, number, vector are used as parse.X by the other readers.
from lyapunov_policy.scene.hull_tables import (
    HULL_KEYS,
    Context,
    check_keys,
    hull,
    number,
    vector,
)
from lyapunov_policy.settings import Settings

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

FloatArray = NDArray[np.float64]
S = TypeVar("S", bound=Settings)

_TOP_KEYS = {
    "name",
    "description",
    "dimension",
    "goal",
    "lower",
    "upper",
    "velocity_limit",
    "safety_distance",
    "robot",
    "obstacles",
    "demonstrations",
    "evaluation",
    "seds",
}
_REQUIRED = ("dimension", "goal", "lower", "upper", "velocity_limit", "safety_distance", "robot")


# -- sections -----------------------------------------------------------------------------------
def read_toml(text: str, where: str) -> tuple[Context, dict[str, Any]]:
    """The decoded top-level table, its keys checked and the required ones present."""
    ctx = Context(where)
    if not isinstance(text, str):
        raise SceneError(f"{where}: the scene must be TOML text, got {type(text).__name__}")
    if len(text) > limits.MAX_SCENE_FILE_BYTES:
        raise SceneError(
            f"{where}: the scene text has {len(text)} characters, more than the limit of "
            f"{limits.MAX_SCENE_FILE_BYTES}"
        )
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{where}: not valid TOML: {exc}") from None
    except RecursionError:
        raise SceneError(
            f"{where}: not a usable scene: arrays or tables nested too deeply"
        ) from None
    check_keys(ctx, data, _TOP_KEYS, "")
    for key in _REQUIRED:
        if key not in data:
            raise ctx.err(key, "missing (required)")
    return ctx, data


def read_dimension(ctx: Context, data: dict[str, Any]) -> int:
    d = data["dimension"]
    if not isinstance(d, int) or isinstance(d, bool) or d not in (2, 3):
        raise ctx.err("dimension", f"must be the integer 2 or 3, got {d!r}")
    return d


def read_string(ctx: Context, data: dict[str, Any], key: str, default: str, empty: bool) -> str:
    """``data[key]`` (``default`` when absent), a string (non-empty unless ``empty``)."""
    value = data.get(key, default)
    if not isinstance(value, str) or not (empty or value):
        raise ctx.err(key, "expected a string" if empty else "expected a non-empty string")
    return value


def read_workspace(
    ctx: Context, data: dict[str, Any], d: int
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, float]:
    """(goal, lower, upper, velocity_limit, safety_distance), each checked."""
    goal = vector(ctx, "goal", data["goal"], d)
    lower = vector(ctx, "lower", data["lower"], d)
    upper = vector(ctx, "upper", data["upper"], d)
    if np.any(lower >= upper):
        i = int(np.argmax(lower >= upper))
        raise ctx.err("lower", f"lower[{i}] = {lower[i]} must be < upper[{i}] = {upper[i]}")
    scale = float(np.max(upper - lower))
    if scale < limits.MIN_SCENE_SCALE:
        raise ctx.err(
            "upper",
            f"the workspace's largest side is {scale:g} m, below the limit of "
            f"{limits.MIN_SCENE_SCALE:g} m",
        )
    vlim = vector(ctx, "velocity_limit", data["velocity_limit"], d, allow_scalar=True)
    if np.any(vlim <= 0):
        raise ctx.err("velocity_limit", f"every entry must be > 0, got {vlim.tolist()}")
    # The time to cross the workspace at the limit sets the trajectories' durations and dt.
    slow, fast = scale / float(np.min(vlim)), scale / float(np.max(vlim))
    if slow > limits.MAX_DURATION or fast < limits.MIN_DURATION:
        raise ctx.err(
            "velocity_limit",
            f"crossing the workspace ({scale:g} m) at {vlim.tolist()} m/s takes "
            f"{fast:.3g}..{slow:.3g} s, outside the limits [{limits.MIN_DURATION:g}, "
            f"{limits.MAX_DURATION:g}] s",
        )
    dsafe = number(ctx, "safety_distance", data["safety_distance"], positive=False)
    if dsafe < 0:
        raise ctx.err("safety_distance", f"must be >= 0, got {dsafe}")
    if dsafe > scale:
        raise ctx.err(
            "safety_distance",
            f"{dsafe:g} m is larger than the workspace ({scale:g} m): no position is free",
        )
    return goal, lower, upper, vlim, dsafe


#: ``[robot]`` keys naming the arm that carries the hull (read by ``scene.robot_spec``).
ROBOT_ARM_KEYS = {
    "urdf",
    "base_link",
    "tip_link",
    "base_pose",
    "payload",
    "rest",
    "mesh_margin",
    "max_hull_vertices",
    "free_yaw",
    "package_dirs",
}


def read_robot(ctx: Context, data: dict[str, Any], d: int) -> ConvexHull:
    """The robot hull, reference point at its frame's origin (which must lie inside); the arm
    keys (:data:`ROBOT_ARM_KEYS`, 3D only) are left to ``scene.robot_spec``."""
    table = data["robot"]
    if isinstance(table, dict) and d == 3:
        check_keys(ctx, table, HULL_KEYS | ROBOT_ARM_KEYS, "robot.")
    if isinstance(table, dict) and any(k in ROBOT_ARM_KEYS for k in table):
        if d != 3:
            raise ctx.err("robot.urdf", "an arm (urdf) needs a 3D scene")
        table = {k: v for k, v in table.items() if k not in ROBOT_ARM_KEYS}
    robot = hull(ctx, "robot", table, d, "robot")
    robot = robot.with_reference("robot", np.zeros(d))
    if not robot.contains(np.zeros(d), margin=1e-12)[0]:
        raise ctx.err("robot", "the robot's reference point (the origin) must lie inside its hull")
    return robot


def read_obstacles(ctx: Context, data: dict[str, Any], d: int) -> list[ConvexHull]:
    """The ``[[obstacles]]`` hulls in file order, names unique (an obstacle's ``motion`` key
    is left to :func:`lyapunov_policy.scene.motion.read_motion`)."""
    raw = data.get("obstacles", [])
    if not isinstance(raw, list):
        raise ctx.err("obstacles", "expected an array of tables ([[obstacles]])")
    if len(raw) > limits.MAX_OBSTACLES:
        raise ctx.err(
            "obstacles", f"{len(raw)} obstacles, more than the limit of {limits.MAX_OBSTACLES}"
        )
    out: list[ConvexHull] = []
    names: set[str] = set()
    for i, o in enumerate(raw):
        # ``motion`` is read with the obstacle's motion (lyapunov_policy.scene.motion)
        shape = {k: v for k, v in o.items() if k != "motion"} if isinstance(o, dict) else o
        h = hull(ctx, f"obstacles[{i}]", shape, d, f"obstacle{i}")
        if h.name in names:
            raise ctx.err(f"obstacles[{i}].name", f"duplicate obstacle name {h.name!r}")
        names.add(h.name)
        out.append(h)
    return out


def read_settings(ctx: Context, data: dict[str, Any], key: str, cls: type[S]) -> S:
    """Section ``key`` (absent: the defaults) as settings class ``cls``; a bad value raises
    SceneError naming ``key.field`` with the :class:`~lyapunov_policy.errors.SettingsError`'s
    message."""
    table = data.get(key, {})
    if not isinstance(table, dict):
        raise ctx.err(key, "expected a table")
    check_keys(ctx, table, {f.name for f in dataclasses.fields(cls)}, f"{key}.")
    for k, v in table.items():  # one field at a time, so that the error names its key
        try:
            cls(**{k: v})
        except SettingsError as exc:
            raise ctx.err(f"{key}.{k}", str(exc)) from None
    try:
        return cls(**table)
    except SettingsError as exc:  # a check across fields
        raise ctx.err(key, str(exc)) from None


def read_seds(ctx: Context, data: dict[str, Any]) -> int | None:
    """``[seds] components`` (None: chosen by BIC)."""
    seds = data.get("seds", {})
    if not isinstance(seds, dict):
        raise ctx.err("seds", "expected a table")
    check_keys(ctx, seds, {"components"}, "seds.")
    k = seds.get("components")
    if k is not None and (not isinstance(k, int) or isinstance(k, bool) or k < 1):
        raise ctx.err("seds.components", f"expected a positive integer, got {k!r}")
    if k is not None and k > limits.MAX_SEDS_COMPONENTS:
        raise ctx.err(
            "seds.components",
            f"{k} components, more than the limit of {limits.MAX_SEDS_COMPONENTS}",
        )
    return k


def check_sizes(
    ctx: Context, lower: FloatArray, upper: FloatArray, hulls: tuple[ConvexHull, ...]
) -> None:
    """Each hull's width and diameter against the scene scale (the workspace's largest side):
    slivers thinner than MIN_RELATIVE_WIDTH of it and hulls larger than MAX_RELATIVE_EXTENT
    times it are refused before any distance query sees them."""
    scale = float(np.max(upper - lower))
    for i, h in enumerate(hulls):
        key = "robot" if i == 0 else f"obstacles[{i - 1}]"
        if h.width < limits.MIN_RELATIVE_WIDTH * scale:
            raise ctx.err(
                key,
                f"hull {h.name!r} is a sliver: {h.width:.3g} m wide, below the limit of "
                f"{limits.MIN_RELATIVE_WIDTH:g} × the scene scale ({scale:g} m)",
            )
        if h.diameter > limits.MAX_RELATIVE_EXTENT * scale:
            raise ctx.err(
                key,
                f"hull {h.name!r} is {h.diameter:.3g} m across, above the limit of "
                f"{limits.MAX_RELATIVE_EXTENT:g} × the scene scale ({scale:g} m)",
            )
