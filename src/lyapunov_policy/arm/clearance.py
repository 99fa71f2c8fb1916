"""Robot-to-obstacle clearance: signed distances of an arm's moving hulls to a scene's obstacles.

The one home of the arm's clearance, used by the start grid and the tests
(:func:`robot_clearance`), the joint-space optimizer's activation and verification
(:class:`RobotClearance`: exact distances where a cheap lower bound cannot settle a pair) and
the tracker's link guard (:meth:`RobotClearance.contacts`). The moving hulls are links 1..n and
the payload, in the order of ``robot.hull_names[1:]``; pairs of a link with one of
``robot_obstacles`` (the box around the robot's own base, part of the robot) do not count.
Exact distances come from coal (:func:`~lyapunov_policy.scene.geometry.signed_distance`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.arm.robot import FloatArray, RobotModel
from lyapunov_policy.scene.geometry import Contact, ConvexHull, signed_distance
from lyapunov_policy.scene.scene import Scene


@dataclass(frozen=True)
class _Bounds:
    """Padded vertices and facets for :meth:`RobotClearance.lower_bounds` (a padded row
    repeats the first, which never changes a min or a max). Every array is contiguous: a view
    that is neither C- nor F-ordered sends a matrix product down NumPy's slow path."""

    hull_v: FloatArray  # (K, V, 3) moving hulls' vertices, hull frames, m
    hull_n: FloatArray  # (K, F, 3) their facet normals, unit, hull frames
    obs_v: FloatArray  # (J, M, 3) obstacles' vertices, world, m
    obs_n: FloatArray  # (J, G, 3) their facet normals, unit, world
    obs_o: FloatArray  # (J, G) their facet offsets (n·x <= o), m
    obs_c: FloatArray  # (J, 3) their vertex means, m
    n_obs_v: list[int]  # unpadded vertex count of each obstacle


