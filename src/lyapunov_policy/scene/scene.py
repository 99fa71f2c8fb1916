"""Scenes: the user's description of a task (workspace limits, goal, robot hull, obstacles).

A scene is a TOML file; every key is documented in ``docs/scenes.md``. :func:`load_scene`
takes a built-in name (``hallway``, ``cross``) or a path, validates everything and returns a
frozen :class:`Scene`. Errors name the file, the key and the problem.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.errors import GeometryError, SceneError
from lyapunov_policy.scene.geometry import ConvexHull, TranslationalClearance

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

FloatArray = NDArray[np.float64]

BUILTIN_SCENES = ("hallway", "cross", "shelf")


@dataclass(frozen=True)
class DemonstrationSettings:
    """``[demonstrations]``: how the start grid and each trajectory optimization are set up."""

    grid_step: float = 0.1  # spacing of the grid of start positions, m
    via_points: int = 50  # N: the trajectory has N+1 positions and N segments
    duration: float | None = None  # T = N·dt in s; None: chosen from the path length and v_max


@dataclass(frozen=True)
class EvaluationSettings:
    """``[evaluation]``: rollouts used by evaluation, plots and the CLI."""

    dt: float = 0.01  # Euler step, s
    steps: int = 1000  # maximum number of steps per rollout
    tolerance: float = 0.01  # a rollout has reached the goal within this distance, m
    dense_grid_step: float | None = None  # dense start grid; None: grid_step / 3


@dataclass(frozen=True)
class Obstacle:
    """One convex obstacle (non-convex obstacles are several of these)."""

    name: str
    hull: ConvexHull  # world-frame vertices


@dataclass(frozen=True, eq=False)
class Scene:
    """A validated task description. Positions are in metres, velocities in m/s."""

    name: str
    dimension: int
    goal: FloatArray  # (d,) x_g
    lower: FloatArray  # (d,) position limits x−
    upper: FloatArray  # (d,) position limits x+
    velocity_limit: FloatArray  # (d,) |v_i| <= limit_i
    safety_distance: float  # d_safe
    robot: ConvexHull  # robot frame, reference point at the origin
    obstacles: tuple[Obstacle, ...]
    demonstrations: DemonstrationSettings = field(default_factory=DemonstrationSettings)
    evaluation: EvaluationSettings = field(default_factory=EvaluationSettings)
    seds_components: int | None = None  # K for SEDS; None: chosen by BIC
    description: str = ""
    source: str = ""  # the TOML text the scene was loaded from
    path: str = ""  # where it was loaded from ("builtin:NAME" for built-in scenes)

    @property
    def scale(self) -> float:
        """Largest side of the workspace box, m."""
        return float(np.max(self.upper - self.lower))

    @property
    def obstacle_hulls(self) -> tuple[ConvexHull, ...]:
        return tuple(o.hull for o in self.obstacles)

    @cached_property
    def clearance(self) -> TranslationalClearance | None:
        """Batched exact signed distance of the robot to every obstacle (None: no obstacles)."""
        if not self.obstacles:
            return None
        return TranslationalClearance(self.robot, self.obstacle_hulls)

    def distances(self, positions: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Signed distances (B, n_obs) and normals (B, n_obs, d), obstacle to robot."""
        x = np.atleast_2d(np.asarray(positions, dtype=np.float64))
        if self.clearance is None:
            return np.full((len(x), 0), np.inf), np.zeros((len(x), 0, self.dimension))
        return self.clearance(x)

    def min_distance(self, positions: ArrayLike) -> FloatArray:
        """(B,) signed distance from the robot at each position to the nearest obstacle, m."""
        d, _ = self.distances(positions)
        return d.min(axis=1) if d.shape[1] else np.full(len(d), np.inf)

    def within_limits(self, positions: ArrayLike, tol: float = 1e-9) -> NDArray[np.bool_]:
        x = np.atleast_2d(np.asarray(positions, dtype=np.float64))
        return np.all((x >= self.lower - tol) & (x <= self.upper + tol), axis=1)

    def is_free(self, positions: ArrayLike, margin: float | None = None) -> NDArray[np.bool_]:
        """(B,) inside the limits and at least ``margin`` (default d_safe) from every obstacle."""
        m = self.safety_distance if margin is None else margin
        x = np.atleast_2d(np.asarray(positions, dtype=np.float64))
        return self.within_limits(x) & (self.min_distance(x) >= m)

    def grid(self, step: float | None = None) -> FloatArray:
        """(K, d) grid points lower + k·step inside the limits (K grows as (extent/step)^d)."""
        h = self.demonstrations.grid_step if step is None else step
        if not (h > 0 and math.isfinite(h)):
            raise SceneError(f"scene {self.name!r}: grid step must be > 0, got {h}")
        axes = [
            np.arange(lo, hi + 1e-9 * max(1.0, hi - lo), h)
            for lo, hi in zip(self.lower, self.upper, strict=True)
        ]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, self.dimension)

    def valid_starts(self, step: float | None = None) -> FloatArray:
        """Grid points that are free (≥ d_safe from obstacles) and not already at the goal."""
        g = self.grid(step)
        far = np.linalg.norm(g - self.goal, axis=1) > self.evaluation.tolerance
        return g[self.is_free(g) & far]

    def dense_starts(self) -> FloatArray:
        step = self.evaluation.dense_grid_step or self.demonstrations.grid_step / 3.0
        return self.valid_starts(step)


