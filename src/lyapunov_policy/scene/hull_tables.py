"""Reading the hull tables of a scene file and the values in them: every key checked, errors
naming the file, the key and the problem.

:class:`Context` builds the error messages, :func:`vector` and :func:`number` read validated
values, :func:`hull` reads one robot or obstacle table (exactly one shape key: ``vertices``,
``box``, ``cylinder``, ``circle``, ``sphere``, ``capsule``, ``ellipse``, ``ellipsoid``,
``exact_cylinder``; ``docs/scenes.md`` lists the keys, ``docs/limits.md`` the limits checked
here). :mod:`~lyapunov_policy.scene.parse` reads the scene's sections with them (and
re-exports them).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy import limits
from lyapunov_policy.errors import GeometryError, SceneError
from lyapunov_policy.scene.ellipse import EllipseHull
from lyapunov_policy.scene.hull import ConvexHull
from lyapunov_policy.scene.shapes import RoundedHull
from lyapunov_policy.scene.solids import CylinderHull, EllipsoidHull

FloatArray = NDArray[np.float64]

_SHAPES = ("vertices", "box", "cylinder", "circle", "sphere", "capsule", "ellipse", "ellipsoid",
           "exact_cylinder")  # fmt: skip
#: The keys of a robot or obstacle table: one shape key, ``name`` and ``reference``.
HULL_KEYS = {*_SHAPES, "name", "reference"}
_BOX_KEYS = {"center", "size", "angle", "rpy"}
_CYLINDER_KEYS = {"center", "radius", "height", "sides"}
_BALL_KEYS = {"center", "radius"}
_CAPSULE_KEYS = {"start", "end", "radius"}
_ELLIPSE_KEYS = {"center", "semi_axes", "angle"}
_ELLIPSOID_KEYS = {"center", "semi_axes", "rpy"}
_EXACT_CYLINDER_KEYS = {"center", "radius", "height", "axis"}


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
    ``sphere``, ``capsule``, ``ellipse``, ``ellipsoid``, ``exact_cylinder``); optional ``name``
    and ``reference``. Geometry errors are
    re-raised as SceneError naming ``key``."""
    shape_list = ", ".join(f"'{k}'" for k in _SHAPES)
    if not isinstance(table, dict):
        raise ctx.err(key, f"expected a table with one of {shape_list}")
    check_keys(ctx, table, HULL_KEYS, f"{key}.")
    name = table.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise ctx.err(f"{key}.name", f"expected a non-empty string, got {name!r}")
    shapes = [k for k in _SHAPES if k in table]
    if len(shapes) != 1:
        raise ctx.err(key, f"give exactly one of {shape_list}")
    reader = {"cylinder": _cylinder, "vertices": _vertices, "box": _box, "circle": _circle,
              "sphere": _sphere, "capsule": _capsule, "ellipse": _ellipse,
              "ellipsoid": _ellipsoid, "exact_cylinder": _exact_cylinder}[shapes[0]]  # fmt: skip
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
    """``ellipse`` = {center, semi_axes = [a, b], angle = 0} (2D obstacles and robot): an exact
    ellipse, its a-axis turned ``angle`` rad from the x axis."""
    if d != 2:
        raise ctx.err(f"{key}.ellipse", "ellipses are 2D shapes; a 3D scene takes 'ellipsoid'")
    if not isinstance(ell, dict):
        raise ctx.err(f"{key}.ellipse", "expected a table {center, semi_axes, angle}")
    check_keys(ctx, ell, _ELLIPSE_KEYS, f"{key}.ellipse.")
    for req in ("center", "semi_axes"):
        if req not in ell:
            raise ctx.err(f"{key}.ellipse.{req}", "missing")
    center = vector(ctx, f"{key}.ellipse.center", ell["center"], 2)
    axes = vector(ctx, f"{key}.ellipse.semi_axes", ell["semi_axes"], 2)
    angle = number(ctx, f"{key}.ellipse.angle", ell.get("angle", 0.0), positive=False)
    if key == "robot":  # the robot's frame stays at the world origin (its reference point)
        return EllipseHull.robot_ellipse(center, axes, angle, name=name)
    return EllipseHull.ellipse(center, axes, angle, name=name)


def _solid_table(ctx: Context, key: str, table: Any, d: int, allowed: set[str],
                 required: tuple[str, ...]) -> None:  # fmt: skip
    """SceneError unless ``table`` is a 3D solid's table with the ``required`` fields."""
    shape = key.rsplit(".", 1)[-1]
    if d != 3:
        raise ctx.err(key, f"'{shape}' is a 3D shape; a 2D scene takes 'ellipse' or 'circle'")
    if not isinstance(table, dict):
        raise ctx.err(key, f"expected a table {{{', '.join(sorted(allowed))}}}")
    check_keys(ctx, table, allowed, f"{key}.")
    for req in required:
        if req not in table:
            raise ctx.err(f"{key}.{req}", "missing")


def _ellipsoid(ctx: Context, key: str, ell: Any, d: int, name: str) -> ConvexHull:
    """``ellipsoid`` = {center, semi_axes = [a, b, c], rpy = [0, 0, 0]} (3D): an exact
    ellipsoid, its semi-axes along the frame turned by rpy."""
    k = f"{key}.ellipsoid"
    _solid_table(ctx, k, ell, d, _ELLIPSOID_KEYS, ("center", "semi_axes"))
    out = EllipsoidHull.of(
        vector(ctx, f"{k}.center", ell["center"], 3),
        vector(ctx, f"{k}.semi_axes", ell["semi_axes"], 3),
        vector(ctx, f"{k}.rpy", ell.get("rpy", [0.0, 0.0, 0.0]), 3),
        name=name,
    )
    return out.as_robot() if key == "robot" else out


def _exact_cylinder(ctx: Context, key: str, cyl: Any, d: int, name: str) -> ConvexHull:
    """``exact_cylinder`` = {center, radius, height, axis = [0, 0, 1]} (3D): an exact round
    cylinder (``cylinder`` is the ``sides``-gon prism around one)."""
    k = f"{key}.exact_cylinder"
    _solid_table(ctx, k, cyl, d, _EXACT_CYLINDER_KEYS, ("center", "radius", "height"))
    out = CylinderHull.of(
        vector(ctx, f"{k}.center", cyl["center"], 3),
        number(ctx, f"{k}.radius", cyl["radius"]),
        number(ctx, f"{k}.height", cyl["height"]),
        vector(ctx, f"{k}.axis", cyl.get("axis", [0.0, 0.0, 1.0]), 3),
        name=name,
    )
    return out.as_robot() if key == "robot" else out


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
