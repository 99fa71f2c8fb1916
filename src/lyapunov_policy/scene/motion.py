"""Moving obstacles: how an obstacle's pose changes in time, and the scene's state at a time.

An obstacle of a scene file may carry ``motion = {...}`` (``docs/scenes.md#moving-obstacles``):

* a constant twist, :class:`ConstantTwist` (``velocity`` m/s and ``angular_velocity`` rad/s,
  about the obstacle's pivot), or
* a piecewise-linear path of timed poses, :class:`PathMotion` (``path = [{time, offset,
  angle | rpy}, ...]``, ``after = "hold" | "reverse" | "loop"``).

Poses are rigid displacements of the obstacle *as written in the file* (its home pose): at
time t the obstacle is ``{R(t)(p − c) + c + offset(t) : p in the home geometry}``, with c the
pivot (the centroid of its home vertices). :class:`ObstacleStates` holds every obstacle's
displacement and velocity at one time, in the form the clearance kernels take
(``rotations (J, d, d)``, ``translations (J, d)``: geometry ``R_j p + t_j``), and gives the
velocity of the obstacle's material point at any world point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from lyapunov_policy.errors import SceneError
from lyapunov_policy.scene import parse
from lyapunov_policy.scene.hull import rotation_matrix

FloatArray = NDArray[np.float64]

#: Timed poses of one path (each a few dozen bytes; the interpolation is a binary search).
MAX_PATH_POSES = 10_000
#: The last pose of a looping path must equal its first to this tolerance (relative to the
#: scene scale for offsets, rad for angles), or the loop would make the obstacle jump.
LOOP_TOLERANCE = 1e-9
AFTER = ("hold", "reverse", "loop")
_MOTION_KEYS = {"velocity", "angular_velocity", "path", "after"}
_POSE_KEYS = {"time", "offset", "angle", "rpy"}


def _skew_apply(omega: FloatArray, r: FloatArray) -> FloatArray:
    """ω × r for angular velocities ω (..., 1) in 2D (a scalar) or (..., 3) in 3D and lever
    arms r (..., d), m/s."""
    if r.shape[-1] == 2:
        w = omega[..., 0]
        return np.stack([-w * r[..., 1], w * r[..., 0]], axis=-1)
    return np.cross(omega, r)


class Motion:
    """How one obstacle moves: its displacement from the home pose and its velocity at time t.

    ``displacement(t)`` -> (R (d, d), offset (d,)): rotation about the pivot and the pivot's
    offset (m); ``twist(t)`` -> (pivot velocity (d,) m/s, angular velocity: (1,) rad/s in
    2D, (3,) world frame in 3D); ``max_speed(radius)`` bounds the speed (m/s) of any material
    point within ``radius`` (m) of the pivot, over all time; ``span`` is the time after which
    nothing new happens (s; ``inf``: never).
    """

    dimension: int
    span: float

    def displacement(self, t: float) -> tuple[FloatArray, FloatArray]:
        raise NotImplementedError

    def twist(self, t: float) -> tuple[FloatArray, FloatArray]:
        raise NotImplementedError

    def max_speed(self, radius: float) -> float:
        raise NotImplementedError

    def describe(self) -> dict[str, Any]:
        """The motion as scene-file data (``motion = {...}``)."""
        raise NotImplementedError


@dataclass(frozen=True, eq=False)
class ConstantTwist(Motion):
    """The pivot moves at ``velocity`` (d,) m/s and the obstacle turns about it at
    ``angular_velocity`` ((1,) rad/s in 2D, (3,) rad/s world axes in 3D), forever."""

    velocity: FloatArray
    angular_velocity: FloatArray

    @property
    def dimension(self) -> int:  # type: ignore[override]
        return int(self.velocity.shape[0])

    @property
    def span(self) -> float:  # type: ignore[override]
        moving = np.any(self.velocity != 0.0) or np.any(self.angular_velocity != 0.0)
        return math.inf if moving else 0.0

    def displacement(self, t: float) -> tuple[FloatArray, FloatArray]:
        w = self.angular_velocity * t
        if self.dimension == 2:
            return rotation_matrix(w[0], 2), self.velocity * t
        return Rotation.from_rotvec(w).as_matrix(), self.velocity * t

    def twist(self, t: float) -> tuple[FloatArray, FloatArray]:
        return self.velocity.copy(), self.angular_velocity.copy()

    def max_speed(self, radius: float) -> float:
        return float(np.linalg.norm(self.velocity) + np.linalg.norm(self.angular_velocity) * radius)

    def describe(self) -> dict[str, Any]:
        w = self.angular_velocity
        return {
            "velocity": self.velocity.tolist(),
            "angular_velocity": float(w[0]) if self.dimension == 2 else w.tolist(),
        }


@dataclass(frozen=True, eq=False)
class PathMotion(Motion):
    """Timed poses, linear in between: ``times`` (K,) s strictly increasing, ``offsets`` (K, d)
    m, ``angles`` (K,) rad in 2D (interpolated linearly as given, so 0 → 2π is one full turn)
    or ``rpy`` (K, 3) rad in 3D (interpolated along the shortest rotation, slerp). Before the
    first time the obstacle holds the first pose; after the last, ``after``: ``"hold"`` the
    last pose, ``"reverse"`` runs the path backwards and forwards again, ``"loop"`` starts
    over (the last pose must equal the first)."""

    times: FloatArray
    offsets: FloatArray
    angles: FloatArray  # (K,) 2D; (K, 3) roll-pitch-yaw in 3D
    after: Literal["hold", "reverse", "loop"] = "hold"

    def __post_init__(self) -> None:
        if self.dimension == 3:
            rots = Rotation.from_euler("ZYX", self.angles[:, ::-1])  # R = Rz Ry Rx
            object.__setattr__(self, "_slerp", Slerp(self.times, rots))
            rel = (rots[:-1].inv() * rots[1:]).as_rotvec()  # (K−1, 3) body frame
            world = rots[:-1].apply(rel)  # the same rotation vectors in world axes
            object.__setattr__(self, "_omega", world / np.diff(self.times)[:, None])
        else:
            w = np.diff(self.angles) / np.diff(self.times)
            object.__setattr__(self, "_omega", w[:, None])
        object.__setattr__(
            self, "_vel", np.diff(self.offsets, axis=0) / np.diff(self.times)[:, None]
        )

    @property
    def dimension(self) -> int:  # type: ignore[override]
        return int(self.offsets.shape[1])

    @property
    def span(self) -> float:  # type: ignore[override]
        return float(self.times[-1]) if self.after == "hold" else math.inf

    def _local(self, t: float) -> tuple[float, float]:
        """(path time τ in [t_0, t_K], direction ±1 or 0 where the pose holds still)."""
        t0, t1 = float(self.times[0]), float(self.times[-1])
        if t <= t0:
            return t0, 0.0
        if self.after == "hold":
            return (t, 1.0) if t < t1 else (t1, 0.0)
        period = t1 - t0
        tau = (t - t0) % (2.0 * period if self.after == "reverse" else period)
        if tau <= period:
            return t0 + tau, 1.0
        return t1 - (tau - period), -1.0

    def _segment(self, tau: float, direction: float) -> int:
        """Index k of the segment [t_k, t_{k+1}] whose velocity holds at path time τ."""
        side: Literal["left", "right"] = "right" if direction >= 0 else "left"
        k = int(np.searchsorted(self.times, tau, side=side)) - 1
        return min(max(k, 0), len(self.times) - 2)

    def waypoint(self, k: int) -> tuple[FloatArray, FloatArray]:
        """(R (d, d), offset (d,)) of the k-th timed pose."""
        return rotation_matrix(self.angles[k], self.dimension), self.offsets[k].copy()

    def displacement(self, t: float) -> tuple[FloatArray, FloatArray]:
        tau, _ = self._local(t)
        offset = np.array([np.interp(tau, self.times, c) for c in self.offsets.T])
        if self.dimension == 2:
            return rotation_matrix(float(np.interp(tau, self.times, self.angles)), 2), offset
        return self._slerp([tau]).as_matrix()[0], offset  # type: ignore[attr-defined]

    def twist(self, t: float) -> tuple[FloatArray, FloatArray]:
        tau, direction = self._local(t)
        k = self._segment(tau, direction)
        vel: FloatArray = self._vel[k] * direction  # type: ignore[attr-defined]
        omega: FloatArray = self._omega[k] * direction  # type: ignore[attr-defined]
        return vel + 0.0, omega + 0.0  # + 0.0: no −0.0 where the pose holds

    def max_speed(self, radius: float) -> float:
        v = np.linalg.norm(self._vel, axis=1)  # type: ignore[attr-defined]
        w = np.linalg.norm(self._omega, axis=1)  # type: ignore[attr-defined]
        return float(np.max(v + w * radius))

    def describe(self) -> dict[str, Any]:
        key = "angle" if self.dimension == 2 else "rpy"
        path = [
            {"time": float(t), "offset": o.tolist(), key: a.tolist()}
            for t, o, a in zip(self.times, self.offsets, self.angles, strict=True)
        ]
        return {"path": path, "after": self.after}


# --------------------------------------------------------------------------------------------
# The state of every obstacle at one time
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ObstacleStates:
    """Every obstacle's displacement and velocity at ``time`` (s), J obstacles in d dimensions.

    ``rotations`` (J, d, d) and ``translations`` (J, d): obstacle j occupies
    ``{R_j p + t_j : p in its home geometry}`` (the clearance kernels' ``set_displacements``
    form); ``pivots`` (J, d) the pivots' current positions (m), ``linear`` (J, d) their
    velocities (m/s), ``angular`` (J, 1) rad/s in 2D or (J, 3) in 3D; ``moving`` (J,) which
    obstacles have a motion at all (the others never move).
    """

    time: float
    rotations: FloatArray
    translations: FloatArray
    pivots: FloatArray
    linear: FloatArray
    angular: FloatArray
    moving: NDArray[np.bool_]

    @property
    def still(self) -> bool:
        """No obstacle moves at this instant (every velocity is exactly 0)."""
        return not (np.any(self.linear) or np.any(self.angular))

    def point_velocity(self, points: FloatArray) -> FloatArray:
        """(B, J, d) velocity (m/s) of obstacle j's material point at world points (B, J, d):
        v_j + ω_j × (p − pivot_j)."""
        lever = points - self.pivots[None]  # (B, J, d)
        return self.linear[None] + _skew_apply(
            np.broadcast_to(self.angular, (*lever.shape[:2], self.angular.shape[1])), lever
        )


def home_states(pivots: FloatArray, moving: NDArray[np.bool_]) -> ObstacleStates:
    """Every obstacle at its home pose and at rest (time 0 of a scene without motion)."""
    j, d = pivots.shape
    return ObstacleStates(
        time=0.0,
        rotations=np.broadcast_to(np.eye(d), (j, d, d)).copy(),
        translations=np.zeros((j, d)),
        pivots=pivots.copy(),
        linear=np.zeros((j, d)),
        angular=np.zeros((j, 1 if d == 2 else 3)),
        moving=moving.copy(),
    )


def states_at(motions: tuple[Motion | None, ...], pivots: FloatArray, t: float) -> ObstacleStates:
    """The :class:`ObstacleStates` at time ``t`` (s) of obstacles with ``motions`` (None: never
    moves) and home pivots (J, d)."""
    moving = np.array([m is not None for m in motions], dtype=bool)
    out = home_states(pivots, moving)
    for j, m in enumerate(motions):
        if m is None:
            continue
        rot, offset = m.displacement(t)
        lin, ang = m.twist(t)
        c = pivots[j]
        out.rotations[j] = rot
        out.translations[j] = c + offset - rot @ c
        out.pivots[j] = c + offset
        out.linear[j] = lin
        out.angular[j] = ang
    object.__setattr__(out, "time", float(t))
    return out


# --------------------------------------------------------------------------------------------
# Reading ``motion = {...}`` of one obstacle
# --------------------------------------------------------------------------------------------


def read_motion(ctx: parse.Context, key: str, table: Any, d: int, name: str) -> Motion:
    """The ``motion`` table of obstacle ``name`` (``key`` names it in errors, e.g.
    ``obstacles[3].motion``): a twist (``velocity``, ``angular_velocity``) or a ``path`` of
    timed poses with ``after``; every problem a :class:`SceneError` naming the obstacle."""
    who = f"obstacle {name!r}"
    if not isinstance(table, dict):
        raise ctx.err(key, f"{who}: expected a table {{velocity, angular_velocity}} or {{path}}")
    try:
        parse.check_keys(ctx, table, _MOTION_KEYS, f"{key}.")
    except SceneError as exc:
        raise SceneError(f"{exc} ({who})") from None
    twist = "velocity" in table or "angular_velocity" in table
    if twist == ("path" in table):
        raise ctx.err(
            key,
            f"{who}: give either a twist (velocity, angular_velocity) or a path, not both"
            if twist
            else f"{who}: give a twist (velocity, angular_velocity) or a path",
        )
    if twist:
        if "after" in table:
            raise ctx.err(f"{key}.after", f"{who}: 'after' belongs to a path")
        return _read_twist(ctx, key, table, d, who)
    return _read_path(ctx, key, table, d, who)


def _named(ctx: parse.Context, who: str, fn: Any, *args: Any) -> Any:
    """``fn(ctx, *args)``, its SceneError extended by the obstacle's name."""
    try:
        return fn(ctx, *args)
    except SceneError as exc:
        raise SceneError(f"{exc} ({who})") from None


