"""Scenes: the user's description of a task (workspace limits, goal, robot hull, obstacles).

A scene is a TOML file; every key is documented in ``docs/scenes.md``. :func:`load_scene`
takes a built-in name (``hallway``, ``cross``, ``shelf``) or a path, validates everything
(:mod:`lyapunov_policy.scene.parse` reads each table, sizes against ``docs/limits.md``) and
returns a frozen :class:`Scene`. Errors are :class:`~lyapunov_policy.errors.SceneError` naming
the file, the key and the problem; the queries (:meth:`Scene.distances`, ...) raise
:class:`~lyapunov_policy.errors.GeometryError` for NaN, infinite or complex positions.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy import limits
from lyapunov_policy.errors import GeometryError, SceneError
from lyapunov_policy.scene import parse
from lyapunov_policy.scene.clearance import Clearance, TranslationalClearance, clearance_for
from lyapunov_policy.scene.hull import ConvexHull, real_array
from lyapunov_policy.scene.motion import (
    Motion,
    ObstacleStates,
    PathMotion,
    read_motion,
    states_at,
)
from lyapunov_policy.scene.robot_spec import RobotSpec, read_robot_spec
from lyapunov_policy.scene.solids import is_solid
from lyapunov_policy.scene.toml_writer import scene_toml
from lyapunov_policy.settings import Settings

FloatArray = NDArray[np.float64]

BUILTIN_SCENES = (
    "hallway",
    "cross",
    "shelf",
    "panda-shelf",
    "hallway_moving",
    "shelf_moving",
)


@dataclass(frozen=True)
class DemonstrationSettings(Settings):
    """``[demonstrations]``: how the start grid and each trajectory optimization are set up."""

    grid_step: float = 0.1  # spacing of the grid of start positions, m
    via_points: int = 50  # N: the trajectory has N+1 positions and N segments
    duration: float | None = None  # T = N·dt in s; None: chosen from the path length and v_max

    def validate(self) -> None:
        self.positive("grid_step")
        n_max = limits.MAX_VIA_POINTS
        self.require(
            1 <= self.via_points <= n_max,
            f"via_points must be in [1, {n_max}] (the limit), got {self.via_points}",
        )
        self.positive("duration", allow_none=True)
        t_max = limits.MAX_DURATION
        self.require(
            self.duration is None or self.duration <= t_max,
            f"duration must be <= {t_max:g} s (the limit), got {self.duration}",
        )


@dataclass(frozen=True)
class EvaluationSettings(Settings):
    """``[evaluation]``: rollouts used by evaluation, plots and the CLI."""

    dt: float = 0.01  # Euler step, s
    steps: int = 1000  # maximum number of steps per rollout
    tolerance: float = 0.01  # a rollout has reached the goal within this distance, m
    dense_grid_step: float | None = None  # dense start grid; None: grid_step / 3

    def validate(self) -> None:
        self.positive("dt", "tolerance")
        n_max = limits.MAX_STEPS
        self.require(
            1 <= self.steps <= n_max, f"steps must be in [1, {n_max}] (the limit), got {self.steps}"
        )
        t_max = limits.MAX_DURATION
        self.require(
            self.dt * self.steps <= t_max,
            f"dt·steps = {self.dt * self.steps:g} s must be <= {t_max:g} s (the limit)",
        )
        self.positive("dense_grid_step", allow_none=True)


@dataclass(frozen=True)
class Obstacle:
    """One convex obstacle (non-convex obstacles are several of these)."""

    name: str
    hull: ConvexHull  # world-frame vertices (the home pose of a moving obstacle)
    motion: Motion | None = None  # how it moves (docs/scenes.md#moving-obstacles); None: static

    @property
    def pivot(self) -> FloatArray:
        """(d,) the point a moving obstacle turns about: the centroid of its home vertices, m."""
        return np.asarray(self.hull.world_vertices.mean(axis=0), dtype=np.float64)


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
    arm: RobotSpec | None = None  # the arm carrying the robot hull ([robot] urdf = ...)

    @property
    def scale(self) -> float:
        """Largest side of the workspace box, m."""
        return float(np.max(self.upper - self.lower))

    @property
    def obstacle_hulls(self) -> tuple[ConvexHull, ...]:
        return tuple(o.hull for o in self.obstacles)

    # -- moving obstacles (docs/scenes.md#moving-obstacles) -----------------------------------
    @property
    def moving(self) -> bool:
        """Some obstacle has a motion. The scene-level queries (:meth:`distances`,
        :meth:`is_free`, the start grids) see every obstacle at its home pose (as written);
        :meth:`at` gives the scene at a time, :meth:`obstacle_states` the poses and velocities."""
        return any(o.motion is not None for o in self.obstacles)

    @property
    def motions(self) -> tuple[Motion | None, ...]:
        return tuple(o.motion for o in self.obstacles)

    @cached_property
    def pivots(self) -> FloatArray:
        """(J, d) each obstacle's pivot at its home pose, m."""
        return np.array([o.pivot for o in self.obstacles]).reshape(-1, self.dimension)

    def obstacle_states(self, t: float) -> ObstacleStates:
        """Every obstacle's displacement and velocity at time ``t`` (s)
        (:class:`~lyapunov_policy.scene.motion.ObstacleStates`; static ones at home, at rest)."""
        if not (isinstance(t, int | float | np.floating | np.integer) and math.isfinite(t)):
            raise SceneError(f"scene {self.name!r}: time must be a finite number, got {t!r}")
        return states_at(self.motions, self.pivots, float(t))

    def at(self, t: float) -> Scene:
        """The scene frozen at time ``t`` (s): every obstacle at its pose then, none moving
        (for plots, start grids and static queries at that time). It has no TOML source, so
        a policy modulated around it cannot be saved; use the moving scene for that."""
        if not self.moving:
            return self
        st = self.obstacle_states(t)
        moved = tuple(
            Obstacle(o.name, o.hull.at(st.translations[j], st.rotations[j]))
            if o.motion is not None
            else Obstacle(o.name, o.hull)
            for j, o in enumerate(self.obstacles)
        )
        return replace(self, obstacles=moved, source="", path=f"{self.path}@t={float(t):g}")

    @cached_property
    def clearance(self) -> TranslationalClearance | None:
        """The scene's general exact clearance kernel, built once (None: no obstacles).

        ``clearance(x (B, d)) -> (sd (B, n_obs) m, normals (B, n_obs, d))``, normals from the
        obstacle to the robot; every scene-level query (:meth:`distances`, :meth:`is_free`, the
        start grids) and the trajectory optimiser use it. Its ``minkowski`` list holds the
        C-space obstacles O_j ⊕ (−R).
        """
        if not self.obstacles:
            return None
        return TranslationalClearance(self.robot, self.obstacle_hulls)

    @cached_property
    def fast_clearance(self) -> Clearance | None:
        """The fastest exact kernel of the same contract, built once (None: no obstacles):
        :class:`~lyapunov_policy.scene.clearance.PlanarClearance` in 2D, :attr:`clearance`
        itself in 3D (:func:`~lyapunov_policy.scene.clearance.clearance_for`). The control
        loop, the modulation and rollouts use it.

        It agrees with :attr:`clearance` to rounding (~1e-16 m) but not bit for bit, and the
        trajectory optimiser turns such differences into 1e-6 m changes of the demonstrations
        (IPOPT's tolerance), so the scene-level queries keep the general kernel: the same
        scene gives the same demonstrations, models and numbers as before.
        """
        if not self.obstacles:
            return None
        if self.dimension == 3:
            return self.clearance
        return clearance_for(self.robot, self.obstacle_hulls)

    def check_positions(self, positions: ArrayLike) -> FloatArray:
        """(B, d) float64 positions from (B, d) or (d,); GeometryError for another shape or
        complex, NaN or infinite values."""
        x = np.atleast_2d(real_array(positions, f"scene {self.name!r}: positions"))
        if x.ndim != 2 or x.shape[1] != self.dimension:
            raise GeometryError(
                f"scene {self.name!r}: positions must have shape (B, {self.dimension}), "
                f"got {np.shape(positions)}"
            )
        bad = ~np.isfinite(x)
        if bad.any():
            row = int(np.argwhere(bad)[0][0])
            raise GeometryError(
                f"scene {self.name!r}: positions contain NaN or infinite values (first at row "
                f"{row}: {x[row].tolist()})"
            )
        return x

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "<dict>") -> Scene:
        """A validated scene from a dict in the scene-file layout (``docs/scenes.md``):
        top-level keys, ``robot`` and ``demonstrations``/``evaluation``/``seds`` as dicts,
        ``obstacles`` as a list of dicts; arrays may be NumPy. It is written out as TOML text
        and read by :func:`parse_scene`, so it is checked exactly as a file is (``where`` names
        the source in errors); ``source`` holds that text. See also
        :class:`~lyapunov_policy.scene.builder.SceneBuilder`."""
        return parse_scene(scene_toml(data, where), where=where)

    def distances(self, positions: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Signed distances (B, n_obs) and normals (B, n_obs, d), obstacle to robot.

        GeometryError for positions of the wrong shape or with complex, NaN or infinite values.
        """
        x = self.check_positions(positions)
        if self.clearance is None:
            return np.full((len(x), 0), np.inf), np.zeros((len(x), 0, self.dimension))
        return self.clearance(x)

    def min_distance(self, positions: ArrayLike) -> FloatArray:
        """(B,) signed distance from the robot at each position to the nearest obstacle, m."""
        d, _ = self.distances(positions)
        return d.min(axis=1) if d.shape[1] else np.full(len(d), np.inf)

    def within_limits(self, positions: ArrayLike, tol: float = 1e-9) -> NDArray[np.bool_]:
        x = self.check_positions(positions)
        return np.all((x >= self.lower - tol) & (x <= self.upper + tol), axis=1)

    def is_free(self, positions: ArrayLike, margin: float | None = None) -> NDArray[np.bool_]:
        """(B,) inside the limits and at least ``margin`` (default d_safe) from every obstacle."""
        m = self.safety_distance if margin is None else margin
        x = self.check_positions(positions)
        return self.within_limits(x) & (self.min_distance(x) >= m)

    def grid(self, step: float | None = None) -> FloatArray:
        """(K, d) grid points lower + k·step inside the limits (K grows as (extent/step)^d)."""
        h = self.demonstrations.grid_step if step is None else step
        if isinstance(h, bool) or not isinstance(h, int | float | np.floating | np.integer):
            raise SceneError(f"scene {self.name!r}: grid step must be a number, got {h!r}")
        if not (h > 0 and math.isfinite(h)):
            raise SceneError(f"scene {self.name!r}: grid step must be > 0, got {h}")
        count = grid_points(self.lower, self.upper, float(h))
        if count > limits.MAX_GRID_POINTS:
            raise SceneError(
                f"scene {self.name!r}: grid step {h} gives {count:.3g} grid points, more than "
                f"the limit of {limits.MAX_GRID_POINTS}"
            )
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


def grid_points(lower: FloatArray, upper: FloatArray, step: float) -> float:
    """How many points :meth:`Scene.grid` makes for ``step`` (a float: it may be astronomic)."""
    count = 1.0
    for lo, hi in zip(lower, upper, strict=True):
        n = float(hi - lo) / step
        count *= math.floor(n + 1e-9) + 1.0 if n < 1e300 else math.inf
    return count


# --------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------


def parse_scene(text: str, where: str = "<string>") -> Scene:
    """Parse and validate scene TOML ``text``; ``where`` names the source in error messages.

    Raises :class:`~lyapunov_policy.errors.SceneError` naming ``where``, the key and the problem.
    """
    ctx, data = parse.read_toml(text, where)
    d = parse.read_dimension(ctx, data)
    name = parse.read_string(ctx, data, "name", Path(where).stem, empty=False)
    goal, lower, upper, vlim, dsafe = parse.read_workspace(ctx, data, d)
    robot = parse.read_robot(ctx, data, d)
    arm = read_robot_spec(ctx, data, where)
    obstacles = _obstacles(ctx, data, d)
    demo = parse.read_settings(ctx, data, "demonstrations", DemonstrationSettings)
    evaluation = parse.read_settings(ctx, data, "evaluation", EvaluationSettings)
    seds_components = parse.read_seds(ctx, data)
    desc = parse.read_string(ctx, data, "description", "", empty=True)
    parse.check_sizes(ctx, lower, upper, (robot, *(o.hull for o in obstacles)))
    _check_grids(ctx, data, lower, upper, demo, evaluation)
    scene = Scene(
        name=name,
        dimension=d,
        goal=goal,
        lower=lower,
        upper=upper,
        velocity_limit=vlim,
        safety_distance=dsafe,
        robot=robot,
        obstacles=obstacles,
        demonstrations=demo,
        evaluation=evaluation,
        seds_components=seds_components,
        description=desc,
        source=text,
        path=where,
        arm=arm,
    )
    _check_solid_pairs(ctx, scene)
    _check_goal(ctx, scene)
    return scene


def _check_solid_pairs(ctx: parse.Context, scene: Scene) -> None:
    """SceneError naming the obstacle where a solid robot (ellipsoid, exact cylinder) meets a
    solid obstacle: their sum has no exact kernel (scene.solid_terms)."""
    if not is_solid(scene.robot):
        return
    for j, o in enumerate(scene.obstacles):
        if is_solid(o.hull):
            raise ctx.err(
                f"obstacles[{j}]",
                f"obstacle {o.name!r}: an ellipsoid or exact-cylinder robot against an "
                "ellipsoid or exact-cylinder obstacle has no exact kernel; describe one of "
                "them by a sphere, a capsule, a box or vertices",
            )


def _obstacles(ctx: parse.Context, data: dict[str, Any], d: int) -> tuple[Obstacle, ...]:
    """The obstacles in file order, each with its ``motion`` (None: static)."""
    hulls = parse.read_obstacles(ctx, data, d)
    out = []
    for i, (h, raw) in enumerate(zip(hulls, data.get("obstacles", []), strict=True)):
        motion = None
        if "motion" in raw:
            motion = read_motion(ctx, f"obstacles[{i}].motion", raw["motion"], d, h.name)
        out.append(Obstacle(h.name, h, motion))
    return tuple(out)


def _check_grids(
    ctx: parse.Context,
    data: dict[str, Any],
    lower: FloatArray,
    upper: FloatArray,
    demo: DemonstrationSettings,
    evaluation: EvaluationSettings,
) -> None:
    """The grids a file asks for stay within MAX_GRID_POINTS: the start grid and the dense
    grid when the file sets ``grid_step`` (the dense one is a third of it unless
    ``dense_grid_step`` is set too), and an explicit ``dense_grid_step``. A scene that keeps the
    default step is refused only when a grid is built (:meth:`Scene.grid`): a large workspace
    with no demonstrations to plan (LASA, a wide test scene) stays usable."""
    dense = evaluation.dense_grid_step
    steps = []
    if "grid_step" in (data.get("demonstrations") or {}):
        steps.append(("demonstrations.grid_step", demo.grid_step))
        if dense is None:
            steps.append(("demonstrations.grid_step", demo.grid_step / 3.0))
    if dense is not None:
        steps.append(("evaluation.dense_grid_step", dense))
    for key, step in steps:
        count = grid_points(lower, upper, step)
        if count > limits.MAX_GRID_POINTS:
            what = "" if dense is not None or key.startswith("evaluation") else " (dense grid: /3)"
            raise ctx.err(
                key,
                f"a step of {step:g} m gives {count:.3g} grid points{what}, more than the limit "
                f"of {limits.MAX_GRID_POINTS}; use a larger step",
            )


def _check_goal(ctx: parse.Context, scene: Scene) -> None:
    """The goal lies inside the limits and at least d_safe from every obstacle."""
    goal, dsafe = scene.goal, scene.safety_distance
    if not scene.within_limits(goal)[0]:
        raise ctx.err("goal", f"goal {goal.tolist()} is outside the limits [lower, upper]")
    if scene.obstacles:
        gd = float(scene.min_distance(goal)[0])
        if gd < dsafe:
            raise ctx.err(
                "goal",
                f"the robot at the goal {goal.tolist()} is {gd:.4g} m from an obstacle, "
                f"closer than safety_distance = {dsafe}",
            )
    if scene.moving:
        _check_goal_in_time(ctx, scene)


#: The goal check of a moving obstacle samples its motion so finely that no material point
#: moves more than this share of the scene scale between samples, with at most
#: :data:`GOAL_CHECK_SAMPLES` samples (then coarser).
GOAL_CHECK_RESOLUTION = 0.005
GOAL_CHECK_SAMPLES = 2000


def _check_goal_in_time(ctx: parse.Context, scene: Scene) -> None:
    """No moving obstacle comes closer than d_safe to the robot at the goal over the
    evaluation horizon (dt·steps) or its path (whichever is longer; a looping or reversing
    path: one cycle), sampled in time (:data:`GOAL_CHECK_RESOLUTION`)."""
    ev = scene.evaluation
    for j, o in enumerate(scene.obstacles):
        m = o.motion
        if m is None:
            continue
        radius = float(np.max(np.linalg.norm(o.hull.world_vertices - o.pivot, axis=1)))
        speed = m.max_speed(radius)
        if speed == 0.0:
            continue
        horizon = ev.dt * ev.steps  # a twist: the rollouts' horizon
        if isinstance(m, PathMotion):  # everything happens within one cycle
            first, last = float(m.times[0]), float(m.times[-1])
            horizon = 2.0 * last - first if m.after == "reverse" else last
        step = GOAL_CHECK_RESOLUTION * scene.scale / speed
        n = int(min(GOAL_CHECK_SAMPLES, math.ceil(horizon / step))) + 1
        times = np.linspace(0.0, horizon, n)
        sd = _goal_distances(scene, o, m, times)  # (n,) m
        k = int(np.argmin(sd))
        if sd[k] < scene.safety_distance:
            raise ctx.err(
                f"obstacles[{j}].motion",
                f"obstacle {o.name!r} moves over the goal: at t = {times[k]:.4g} s the robot at "
                f"the goal {scene.goal.tolist()} is {sd[k]:.4g} m from it, closer than "
                f"safety_distance = {scene.safety_distance}",
            )


def _goal_distances(scene: Scene, o: Obstacle, m: Motion, times: FloatArray) -> FloatArray:
    """(n,) signed distance of the robot at the goal to obstacle ``o`` moved by ``m`` at each
    time (s): one kernel moved by its ``set_displacements``, or one hull per time without it."""
    c, goal = o.pivot, scene.goal[None]
    poses = [m.displacement(float(t)) for t in times]
    kernel = clearance_for(scene.robot, [o.hull])
    move = getattr(kernel, "set_displacements", None)
    if move is None:
        hulls = [o.hull.at(c + off - rot @ c, rot) for rot, off in poses]
        return clearance_for(scene.robot, hulls)(goal)[0][0]
    out = np.empty(len(times))
    for i, (rot, off) in enumerate(poses):
        move(rot[None], (c + off - rot @ c)[None])
        out[i] = kernel(goal)[0][0, 0]
    return out


def load_scene(name_or_path: str | Path) -> Scene:
    """Load a built-in scene by name (``hallway``, ``cross``, ``shelf``) or a scene TOML file.

    A built-in name always means the built-in scene (a file or folder of that name in the
    working directory does not shadow it); to load a file of that name, pass a path with a
    separator (``./shelf``). A directory is never taken as a scene file.
    """
    if not isinstance(name_or_path, str | Path):
        raise SceneError(f"load_scene: expected a scene name or path, got {name_or_path!r}")
    s = str(name_or_path)
    if s in BUILTIN_SCENES:
        text = (
            resources.files("lyapunov_policy.scene.builtin")
            .joinpath(f"{s}.toml")
            .read_text("utf-8")
        )
        return parse_scene(text, where=f"builtin:{s}")
    path = Path(s)
    if path.is_dir():
        raise SceneError(f"{s}: is a directory, not a scene file")
    if not path.is_file():
        raise SceneError(f"{s}: no such scene file (built-in scenes: {', '.join(BUILTIN_SCENES)})")
    try:
        size = path.stat().st_size
        if size > limits.MAX_SCENE_FILE_BYTES:
            raise SceneError(
                f"{s}: the scene file has {size} bytes, more than the limit of "
                f"{limits.MAX_SCENE_FILE_BYTES}"
            )
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(f"{s}: cannot read the scene file: {exc}") from None
    return parse_scene(text, where=str(path))
