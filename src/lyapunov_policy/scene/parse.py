"""Reading scene TOML: every key checked, errors naming the file, the key and the problem.

The readers here turn the tables of a scene file into validated values (vectors, numbers,
:class:`~lyapunov_policy.scene.hull.ConvexHull` objects, settings); :func:`~lyapunov_policy.
scene.scene.parse_scene` puts them together into a :class:`~lyapunov_policy.scene.scene.Scene`.
Every problem raises :class:`~lyapunov_policy.errors.SceneError` (``docs/scenes.md`` lists the
keys, ``docs/limits.md`` the limits on sizes and scales that are checked here).
"""

from __future__ import annotations

import dataclasses
import math
import sys
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy import limits
from lyapunov_policy.errors import GeometryError, SceneError, SettingsError
from lyapunov_policy.scene.ellipse import EllipseHull
from lyapunov_policy.scene.hull import ConvexHull
from lyapunov_policy.scene.shapes import RoundedHull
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
_SHAPES = ("vertices", "box", "cylinder", "circle", "sphere", "capsule", "ellipse", "ellipsoid")
_HULL_KEYS = {*_SHAPES, "name", "reference"}
_BOX_KEYS = {"center", "size", "angle", "rpy"}
_CYLINDER_KEYS = {"center", "radius", "height", "sides"}
_BALL_KEYS = {"center", "radius"}
_CAPSULE_KEYS = {"start", "end", "radius"}
_ELLIPSE_KEYS = {"center", "semi_axes", "angle"}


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
    if np.any(np.abs(arr) > limits.MAX_COORDINATE):
        raise ctx.err(
            key, f"values must lie within ±{limits.MAX_COORDINATE:g} (the limit), got {value!r}"
        )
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
    if abs(v) > limits.MAX_COORDINATE:
        raise ctx.err(key, f"must lie within ±{limits.MAX_COORDINATE:g} (the limit), got {value!r}")
    return v


# -- hulls --------------------------------------------------------------------------------------
def hull(ctx: Context, key: str, table: Any, d: int, default_name: str) -> ConvexHull:
    """A hull table: exactly one shape key (``vertices``, ``box``, ``cylinder``, ``circle``,
    ``sphere``, ``capsule``); optional ``name`` and ``reference``. Geometry errors are
    re-raised as SceneError naming ``key``."""
    shape_list = ", ".join(f"'{k}'" for k in _SHAPES)
    if not isinstance(table, dict):
        raise ctx.err(key, f"expected a table with one of {shape_list}")
    check_keys(ctx, table, _HULL_KEYS, f"{key}.")
    name = table.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise ctx.err(f"{key}.name", f"expected a non-empty string, got {name!r}")
    shapes = [k for k in _SHAPES if k in table]
    if len(shapes) != 1:
        raise ctx.err(key, f"give exactly one of {shape_list}")
    reader = {"cylinder": _cylinder, "vertices": _vertices, "box": _box, "circle": _circle,
              "sphere": _sphere, "capsule": _capsule, "ellipse": _ellipse,
              "ellipsoid": _ellipsoid}[shapes[0]]  # fmt: skip
    try:
        out = reader(ctx, key, table[shapes[0]], d, name)
        if "reference" in table:
            ref = vector(ctx, f"{key}.reference", table["reference"], d)
            out = out.with_reference(name, ref)
        out.check_coal_limits()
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
    if sides > limits.MAX_CYLINDER_SIDES:
        raise ctx.err(
            f"{key}.cylinder.sides",
            f"{sides} sides, more than the limit of {limits.MAX_CYLINDER_SIDES} (coal's Convex "
            f"stores at most {limits.MAX_VERTEX_NEIGHBORS} neighbours per vertex of a cap)",
        )
    return ConvexHull.cylinder(
        vector(ctx, f"{key}.cylinder.center", cyl["center"], 3),
        number(ctx, f"{key}.cylinder.radius", cyl["radius"]),
        number(ctx, f"{key}.cylinder.height", cyl["height"]),
        sides,
        name=name,
    )


def _circle(ctx: Context, key: str, ball: Any, d: int, name: str) -> ConvexHull:
    """``circle`` = {center, radius} (2D): an exact disc."""
    if d != 2:
        raise ctx.err(f"{key}.circle", "circles are 2D shapes; a 3D scene takes 'sphere'")
    return _ball(ctx, f"{key}.circle", ball, d, name)