def _read_twist(ctx: parse.Context, key: str, table: dict[str, Any], d: int, who: str) -> Motion:
    v = table.get("velocity", [0.0] * d)
    vel = _named(ctx, who, parse.vector, f"{key}.velocity", v, d)
    w = table.get("angular_velocity", 0.0 if d == 2 else [0.0, 0.0, 0.0])
    if d == 2:
        omega = np.array([_named(ctx, who, parse.number, f"{key}.angular_velocity", w, False)])
    else:
        omega = _named(ctx, who, parse.vector, f"{key}.angular_velocity", w, 3)
    return ConstantTwist(vel, omega)


def _read_path(ctx: parse.Context, key: str, table: dict[str, Any], d: int, who: str) -> Motion:
    raw = table["path"]
    if not isinstance(raw, list) or not all(isinstance(p, dict) for p in raw):
        raise ctx.err(f"{key}.path", f"{who}: expected an array of poses {{time, offset, ...}}")
    if not 2 <= len(raw) <= MAX_PATH_POSES:
        raise ctx.err(
            f"{key}.path", f"{who}: a path needs 2 to {MAX_PATH_POSES} poses, got {len(raw)}"
        )
    after = table.get("after", "hold")
    if after not in AFTER:
        raise ctx.err(f"{key}.after", f"{who}: expected one of {', '.join(AFTER)}, got {after!r}")
    times: list[float] = []
    offsets: list[FloatArray] = []
    angles: list[Any] = []
    for k, pose in enumerate(raw):
        pk = f"{key}.path[{k}]"
        _named(ctx, who, parse.check_keys, pose, _POSE_KEYS, f"{pk}.")
        if "time" not in pose:
            raise ctx.err(f"{pk}.time", f"{who}: missing")
        t = _named(ctx, who, parse.number, f"{pk}.time", pose["time"], False)
        if t < 0:
            raise ctx.err(f"{pk}.time", f"{who}: times must be >= 0, got {t}")
        if times and t <= times[-1]:
            raise ctx.err(
                f"{pk}.time",
                f"{who}: the path's times must increase strictly, got {t} after {times[-1]}",
            )
        times.append(t)
        offsets.append(
            _named(ctx, who, parse.vector, f"{pk}.offset", pose.get("offset", [0.0] * d), d)
        )
        angles.append(_read_angle(ctx, pk, pose, d, who))
    motion = PathMotion(
        np.array(times),
        np.array(offsets),
        np.array(angles),
        after,
    )
    if after == "loop":
        _check_closed(ctx, key, motion, who)
    return motion


