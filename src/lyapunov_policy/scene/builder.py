"""Scenes in code: a dict in the TOML layout, a fluent builder, and a 2D helper.

All three go through the TOML reader (:func:`~lyapunov_policy.scene.scene.parse_scene`): the
dict is written out as TOML text by :func:`scene_toml` and parsed, so a scene made in code is
validated exactly as a scene file is (the same :class:`~lyapunov_policy.errors.SceneError`
naming the key and the problem), and its ``source`` is TOML text that demonstrations, model
files and runtime bundles store and reload. The keys are those of ``docs/scenes.md``.

    scene = (
        SceneBuilder(dimension=2, name="room")
        .limits([0, 0], [1, 1]).goal([0.9, 0.5]).velocity_limit(0.5).safety_distance(0.02)
        .robot_box([0.06, 0.06])
        .box_obstacle("table", center=[0.5, 0.5], size=[0.2, 0.3], angle=0.3)
        .polygon_obstacle("wedge", [[0.2, 0.1], [0.4, 0.1], [0.3, 0.3]])
        .build()
    )
"""

from __future__ import annotations

import copy
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.files import write_text
from lyapunov_policy.scene.scene import Scene
from lyapunov_policy.scene.toml_writer import scene_toml


def scene_from_dict(data: Mapping[str, Any], where: str = "<dict>") -> Scene:
    """A validated :class:`Scene` from a dict in the scene-file layout (``docs/scenes.md``):
    top-level keys, ``robot`` and ``demonstrations``/``evaluation``/``seds`` as dicts,
    ``obstacles`` as a list of dicts; arrays may be NumPy. ``where`` names the source in
    errors. The scene's ``source`` is the equivalent TOML text (:func:`scene_toml`)."""
    return Scene.from_dict(data, where=where)


# -- the builder ------------------------------------------------------------------------------
def _box(center: ArrayLike | None, size: ArrayLike, angle: float | None, rpy: Any) -> dict:
    s = np.asarray(size, dtype=np.float64).ravel().tolist()
    box: dict[str, Any] = {
        "center": [0.0] * len(s) if center is None else np.asarray(center).ravel().tolist(),
        "size": s,
    }
    if angle is not None:
        box["angle"] = float(angle)
    if rpy is not None:
        box["rpy"] = np.asarray(rpy, dtype=np.float64).ravel().tolist()
    return box


