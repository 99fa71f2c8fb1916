"""Reading scene TOML: every key checked, errors naming the file, the key and the problem.

The readers here turn the tables of a scene file into validated values (vectors, numbers,
:class:`~lyapunov_policy.scene.hull.ConvexHull` objects, settings); :func:`~lyapunov_policy.
scene.scene.parse_scene` puts them together into a :class:`~lyapunov_policy.scene.scene.Scene`.
Every problem raises :class:`~lyapunov_policy.errors.SceneError` (``docs/scenes.md`` lists the
keys).
"""

from __future__ import annotations

import dataclasses
import math
import sys
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.errors import GeometryError, SceneError, SettingsError
from lyapunov_policy.scene.hull import ConvexHull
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
_HULL_KEYS = {"vertices", "box", "cylinder", "name", "reference"}
_BOX_KEYS = {"center", "size", "angle", "rpy"}
_CYLINDER_KEYS = {"center", "radius", "height", "sides"}


class Context:
    """Builds error messages that name the file and key."""

    def __init__(self, where: str) -> None:
        self.where = where

    def err(self, key: str, problem: str) -> SceneError:
        return SceneError(f"{self.where}: key '{key}': {problem}")


# -- values -------------------------------------------------------------------------------------
def check_keys(ctx: Context, table: dict[str, Any], allowed: set[str], prefix: str) -> None:
    """SceneError naming the first key of ``table`` that is not ``allowed``."""
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ctx.err(
            f"{prefix}{unknown[0]}",
            f"unknown key (allowed: {', '.join(sorted(allowed))})",
        )


def vector(ctx: Context, key: str, value: Any, d: int, allow_scalar: bool = False) -> FloatArray:
    """(d,) finite floats from a list of d numbers (or one number with ``allow_scalar``)."""
    if allow_scalar and isinstance(value, int | float) and not isinstance(value, bool):
        value = [value] * d
    if not isinstance(value, list) or not all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in value
    ):
        raise ctx.err(key, f"expected a list of {d} numbers, got {value!r}")
    if len(value) != d:
        raise ctx.err(key, f"expected {d} numbers for a {d}D scene, got {len(value)}")
    arr = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise ctx.err(key, f"values must be finite, got {value!r}")
    return arr