# --------------------------------------------------------------------------------------------
# Loading and validation
# --------------------------------------------------------------------------------------------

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
_SECTION_KEYS: dict[str, type] = {
    "demonstrations": DemonstrationSettings,
    "evaluation": EvaluationSettings,
}


class _Ctx:
    """Builds error messages that name the file and key."""

    def __init__(self, where: str) -> None:
        self.where = where

    def err(self, key: str, problem: str) -> SceneError:
        return SceneError(f"{self.where}: key '{key}': {problem}")


def _check_keys(ctx: _Ctx, table: dict[str, Any], allowed: set[str], prefix: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ctx.err(
            f"{prefix}{unknown[0]}",
            f"unknown key (allowed: {', '.join(sorted(allowed))})",
        )


def _vector(ctx: _Ctx, key: str, value: Any, d: int, allow_scalar: bool = False) -> FloatArray:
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


def _number(ctx: _Ctx, key: str, value: Any, positive: bool = True) -> float:
    if not isinstance(value, int | float) or isinstance(value, bool):
        raise ctx.err(key, f"expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ctx.err(key, f"must be finite, got {value!r}")
    if positive and v <= 0:
        raise ctx.err(key, f"must be > 0, got {value!r}")
    return v


def _hull(ctx: _Ctx, key: str, table: Any, d: int, default_name: str) -> ConvexHull:
    if not isinstance(table, dict):
        raise ctx.err(key, "expected a table with 'vertices', 'box' or 'cylinder'")
    _check_keys(ctx, table, _HULL_KEYS, f"{key}.")
    name = str(table.get("name", default_name))
    shapes = [k for k in ("vertices", "box", "cylinder") if k in table]
    if len(shapes) != 1:
        raise ctx.err(key, "give exactly one of 'vertices', 'box' or 'cylinder'")
    try:
        if shapes[0] == "cylinder":
            cyl = table["cylinder"]
            if d != 3:
                raise ctx.err(f"{key}.cylinder", "cylinders are 3D shapes (upright, axis along z)")
            if not isinstance(cyl, dict):
                raise ctx.err(f"{key}.cylinder", "expected a table {center, radius, height, sides}")
            _check_keys(ctx, cyl, _CYLINDER_KEYS, f"{key}.cylinder.")
            for req in ("center", "radius", "height"):
                if req not in cyl:
                    raise ctx.err(f"{key}.cylinder.{req}", "missing")
            sides = cyl.get("sides", 32)
            if not isinstance(sides, int) or isinstance(sides, bool) or sides < 3:
                raise ctx.err(f"{key}.cylinder.sides", f"expected an integer >= 3, got {sides!r}")
            hull = ConvexHull.cylinder(
                _vector(ctx, f"{key}.cylinder.center", cyl["center"], 3),
                _number(ctx, f"{key}.cylinder.radius", cyl["radius"]),
                _number(ctx, f"{key}.cylinder.height", cyl["height"]),
                sides,
                name=name,
            )
        elif shapes[0] == "vertices":
            verts = table["vertices"]
            if not isinstance(verts, list) or not all(isinstance(v, list) for v in verts):
                raise ctx.err(f"{key}.vertices", "expected a list of points")
            pts = [_vector(ctx, f"{key}.vertices[{i}]", v, d) for i, v in enumerate(verts)]
            hull = ConvexHull(np.array(pts).reshape(-1, d), name=name)
        else:
            box = table["box"]
            if not isinstance(box, dict):
                raise ctx.err(f"{key}.box", "expected a table {center, size, angle|rpy}")
            _check_keys(ctx, box, _BOX_KEYS, f"{key}.box.")
            for req in ("center", "size"):
                if req not in box:
                    raise ctx.err(f"{key}.box.{req}", "missing")
            center = _vector(ctx, f"{key}.box.center", box["center"], d)
            size = _vector(ctx, f"{key}.box.size", box["size"], d)
            if d == 2:
                if "rpy" in box:
                    raise ctx.err(f"{key}.box.rpy", "2D boxes take 'angle' (rad)")
                angle: Any = _number(ctx, f"{key}.box.angle", box.get("angle", 0.0), False)
            else:
                if "angle" in box:
                    raise ctx.err(f"{key}.box.angle", "3D boxes take 'rpy' = [roll, pitch, yaw]")
                angle = _vector(ctx, f"{key}.box.rpy", box.get("rpy", [0.0, 0.0, 0.0]), 3)
            hull = ConvexHull.box(center, size, angle, name=name)
        if "reference" in table:
            ref = _vector(ctx, f"{key}.reference", table["reference"], d)
            hull = ConvexHull(hull.vertices, name=name, reference=ref)
    except GeometryError as exc:
        raise ctx.err(key, str(exc)) from None
    return hull


def _settings(ctx: _Ctx, key: str, table: Any, cls: type) -> Any:
    if not isinstance(table, dict):
        raise ctx.err(key, "expected a table")
    fields = {f.name for f in dataclasses.fields(cls)}
    _check_keys(ctx, table, fields, f"{key}.")
    kwargs: dict[str, Any] = {}
    for k, v in table.items():
        default = getattr(cls(), k)
        if isinstance(default, bool):
            raise ctx.err(f"{key}.{k}", "unsupported")
        if k in ("via_points", "steps"):
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ctx.err(f"{key}.{k}", f"expected a positive integer, got {v!r}")
            kwargs[k] = v
        else:
            kwargs[k] = _number(ctx, f"{key}.{k}", v)
    return cls(**kwargs)


def parse_scene(text: str, where: str = "<string>") -> Scene:
    """Parse and validate scene TOML ``text``; ``where`` names the source in error messages."""
    ctx = _Ctx(where)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{where}: not valid TOML: {exc}") from None
    _check_keys(ctx, data, _TOP_KEYS, "")
    for key in _REQUIRED:
        if key not in data:
            raise ctx.err(key, "missing (required)")
    d = data["dimension"]
    if d not in (2, 3) or isinstance(d, bool):
        raise ctx.err("dimension", f"must be 2 or 3, got {d!r}")
    name = data.get("name", Path(where).stem)
    if not isinstance(name, str) or not name:
        raise ctx.err("name", "expected a non-empty string")
    goal = _vector(ctx, "goal", data["goal"], d)
    lower = _vector(ctx, "lower", data["lower"], d)
    upper = _vector(ctx, "upper", data["upper"], d)
    if np.any(lower >= upper):
        i = int(np.argmax(lower >= upper))
        raise ctx.err("lower", f"lower[{i}] = {lower[i]} must be < upper[{i}] = {upper[i]}")
    vlim = _vector(ctx, "velocity_limit", data["velocity_limit"], d, allow_scalar=True)
    if np.any(vlim <= 0):
        raise ctx.err("velocity_limit", f"every entry must be > 0, got {vlim.tolist()}")
    dsafe = _number(ctx, "safety_distance", data["safety_distance"], positive=False)
    if dsafe < 0:
        raise ctx.err("safety_distance", f"must be >= 0, got {dsafe}")
    robot = _hull(ctx, "robot", data["robot"], d, "robot")
    robot = ConvexHull(robot.vertices, name="robot", reference=np.zeros(d))
    if not robot.contains(np.zeros(d), margin=1e-12)[0]:
        raise ctx.err("robot", "the robot's reference point (the origin) must lie inside its hull")
    obstacles_raw = data.get("obstacles", [])
    if not isinstance(obstacles_raw, list):
        raise ctx.err("obstacles", "expected an array of tables ([[obstacles]])")
    obstacles = []
    names: set[str] = set()
    for i, o in enumerate(obstacles_raw):
        hull = _hull(ctx, f"obstacles[{i}]", o, d, f"obstacle{i}")
        if hull.name in names:
            raise ctx.err(f"obstacles[{i}].name", f"duplicate obstacle name {hull.name!r}")
        names.add(hull.name)
        obstacles.append(Obstacle(hull.name, hull))
    demo = _settings(ctx, "demonstrations", data.get("demonstrations", {}), DemonstrationSettings)
    evaluation = _settings(ctx, "evaluation", data.get("evaluation", {}), EvaluationSettings)
    seds = data.get("seds", {})
    if not isinstance(seds, dict):
        raise ctx.err("seds", "expected a table")
    _check_keys(ctx, seds, {"components"}, "seds.")
    k = seds.get("components")
    if k is not None and (not isinstance(k, int) or isinstance(k, bool) or k < 1):
        raise ctx.err("seds.components", f"expected a positive integer, got {k!r}")
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise ctx.err("description", "expected a string")
    scene = Scene(
        name=name,
        dimension=d,
        goal=goal,
        lower=lower,
        upper=upper,
        velocity_limit=vlim,
        safety_distance=dsafe,
        robot=robot,
        obstacles=tuple(obstacles),
        demonstrations=demo,
        evaluation=evaluation,
        seds_components=k,
        description=desc,
        source=text,
        path=where,
    )
    if not scene.within_limits(goal)[0]:
        raise ctx.err("goal", f"goal {goal.tolist()} is outside the limits [lower, upper]")
    if obstacles:
        gd = float(scene.min_distance(goal)[0])
        if gd < dsafe:
            raise ctx.err(
                "goal",
                f"the robot at the goal {goal.tolist()} is {gd:.4g} m from an obstacle, "
                f"closer than safety_distance = {dsafe}",
            )
    return scene


def load_scene(name_or_path: str | Path) -> Scene:
    """Load a built-in scene by name (``hallway``, ``cross``) or a scene TOML file by path."""
    s = str(name_or_path)
    if s in BUILTIN_SCENES and not Path(s).exists():
        text = (
            resources.files("lyapunov_policy.scene.builtin")
            .joinpath(f"{s}.toml")
            .read_text("utf-8")
        )
        return parse_scene(text, where=f"builtin:{s}")
    path = Path(s)
    if not path.is_file():
        raise SceneError(f"{s}: no such scene file (built-in scenes: {', '.join(BUILTIN_SCENES)})")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(f"{s}: cannot read the scene file: {exc}") from None
    return parse_scene(text, where=str(path))