def _read_angle(ctx: parse.Context, pk: str, pose: dict[str, Any], d: int, who: str) -> Any:
    if d == 2:
        if "rpy" in pose:
            raise ctx.err(f"{pk}.rpy", f"{who}: 2D poses take 'angle' (rad)")
        return _named(ctx, who, parse.number, f"{pk}.angle", pose.get("angle", 0.0), False)
    if "angle" in pose:
        raise ctx.err(f"{pk}.angle", f"{who}: 3D poses take 'rpy' = [roll, pitch, yaw] (rad)")
    return _named(ctx, who, parse.vector, f"{pk}.rpy", pose.get("rpy", [0.0, 0.0, 0.0]), 3)


def _check_closed(ctx: parse.Context, key: str, motion: PathMotion, who: str) -> None:
    (r0, o0), (r1, o1) = motion.waypoint(0), motion.waypoint(-1)
    scale = max(1.0, float(np.max(np.abs(motion.offsets))))
    if np.max(np.abs(o1 - o0)) > LOOP_TOLERANCE * scale or np.max(np.abs(r1 - r0)) > 1e-9:
        raise ctx.err(
            f"{key}.after",
            f"{who}: a looping path must end at its first pose (offset and angle), or the "
            'obstacle would jump; use after = "reverse" or add the first pose at the end',
        )


__all__ = [
    "AFTER",
    "MAX_PATH_POSES",
    "ConstantTwist",
    "Motion",
    "ObstacleStates",
    "PathMotion",
    "home_states",
    "read_motion",
    "states_at",
]