def _sphere(ctx: Context, key: str, ball: Any, d: int, name: str) -> ConvexHull:
    """``sphere`` = {center, radius} (3D): an exact ball."""
    if d != 3:
        raise ctx.err(f"{key}.sphere", "spheres are 3D shapes; a 2D scene takes 'circle'")
    return _ball(ctx, f"{key}.sphere", ball, d, name)


def _ball(ctx: Context, key: str, ball: Any, d: int, name: str) -> ConvexHull:
    if not isinstance(ball, dict):
        raise ctx.err(key, "expected a table {center, radius}")
    check_keys(ctx, ball, _BALL_KEYS, f"{key}.")
    for req in ("center", "radius"):
        if req not in ball:
            raise ctx.err(f"{key}.{req}", "missing")
    center = vector(ctx, f"{key}.center", ball["center"], d)
    radius = number(ctx, f"{key}.radius", ball["radius"])
    maker = RoundedHull.circle if d == 2 else RoundedHull.sphere
    return maker(center, radius, name=name)


def _capsule(ctx: Context, key: str, cap: Any, d: int, name: str) -> ConvexHull:
    """``capsule`` = {start, end, radius}: the points within radius of the segment."""
    if not isinstance(cap, dict):
        raise ctx.err(f"{key}.capsule", "expected a table {start, end, radius}")
    check_keys(ctx, cap, _CAPSULE_KEYS, f"{key}.capsule.")
    for req in ("start", "end", "radius"):
        if req not in cap:
            raise ctx.err(f"{key}.capsule.{req}", "missing")
    start = vector(ctx, f"{key}.capsule.start", cap["start"], d)
    end = vector(ctx, f"{key}.capsule.end", cap["end"], d)
    radius = number(ctx, f"{key}.capsule.radius", cap["radius"])
    return RoundedHull.capsule(start, end, radius, name=name)


def _ellipse(ctx: Context, key: str, ell: Any, d: int, name: str) -> ConvexHull:
    """``ellipse`` = {center, semi_axes = [a, b], angle = 0} (2D obstacles): an exact ellipse,
    its a-axis turned ``angle`` rad from the x axis."""
    if d != 2:
        raise ctx.err(f"{key}.ellipse", "ellipses are 2D shapes (a 3D ellipsoid is not available)")
    if key == "robot":
        raise ctx.err(
            "robot.ellipse",
            "an ellipse robot hull is not available; describe the robot by vertices, a box, a "
            "circle or a capsule",
        )
    if not isinstance(ell, dict):
        raise ctx.err(f"{key}.ellipse", "expected a table {center, semi_axes, angle}")
    check_keys(ctx, ell, _ELLIPSE_KEYS, f"{key}.ellipse.")
    for req in ("center", "semi_axes"):
        if req not in ell:
            raise ctx.err(f"{key}.ellipse.{req}", "missing")
    center = vector(ctx, f"{key}.ellipse.center", ell["center"], 2)
    axes = vector(ctx, f"{key}.ellipse.semi_axes", ell["semi_axes"], 2)
    angle = number(ctx, f"{key}.ellipse.angle", ell.get("angle", 0.0), positive=False)
    return EllipseHull.ellipse(center, axes, angle, name=name)


def _ellipsoid(ctx: Context, key: str, ell: Any, d: int, name: str) -> ConvexHull:
    """``ellipsoid``: refused with a clear error (no exact 3D kernel yet)."""
    raise ctx.err(
        f"{key}.ellipsoid",
        "exact ellipsoids are not available yet; use a sphere, a capsule or a box (vertices)",
    )


def _vertices(ctx: Context, key: str, verts: Any, d: int, name: str) -> ConvexHull:
    if not isinstance(verts, list) or not all(isinstance(v, list) for v in verts):
        raise ctx.err(f"{key}.vertices", "expected a list of points")
    n_max = limits.MAX_POLYGON_VERTICES if d == 2 else limits.MAX_HULL_VERTICES
    if len(verts) > n_max:
        why = " (coal's limit on a 2D prism)" if d == 2 else ""
        raise ctx.err(
            f"{key}.vertices",
            f"{len(verts)} vertices, more than the limit of {n_max} per {d}D hull{why}; "
            "split the obstacle into several convex hulls or simplify it",
        )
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
        check_keys(ctx, table, _HULL_KEYS | ROBOT_ARM_KEYS, "robot.")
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