def number(ctx: Context, key: str, value: Any, positive: bool = True) -> float:
    """A finite float (> 0 unless ``positive`` is False)."""
    if not isinstance(value, int | float) or isinstance(value, bool):
        raise ctx.err(key, f"expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ctx.err(key, f"must be finite, got {value!r}")
    if positive and v <= 0:
        raise ctx.err(key, f"must be > 0, got {value!r}")
    return v


# -- hulls --------------------------------------------------------------------------------------
def hull(ctx: Context, key: str, table: Any, d: int, default_name: str) -> ConvexHull:
    """A hull table: exactly one of ``vertices``, ``box``, ``cylinder``; optional ``name`` and
    ``reference``. Geometry errors are re-raised as SceneError naming ``key``."""
    if not isinstance(table, dict):
        raise ctx.err(key, "expected a table with 'vertices', 'box' or 'cylinder'")
    check_keys(ctx, table, _HULL_KEYS, f"{key}.")
    name = str(table.get("name", default_name))
    shapes = [k for k in ("vertices", "box", "cylinder") if k in table]
    if len(shapes) != 1:
        raise ctx.err(key, "give exactly one of 'vertices', 'box' or 'cylinder'")
    reader = {"cylinder": _cylinder, "vertices": _vertices, "box": _box}[shapes[0]]
    try:
        out = reader(ctx, key, table[shapes[0]], d, name)
        if "reference" in table:
            ref = vector(ctx, f"{key}.reference", table["reference"], d)
            out = ConvexHull(out.vertices, name=name, reference=ref)
    except GeometryError as exc:
        raise ctx.err(key, str(exc)) from None
    return out


def _cylinder(ctx: Context, key: str, cyl: Any, d: int, name: str) -> ConvexHull:
    if d != 3:
        raise ctx.err(f"{key}.cylinder", "cylinders are 3D shapes (upright, axis along z)")
    if not isinstance(cyl, dict):
        raise ctx.err(f"{key}.cylinder", "expected a table {center, radius, height, sides}")
    check_keys(ctx, cyl, _CYLINDER_KEYS, f"{key}.cylinder.")
    for req in ("center", "radius", "height"):
        if req not in cyl:
            raise ctx.err(f"{key}.cylinder.{req}", "missing")
    sides = cyl.get("sides", 32)
    if not isinstance(sides, int) or isinstance(sides, bool) or sides < 3:
        raise ctx.err(f"{key}.cylinder.sides", f"expected an integer >= 3, got {sides!r}")
    return ConvexHull.cylinder(
        vector(ctx, f"{key}.cylinder.center", cyl["center"], 3),
        number(ctx, f"{key}.cylinder.radius", cyl["radius"]),
        number(ctx, f"{key}.cylinder.height", cyl["height"]),
        sides,
        name=name,
    )


def _vertices(ctx: Context, key: str, verts: Any, d: int, name: str) -> ConvexHull:
    if not isinstance(verts, list) or not all(isinstance(v, list) for v in verts):
        raise ctx.err(f"{key}.vertices", "expected a list of points")
    pts = [vector(ctx, f"{key}.vertices[{i}]", v, d) for i, v in enumerate(verts)]
    return ConvexHull(np.array(pts).reshape(-1, d), name=name)


def _box(ctx: Context, key: str, box: Any, d: int, name: str) -> ConvexHull:
    if not isinstance(box, dict):
        raise ctx.err(f"{key}.box", "expected a table {center, size, angle|rpy}")
    check_keys(ctx, box, _BOX_KEYS, f"{key}.box.")
    for req in ("center", "size"):
        if req not in box:
            raise ctx.err(f"{key}.box.{req}", "missing")
    center = vector(ctx, f"{key}.box.center", box["center"], d)
    size = vector(ctx, f"{key}.box.size", box["size"], d)
    if d == 2:
        if "rpy" in box:
            raise ctx.err(f"{key}.box.rpy", "2D boxes take 'angle' (rad)")
        angle: Any = number(ctx, f"{key}.box.angle", box.get("angle", 0.0), False)
    else:
        if "angle" in box:
            raise ctx.err(f"{key}.box.angle", "3D boxes take 'rpy' = [roll, pitch, yaw]")
        angle = vector(ctx, f"{key}.box.rpy", box.get("rpy", [0.0, 0.0, 0.0]), 3)
    return ConvexHull.box(center, size, angle, name=name)


# -- sections -----------------------------------------------------------------------------------
def read_toml(text: str, where: str) -> tuple[Context, dict[str, Any]]:
    """The decoded top-level table, its keys checked and the required ones present."""
    ctx = Context(where)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{where}: not valid TOML: {exc}") from None
    check_keys(ctx, data, _TOP_KEYS, "")
    for key in _REQUIRED:
        if key not in data:
            raise ctx.err(key, "missing (required)")
    return ctx, data


def read_dimension(ctx: Context, data: dict[str, Any]) -> int:
    d = data["dimension"]
    if d not in (2, 3) or isinstance(d, bool):
        raise ctx.err("dimension", f"must be 2 or 3, got {d!r}")
    return int(d)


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
    vlim = vector(ctx, "velocity_limit", data["velocity_limit"], d, allow_scalar=True)
    if np.any(vlim <= 0):
        raise ctx.err("velocity_limit", f"every entry must be > 0, got {vlim.tolist()}")
    dsafe = number(ctx, "safety_distance", data["safety_distance"], positive=False)
    if dsafe < 0:
        raise ctx.err("safety_distance", f"must be >= 0, got {dsafe}")
    return goal, lower, upper, vlim, dsafe


def read_robot(ctx: Context, data: dict[str, Any], d: int) -> ConvexHull:
    """The robot hull, reference point at its frame's origin (which must lie inside)."""
    robot = hull(ctx, "robot", data["robot"], d, "robot")
    robot = ConvexHull(robot.vertices, name="robot", reference=np.zeros(d))
    if not robot.contains(np.zeros(d), margin=1e-12)[0]:
        raise ctx.err("robot", "the robot's reference point (the origin) must lie inside its hull")
    return robot


def read_obstacles(ctx: Context, data: dict[str, Any], d: int) -> list[ConvexHull]:
    """The ``[[obstacles]]`` hulls in file order, names unique."""
    raw = data.get("obstacles", [])
    if not isinstance(raw, list):
        raise ctx.err("obstacles", "expected an array of tables ([[obstacles]])")
    out: list[ConvexHull] = []
    names: set[str] = set()
    for i, o in enumerate(raw):
        h = hull(ctx, f"obstacles[{i}]", o, d, f"obstacle{i}")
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
    return k
