"""Moving obstacles in the modulation: the displaced geometry and the obstacles' velocities.

:class:`MovingObstacles` is what a :class:`~lyapunov_policy.avoidance.modulation.
ModulatedPolicy` keeps once its obstacles move (a scene with ``motion`` entries, or
:meth:`~lyapunov_policy.avoidance.modulation.ModulatedPolicy.update` from a perception loop):
its own clearance kernel at the current poses (the scene's cached kernel is never changed),
the reference points carried along, and the velocity of each obstacle's material point
nearest to the robot, which the modulation subtracts before and adds back after each factor
(``docs/modulation.md#moving-obstacles``).

Poses and velocities of :meth:`MovingObstacles.parse_update` are those of each obstacle's pivot
(the centroid of its home vertices): 2D ``[x, y, θ]`` and ``[v_x, v_y, ω]``, 3D
``[x, y, z, roll, pitch, yaw]`` (R = Rz Ry Rx) and ``[v_x, v_y, v_z, ω_x, ω_y, ω_z]`` (world
axes); the home pose is ``[pivot, 0]``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from lyapunov_policy.avoidance.single import ObstacleMotion
from lyapunov_policy.errors import GeometryError
from lyapunov_policy.scene.clearance import clearance_for
from lyapunov_policy.scene.displace import planar_displacements, transform_points
from lyapunov_policy.scene.motion import ObstacleStates
from lyapunov_policy.scene.scene import Scene

FloatArray = NDArray[np.float64]

#: Robot vertices whose support value is within this share of the robot's size of the best
#: one count as tied (a face of the robot parallel to the obstacle): their mean is the contact.
SUPPORT_TIE = 1e-9


class MovingObstacles:
    """The obstacles of ``scene`` at their current poses and velocities.

    ``kernel`` the clearance at the current poses (``kernel(x (B, d)) -> (sd, normals)``),
    ``references`` (J, d) the current reference points (``home_references`` (J, d) moved
    rigidly), ``states`` the current :class:`~lyapunov_policy.scene.motion.ObstacleStates`,
    ``path`` which way the kernel follows the poses (``"set_displacements"``: the kernel's own
    update; ``"rebuild"``: a new kernel from the moved hulls).
    """

    def __init__(self, scene: Scene, home_references: FloatArray) -> None:
        if not scene.obstacles:
            raise GeometryError(f"scene {scene.name!r} has no obstacles to move")
        self.scene = scene
        self.names = tuple(o.name for o in scene.obstacles)
        self._names = list(self.names)
        self._index = {n: j for j, n in enumerate(self.names)}
        self._all = np.arange(len(self.names))
        self.home_references = np.asarray(home_references, dtype=np.float64)
        self.dimension = scene.dimension
        home = scene.fast_clearance
        assert home is not None
        copy = getattr(home, "copy", None)
        self.path = "set_displacements" if hasattr(home, "set_displacements") else "rebuild"
        self.kernel: Any = (
            copy() if copy is not None else clearance_for(scene.robot, scene.obstacle_hulls)
        )
        robot = scene.robot
        self._robot_points = robot.vertices @ robot.rotation.T  # (n_r, d) world axes
        self._tie = SUPPORT_TIE * max(robot.diameter, 1e-12)
        verts = [h.world_vertices for h in scene.obstacle_hulls]
        v_max = max(len(v) for v in verts)
        self._home_points = np.stack(  # (J, V, d), padded by repeating the first vertex
            [np.concatenate([v, np.repeat(v[:1], v_max - len(v), axis=0)]) for v in verts]
        )
        self.counts = [len(v) for v in verts]
        self._padding = np.arange(v_max)[None, :] >= np.array(self.counts)[:, None]  # (J, V)
        self._obs_tie = SUPPORT_TIE * scene.scale
        self._home_pivots = scene.pivots
        self.states = scene.obstacle_states(0.0)
        self._shown: tuple[FloatArray, FloatArray] | None = None
        self._moved_points: FloatArray | None = None
        self.apply(self.states)

    # -- the state -------------------------------------------------------------------------
    def apply(self, states: ObstacleStates) -> None:
        """Put every obstacle at ``states`` (poses and velocities), exactly."""
        rot, trans = states.rotations, states.translations
        shown = self._shown
        same = shown is not None and (
            (rot is shown[0] and trans is shown[1])  # an update of the velocities only
            or (  # the same poses again: worth checking where moving them means a rebuild
                self.path == "rebuild"
                and np.array_equal(rot, shown[0])
                and np.array_equal(trans, shown[1])
            )
        )
        if not same:
            if self.path == "set_displacements":
                # parse_update and Scene.obstacle_states build exact rotations of checked poses
                self.kernel.set_displacements(rot, trans, trusted=True)
            else:
                hulls = [h.at(trans[j], rot[j]) for j, h in enumerate(self.scene.obstacle_hulls)]
                self.kernel = clearance_for(self.scene.robot, hulls)
            self._shown = (rot, trans)  # states never change their arrays
            self.references = transform_points(rot, trans, self.home_references)
            self._moved_points = None
        self.states = states

    @property
    def _points(self) -> FloatArray:
        """(J, V, d) the obstacles' vertices at their current poses (computed when needed)."""
        if self._moved_points is None:
            st = self.states
            self._moved_points = (
                np.einsum("jde,jve->jvd", st.rotations, self._home_points)
                + st.translations[:, None, :]
            )
        return self._moved_points

    def twin(self) -> ObstacleMotion:
        """The current state in plain floats, for the B = 1 twin (2D)."""
        st = self.states
        return ObstacleMotion(
            self._points,
            self.counts,
            st.pivots,
            st.linear,
            st.angular,
            self._robot_points,
            (self._obs_tie, self._tie),
        )

    @property
    def still(self) -> bool:
        """No obstacle moves right now (the modulation is then the static one)."""
        return self.states.still

    def velocities(self, x: FloatArray, sd: FloatArray, normals: FloatArray) -> FloatArray:
        """(B, J, d) velocity (m/s) of each obstacle's material point nearest to the robot at x
        (B, d) (:meth:`contacts`), with the distances sd (B, J) and normals (B, J, d) of the
        current kernel."""
        return self.states.point_velocity(self.contacts(x, sd, normals))

    def contacts(self, x: FloatArray, sd: FloatArray, normals: FloatArray) -> FloatArray:
        """(B, J, d) each obstacle's point nearest to the robot at x (B, d), m.

        It is the obstacle's support point in direction n (its vertices, tied ones averaged).
        Where that is a whole face, it is found from the robot's side: in C-space the nearest
        point of C_j = O_j ⊕ (−R) is c = x − sd·n = o − r with r the robot's support point in
        direction −n, so o = x − sd·n + s_R(−n); where both are faces (parallel faces: a
        segment of nearest pairs) the two estimates are averaged (both lie on the obstacle's
        supporting plane)."""
        o_obs, unique_obs = _support(normals, self._points, self._obs_tie, self._padding)
        rp = np.broadcast_to(self._robot_points, (sd.shape[1], *self._robot_points.shape))
        s_rob, unique_rob = _support(-normals, rp, self._tie, None)  # (B, J, d)
        o_rob = x[:, None, :] - sd[..., None] * normals + s_rob
        return np.where(
            unique_obs[..., None],
            o_obs,
            np.where(unique_rob[..., None], o_rob, 0.5 * (o_obs + o_rob)),
        )

    # -- updates from a perception loop ---------------------------------------------------------
    def parse_update(
        self,
        poses: Mapping[str, ArrayLike] | ArrayLike | None,
        velocities: Mapping[str, ArrayLike] | ArrayLike | None,
        time: float | None,
    ) -> ObstacleStates:
        """The states after an update (validated; nothing changes here): ``poses`` and
        ``velocities`` by obstacle name (a dict) or for every obstacle in scene order (an
        array (J, 3) in 2D, (J, 6) in 3D); an obstacle not named keeps its pose, and its
        velocity unless ``velocities`` names it. GeometryError naming the obstacle and the
        problem for an unknown name, a wrong shape, NaN or infinite values."""
        st = self.states
        d = self.dimension
        width = 3 if d == 2 else 6
        rot, trans, pivots = st.rotations, st.translations, st.pivots
        lin, ang = st.linear, st.angular
        if poses is not None:
            idx, vals = self._rows(poses, width, "pose")
            if idx.size:
                r, t_new = self._displacements(vals, self._home_pivots[idx])
                if idx is self._all:  # every obstacle: fresh arrays, nothing to copy
                    rot, trans, pivots = r, t_new, vals[:, :d].copy()
                else:
                    rot, trans, pivots = rot.copy(), trans.copy(), pivots.copy()
                    rot[idx], trans[idx], pivots[idx] = r, t_new, vals[:, :d]
        if velocities is not None:
            idx, vals = self._rows(velocities, width, "velocity")
            if idx is self._all:
                lin, ang = vals[:, :d].copy(), vals[:, d:].copy()
            else:
                lin, ang = lin.copy(), ang.copy()
                lin[idx] = vals[:, :d]
                ang[idx] = vals[:, d:]
        t = st.time
        if time is not None:
            t = float(time)
            if not np.isfinite(t):
                raise GeometryError(f"update: time must be finite, got {time!r}")
        return ObstacleStates(t, rot, trans, pivots, lin, ang, st.moving)

    def _bad_entry(
        self, given: Mapping[str, ArrayLike], names: list[str], width: int, what: str
    ) -> None:
        """GeometryError naming the first entry of ``given`` that is not ``width`` numbers."""
        for n in names:
            try:
                shape = np.asarray(given[n], dtype=np.float64).shape
            except (TypeError, ValueError):
                raise GeometryError(
                    f"update: obstacle {n!r}: the {what} must be {width} numbers, got {given[n]!r}"
                ) from None
            if shape != (width,):
                raise GeometryError(
                    f"update: obstacle {n!r}: a {what} has {width} numbers in "
                    f"{self.dimension}D, got shape {shape}"
                )

    def _displacements(self, vals: FloatArray, home: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Rotations (K, d, d) and translations (K, d) that put pivots at home (K, d) at the
        poses ``vals`` (K, 3 | 6): R p + t with t = pose − R·home."""
        if home.shape[1] == 2:
            return planar_displacements(vals, home)
        rot = Rotation.from_euler("ZYX", vals[:, 5:2:-1]).as_matrix()
        return rot, vals[:, :3] - np.einsum("jde,je->jd", rot, home)

    def _rows(
        self, given: Mapping[str, ArrayLike] | ArrayLike, width: int, what: str
    ) -> tuple[NDArray[np.intp], FloatArray]:
        """(indices (K,), values (K, width)) of a by-name dict or a full (J, width) array."""
        if isinstance(given, Mapping):
            names = list(given)
            in_order = names == self._names  # every obstacle in scene order: nothing to sort
            if not in_order:
                for n in names:
                    if n not in self._index:
                        raise GeometryError(
                            f"update: unknown obstacle {n!r} in the {what}s (obstacles: "
                            f"{', '.join(self.names)})"
                        )
            try:  # one array for all (fast); a ragged or bad entry is found one by one below
                vals = np.array([given[n] for n in names], dtype=np.float64)
            except (TypeError, ValueError):
                vals = np.zeros((0, 0))
            if vals.shape != (len(names), width):
                self._bad_entry(given, names, width, what)
                vals = vals.reshape(len(names), width)  # no names: an empty update
            if in_order:
                idx = self._all
            elif len(names) == len(self.names):  # every obstacle (names are unique): sort
                order = np.argsort([self._index[n] for n in names])
                names, vals, idx = [names[k] for k in order], vals[order], self._all
            else:
                idx = np.array([self._index[n] for n in names], dtype=np.intp)
        else:
            try:
                vals = np.asarray(given, dtype=np.float64)
            except (TypeError, ValueError):
                raise GeometryError(
                    f"update: {what}s for every obstacle must be an array of shape "
                    f"({len(self.names)}, {width}) or a dict by obstacle name"
                ) from None
            if vals.shape != (len(self.names), width):
                raise GeometryError(
                    f"update: {what}s for every obstacle must have shape "
                    f"({len(self.names)}, {width}), got {vals.shape}"
                )
            idx = self._all
            names = list(self.names)
        if not math.isfinite(vals.sum()) and not np.isfinite(vals).all():  # the sum: cheaper
            row = int(np.argwhere(~np.isfinite(vals))[0][0])
            raise GeometryError(
                f"update: obstacle {names[row]!r}: the {what} {vals[row].tolist()} is not finite"
            )
        return idx, vals


def _support(
    directions: FloatArray,
    points: FloatArray,
    tie: float,
    padding: NDArray[np.bool_] | None,
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Support points (B, J, d) of point sets (J, V, d) in directions (B, J, d): the mean of
    the points within ``tie`` (m) of the best, and whether the best was alone (B, J);
    ``padding`` (J, V) marks points that are not there."""
    score = np.einsum("bjd,jvd->bjv", directions, points)  # (B, J, V)
    if padding is not None:
        score = np.where(padding[None], -np.inf, score)
    w = score >= score.max(axis=2, keepdims=True) - tie
    count = w.sum(axis=2)
    mean = np.einsum("bjv,jvd->bjd", w.astype(np.float64), points) / count[..., None]
    return mean, count == 1


__all__ = ["MovingObstacles"]