class RobotClearance:
    """Clearance of ``robot``'s moving hulls (K = n + 1: links 1..n, payload) from the J
    obstacles of ``scene``; pairs of a link with one of ``robot_obstacles`` do not count."""

    def __init__(
        self, robot: RobotModel, scene: Scene, robot_obstacles: Sequence[str] = ("robot_base",)
    ) -> None:
        self.robot = robot
        self.scene = scene
        self.names = robot.hull_names[1:]  # moving hulls: links 1..n, payload
        self.hulls = [*robot.links[1:], robot.payload_hull]
        self.frames = [*range(1, robot.n_joints + 1), robot.n_joints]  # index into FK's frames
        own = set(robot_obstacles)
        self.counted = np.array(
            [
                [name == "payload" or o.name not in own for o in scene.obstacles]
                for name in self.names
            ]
        ).reshape(len(self.names), len(scene.obstacles))  # (K, J): the pairs that count
        self.rows = np.cumsum([0] + [len(h.vertices) for h in self.hulls])  # stacked vertices
        self._bounds: _Bounds | None = None

    # -- exact (coal) -------------------------------------------------------------------------
    def contacts(self, tf: FloatArray, which: tuple[Any, ...]) -> list[Contact]:
        """coal :class:`~lyapunov_policy.scene.geometry.Contact` of moving hull k at
        configuration b (transforms ``tf`` (B, n+1, 4, 4)) with obstacle j, for each (b, k, j)
        of ``which`` (three index sequences of one length)."""
        out = []
        for b, k, j in zip(*which, strict=True):
            t = tf[b, self.frames[k]]
            placed = self.hulls[k].at(t[:3, 3], t[:3, :3])  # shares the coal geometry
            out.append(signed_distance(placed, self.scene.obstacles[j].hull))
        return out

    def exact(self, q: ArrayLike) -> FloatArray:
        """Signed distances (B, K, J) at q (B, n) or (n,), m (+inf: pairs that do not count),
        coal for every pair."""
        qa = np.atleast_2d(np.asarray(q, dtype=np.float64))
        b, k, j = np.nonzero(np.broadcast_to(self.counted, (len(qa), *self.counted.shape)))
        out = np.full((len(qa), *self.counted.shape), np.inf)
        out[b, k, j] = [
            c.distance for c in self.contacts(self.robot.forward_kinematics(qa), (b, k, j))
        ]
        return out

    # -- lower bounds (NumPy) ----------------------------------------------------------------
    def placements(self, q: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Transforms (B, n+1, 4, 4), world vertices (B, K, V, 3) and rotations (B, K, 3, 3)
        of the moving hulls at q (B, n); V is the largest vertex count (padded, see
        :meth:`lower_bounds`)."""
        hull_v = self._bounds_data().hull_v
        tf = self.robot.forward_kinematics(q)
        t = tf[:, self.frames]  # (B, K, 4, 4)
        rot = t[..., :3, :3]
        verts = np.einsum("bkij,kvj->bkvi", rot, hull_v) + t[:, :, None, :3, 3]
        return tf, verts, rot

    def lower_bounds(self, verts: FloatArray, rot: FloatArray) -> FloatArray:
        """Lower bounds (B, K, J) of the signed distance of each moving hull (world vertices
        (B, K, V, 3), rotations (B, K, 3, 3), from :meth:`placements`) to each obstacle, m;
        +inf where the pair does not count.

        For a unit direction u, min_v u·v − max_c u·c over the hull's vertices v and the
        obstacle's c is at most the signed distance (equality for the best u when the sets
        are apart; inside, the best u only overestimates the penetration depth), so the
        largest such gap over a few directions is a sound lower bound: the obstacle's facet
        normals, the hull's facet normals and the direction between their centres.
        """
        data = self._bounds_data()
        obs_n, obs_o, obs_v, obs_c = data.obs_n, data.obs_o, data.obs_v, data.obs_c
        b, k, v, _ = verts.shape
        j = len(obs_n)
        # (Reductions run over the leading axis of contiguous arrays: much faster in NumPy.)
        by_vertex = np.ascontiguousarray(np.moveaxis(verts, 2, 0))  # (V, B, K, 3)
        # Obstacle facets: min over the hull's vertices of n·v − o.
        proj = by_vertex.reshape(-1, 3) @ obs_n.reshape(-1, 3).T  # (V·B·K, J·G)
        lb = (proj.reshape(v, b * k, -1).min(axis=0).reshape(b, k, j, -1) - obs_o).max(-1)
        # Hull facets, in the world: min over the obstacle's vertices of m·c − max_v m·v.
        normals = rot @ np.swapaxes(data.hull_n, 1, 2)  # (B, K, 3, F)
        top = (verts @ normals).max(axis=2)  # (B, K, F)
        flat = np.moveaxis(normals, 2, 0).reshape(3, -1)  # (3, B·K·F)
        low = (obs_v.reshape(-1, 3) @ flat).reshape(j, -1, b * k * top.shape[-1]).min(1)
        gap = (low.reshape(j, b, k, -1) - top).max(axis=-1)  # (J, B, K)
        lb = np.maximum(lb, np.moveaxis(gap, 0, -1))
        # Centre to centre.
        centre = verts.mean(axis=2)  # (B, K, 3): the mean of the (padded) vertices is inside
        u = centre[:, :, None, :] - obs_c  # (B, K, J, 3)
        u /= np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), 1e-12)
        hv = np.min(u @ np.swapaxes(verts, 2, 3), axis=-1)  # (B, K, J)
        oc = np.stack([u[:, :, i] @ obs_v[i].T for i in range(j)], axis=2).max(axis=-1)
        lb = np.maximum(lb, hv - oc)
        return np.where(self.counted[None], lb, np.inf)

    def below(self, q: FloatArray, threshold: float) -> tuple[FloatArray, FloatArray]:
        """(distances, lower bounds) (B, K, J) at q (B, n), m: coal's exact distance wherever
        the lower bound is below ``threshold``, the lower bound (>= threshold) elsewhere."""
        tf, verts, rot = self.placements(q)
        lb = self.lower_bounds(verts, rot)
        d = lb.copy()
        need = np.nonzero(lb < threshold)
        d[need] = [c.distance for c in self.contacts(tf, need)]
        return d, lb

    @property
    def obstacle_vertices(self) -> FloatArray:
        """(J, M, 3) world vertices of the obstacles (padded by repeating the first), m."""
        return self._bounds_data().obs_v

    @property
    def obstacle_vertex_counts(self) -> list[int]:
        """The number of (unpadded) vertices of each obstacle."""
        return self._bounds_data().n_obs_v

    def _bounds_data(self) -> _Bounds:
        """The padded hull and obstacle data of :meth:`lower_bounds`, built on first use."""
        if self._bounds is not None:
            return self._bounds

        def pad(blocks: list[FloatArray]) -> FloatArray:
            m = max(len(b) for b in blocks)
            return np.stack([np.concatenate([b, np.repeat(b[:1], m - len(b), 0)]) for b in blocks])

        def facets(h: ConvexHull) -> FloatArray:
            eq = np.column_stack([h.facet_normals, h.facet_offsets])  # n·x <= o, hull frame
            return np.unique(np.round(eq, 12), axis=0)  # qhull repeats a split facet

        obstacles = [ConvexHull(o.hull.world_vertices) for o in self.scene.obstacles]
        hull_f = pad([facets(h) for h in self.hulls])  # (K, F, 4)
        obs_f = pad([facets(o) for o in obstacles])  # (J, G, 4)
        self._bounds = _Bounds(
            hull_v=pad([h.vertices for h in self.hulls]),
            hull_n=np.ascontiguousarray(hull_f[..., :3]),
            obs_v=pad([o.vertices for o in obstacles]),
            obs_n=np.ascontiguousarray(obs_f[..., :3]),
            obs_o=np.ascontiguousarray(obs_f[..., 3]),
            obs_c=np.stack([o.vertices.mean(axis=0) for o in obstacles]),
            n_obs_v=[len(o.vertices) for o in obstacles],
        )
        return self._bounds


def robot_clearance(
    robot: RobotModel,
    scene: Scene,
    q: ArrayLike,
    robot_obstacles: Sequence[str] = ("robot_base",),
) -> FloatArray:
    """Signed distance (B, n_hulls, n_obstacles) in m of every moving robot hull (links 1..n
    and the payload, in the order of ``robot.hull_names[1:]``) to every obstacle at q (B, n),
    through coal; used to cross-check the simulator's contacts. Pairs of a link with one of
    ``robot_obstacles`` (part of the robot itself) are +inf, as the simulator ignores them."""
    return RobotClearance(robot, scene, robot_obstacles).exact(q)


__all__ = ["RobotClearance", "robot_clearance"]