class SceneBuilder:
    """Builds a scene step by step; each method returns the builder; :meth:`build` validates.

    Nothing is checked before :meth:`build` (which goes through the TOML reader, so the errors
    are those of a scene file, naming the key). Units: m, m/s, rad.
    """

    def __init__(self, dimension: int = 2, name: str = "scene", description: str = "") -> None:
        self._data: dict[str, Any] = {"name": name, "dimension": dimension}
        if description:
            self._data["description"] = description
        self._obstacles: list[dict[str, Any]] = []
        self._sections: dict[str, dict[str, Any]] = {}

    # workspace
    def limits(self, lower: ArrayLike, upper: ArrayLike) -> SceneBuilder:
        """Position limits of the robot's reference point (d,) each, m."""
        self._data["lower"] = np.asarray(lower, dtype=np.float64).ravel().tolist()
        self._data["upper"] = np.asarray(upper, dtype=np.float64).ravel().tolist()
        return self

    def goal(self, goal: ArrayLike) -> SceneBuilder:
        """The goal x_g (d,), m."""
        self._data["goal"] = np.asarray(goal, dtype=np.float64).ravel().tolist()
        return self

    def velocity_limit(self, limit: float | ArrayLike) -> SceneBuilder:
        """Per-axis velocity limit, m/s: one number for every axis or d numbers."""
        v = np.asarray(limit, dtype=np.float64)
        self._data["velocity_limit"] = float(v) if v.ndim == 0 else v.ravel().tolist()
        return self

    def safety_distance(self, distance: float) -> SceneBuilder:
        """d_safe, m: demonstrations keep at least this clearance."""
        self._data["safety_distance"] = float(distance)
        return self

    # robot
    def robot_box(
        self, size: ArrayLike, center: ArrayLike | None = None, angle: float | None = None,
        rpy: ArrayLike | None = None,
    ) -> SceneBuilder:  # fmt: skip
        """The robot as a box of ``size`` (d,) m around ``center`` (default the origin, its
        reference point); ``angle`` (2D, rad) or ``rpy`` (3D) rotate it."""
        self._data["robot"] = {"box": _box(center, size, angle, rpy)}
        return self

    def robot_vertices(self, vertices: ArrayLike) -> SceneBuilder:
        """The robot as the convex hull of ``vertices`` (n, d) in its own frame, m."""
        self._data["robot"] = {"vertices": np.asarray(vertices, dtype=np.float64).tolist()}
        return self

    def robot_cylinder(
        self, radius: float, height: float, center: ArrayLike = (0.0, 0.0, 0.0), sides: int = 32
    ) -> SceneBuilder:
        """3D: the robot as an upright cylinder (a ``sides``-gon prism containing it)."""
        self._data["robot"] = {"cylinder": _cylinder(center, radius, height, sides)}
        return self

    def robot_ball(self, radius: float, center: ArrayLike | None = None) -> SceneBuilder:
        """The robot as an exact disc (2D) / ball (3D) of ``radius`` m around ``center``
        (default: the origin, its reference point)."""
        key, ball = _ball(int(self._data["dimension"]), center, radius)
        self._data["robot"] = {key: ball}
        return self

    def robot_capsule(self, start: ArrayLike, end: ArrayLike, radius: float) -> SceneBuilder:
        """The robot as an exact capsule: the points within ``radius`` m of ``start``–``end``."""
        self._data["robot"] = {"capsule": _capsule(start, end, radius)}
        return self

    # obstacles
    def ball_obstacle(
        self, name: str, center: ArrayLike, radius: float, reference: ArrayLike | None = None
    ) -> SceneBuilder:
        """An exact disc (2D, ``circle``) / ball (3D, ``sphere``) obstacle, m."""
        key, ball = _ball(int(self._data["dimension"]), center, radius)
        return self._obstacle(name, {key: ball}, reference)

    def capsule_obstacle(
        self, name: str, start: ArrayLike, end: ArrayLike, radius: float,
        reference: ArrayLike | None = None,
    ) -> SceneBuilder:  # fmt: skip
        """An exact capsule obstacle: the points within ``radius`` m of ``start``–``end``."""
        return self._obstacle(name, {"capsule": _capsule(start, end, radius)}, reference)

    def ellipse_obstacle(
        self, name: str, center: ArrayLike, semi_axes: ArrayLike, angle: float = 0.0,
        reference: ArrayLike | None = None,
    ) -> SceneBuilder:  # fmt: skip
        """2D: an exact ellipse obstacle with ``semi_axes`` (a, b) m around ``center``, its
        a-axis turned ``angle`` rad from the x axis."""
        ell = {
            "center": np.asarray(center, dtype=np.float64).ravel().tolist(),
            "semi_axes": np.asarray(semi_axes, dtype=np.float64).ravel().tolist(),
            "angle": float(angle),
        }
        return self._obstacle(name, {"ellipse": ell}, reference)

    def ellipsoid_obstacle(
        self, name: str, center: ArrayLike, semi_axes: ArrayLike,
        rpy: ArrayLike = (0.0, 0.0, 0.0), reference: ArrayLike | None = None,
    ) -> SceneBuilder:  # fmt: skip
        """3D: an exact ellipsoid obstacle with ``semi_axes`` (a, b, c) m around ``center``,
        along the frame turned by ``rpy`` (rad)."""
        return self._obstacle(name, {"ellipsoid": _solid(center, semi_axes, rpy)}, reference)

    def exact_cylinder_obstacle(
        self, name: str, center: ArrayLike, radius: float, height: float,
        axis: ArrayLike = (0.0, 0.0, 1.0), reference: ArrayLike | None = None,
    ) -> SceneBuilder:  # fmt: skip
        """3D: an exact round cylinder obstacle (``cylinder_obstacle`` is the prism)."""
        cyl = {"center": np.asarray(center, dtype=np.float64).ravel().tolist(),
               "radius": float(radius), "height": float(height),
               "axis": np.asarray(axis, dtype=np.float64).ravel().tolist()}  # fmt: skip
        return self._obstacle(name, {"exact_cylinder": cyl}, reference)

    def robot_ellipse(
        self, semi_axes: ArrayLike, center: ArrayLike = (0.0, 0.0), angle: float = 0.0
    ) -> SceneBuilder:
        """2D: the robot as an exact ellipse (it must hold its reference point, the origin)."""
        self._data["robot"] = {"ellipse": {
            "center": np.asarray(center, dtype=np.float64).ravel().tolist(),
            "semi_axes": np.asarray(semi_axes, dtype=np.float64).ravel().tolist(),
            "angle": float(angle)}}  # fmt: skip
        return self

    def robot_ellipsoid(
        self, semi_axes: ArrayLike, center: ArrayLike = (0.0, 0.0, 0.0),
        rpy: ArrayLike = (0.0, 0.0, 0.0),
    ) -> SceneBuilder:  # fmt: skip
        """3D: the robot as an exact ellipsoid (no ellipsoid or exact-cylinder obstacles)."""
        self._data["robot"] = {"ellipsoid": _solid(center, semi_axes, rpy)}
        return self

    def box_obstacle(
        self, name: str, center: ArrayLike, size: ArrayLike, angle: float | None = None,
        rpy: ArrayLike | None = None, reference: ArrayLike | None = None,
    ) -> SceneBuilder:  # fmt: skip
        """A box obstacle of ``size`` (d,) m at ``center``; ``angle`` (2D) or ``rpy`` (3D)."""
        return self._obstacle(name, {"box": _box(center, size, angle, rpy)}, reference)

    def polygon_obstacle(
        self, name: str, vertices: ArrayLike, reference: ArrayLike | None = None
    ) -> SceneBuilder:
        """A convex obstacle, the hull of ``vertices`` (n, d), m (a polygon in 2D, a polytope
        in 3D)."""
        verts = np.asarray(vertices, dtype=np.float64).tolist()
        return self._obstacle(name, {"vertices": verts}, reference)

    def cylinder_obstacle(
        self, name: str, center: ArrayLike, radius: float, height: float, sides: int = 32
    ) -> SceneBuilder:
        """3D: an upright cylinder obstacle."""
        return self._obstacle(name, {"cylinder": _cylinder(center, radius, height, sides)}, None)

    def _obstacle(self, name: str, shape: dict[str, Any], ref: ArrayLike | None) -> SceneBuilder:
        entry = {"name": name, **shape}
        if ref is not None:
            entry["reference"] = np.asarray(ref, dtype=np.float64).ravel().tolist()
        self._obstacles.append(entry)
        return self

    # settings sections
    def demonstrations(self, **settings: Any) -> SceneBuilder:
        """``[demonstrations]``: grid_step, via_points, duration."""
        self._sections.setdefault("demonstrations", {}).update(settings)
        return self

    def evaluation(self, **settings: Any) -> SceneBuilder:
        """``[evaluation]``: dt, steps, tolerance, dense_grid_step."""
        self._sections.setdefault("evaluation", {}).update(settings)
        return self

    def seds(self, components: int) -> SceneBuilder:
        """``[seds] components``: K Gaussians of the SEDS baseline."""
        self._sections["seds"] = {"components": components}
        return self

    # results
    def to_dict(self) -> dict[str, Any]:
        """The scene as a dict in the scene-file layout (a copy)."""
        out = copy.deepcopy(self._data)
        if self._obstacles:
            out["obstacles"] = copy.deepcopy(self._obstacles)
        out.update(copy.deepcopy(self._sections))
        return out

    def to_toml(self) -> str:
        """The scene as TOML text (what :meth:`save` writes)."""
        return scene_toml(self.to_dict(), where=f"<builder {self._data['name']}>")

    def build(self, where: str | None = None) -> Scene:
        """The validated :class:`Scene` (:class:`SceneError` naming the key otherwise)."""
        return scene_from_dict(self.to_dict(), where=where or f"<builder {self._data['name']}>")

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Validate, then write the scene file (TOML) to ``path`` atomically."""
        self.build(where=str(path))
        return write_text(path, self.to_toml())


def _ball(d: int, center: ArrayLike | None, radius: float) -> tuple[str, dict[str, Any]]:
    """(``circle`` | ``sphere``, its table) for a ball around ``center`` (None: the origin) in
    a ``d``-dimensional scene (the parser checks the centre's size)."""
    c = np.zeros(d) if center is None else np.asarray(center, dtype=np.float64).ravel()
    return ("circle" if d == 2 else "sphere"), {"center": c.tolist(), "radius": float(radius)}


def _solid(center: ArrayLike, semi_axes: ArrayLike, rpy: ArrayLike) -> dict[str, Any]:
    """The ``ellipsoid`` table."""
    return {key: np.asarray(v, dtype=np.float64).ravel().tolist()
            for key, v in (("center", center), ("semi_axes", semi_axes), ("rpy", rpy))}  # fmt: skip


def _capsule(start: ArrayLike, end: ArrayLike, radius: float) -> dict[str, Any]:
    a = np.asarray(start, dtype=np.float64).ravel().tolist()
    b = np.asarray(end, dtype=np.float64).ravel().tolist()
    return {"start": a, "end": b, "radius": float(radius)}


def _cylinder(center: ArrayLike, radius: float, height: float, sides: int) -> dict[str, Any]:
    c = np.asarray(center, dtype=np.float64).ravel().tolist()
    return {"center": c, "radius": float(radius), "height": float(height), "sides": int(sides)}


# -- the 2D helper ----------------------------------------------------------------------------
def planar_scene(
    limits: tuple[ArrayLike, ArrayLike],
    goal: ArrayLike,
    robot_size: float | ArrayLike,
    obstacles: Sequence[Any] = (),
    velocity_limit: float | ArrayLike = 0.5,
    safety_distance: float = 0.02,
    name: str = "planar",
    demonstrations: Mapping[str, Any] | None = None,
    evaluation: Mapping[str, Any] | None = None,
) -> Scene:
    """A 2D workspace with convex obstacles, validated.

    ``limits``: (lower, upper) corners, m. ``robot_size``: the side of a square robot or its
    (width, height), m, centred on its reference point. ``obstacles``: each either a list of
    polygon vertices (n, 2) or a dict in the scene-file form (``{"box": {"center": [..],
    "size": [..], "angle": 0.3}}``, ``{"vertices": [...]}``, optional ``name``, ``reference``).
    ``demonstrations`` / ``evaluation``: those sections' settings (``grid_step``, ``dt``, ...).
    """
    size = np.broadcast_to(np.asarray(robot_size, dtype=np.float64), (2,))
    b = SceneBuilder(2, name).limits(*limits).goal(goal).velocity_limit(velocity_limit)
    b.safety_distance(safety_distance).robot_box(size)
    for i, o in enumerate(obstacles):
        if isinstance(o, Mapping):
            entry = dict(o)
            name_i = str(entry.pop("name", f"obstacle{i}"))
            reference = entry.pop("reference", None)
            b._obstacle(name_i, entry, reference)
        else:
            b.polygon_obstacle(f"obstacle{i}", o)
    if demonstrations:
        b.demonstrations(**demonstrations)
    if evaluation:
        b.evaluation(**evaluation)
    return b.build(where=f"<planar_scene {name}>")


__all__ = ["SceneBuilder", "planar_scene", "scene_from_dict", "scene_toml"]
