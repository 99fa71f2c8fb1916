"""Initial guesses: an inflated occupancy grid and one Dijkstra search from the goal.

A straight line through an obstacle makes IPOPT report infeasibility, so the planner starts
from a grid path. :class:`GridGraph` is built once per scene: cells at least ``d_safe`` + half a
cell diagonal from every obstacle are free (so every grid edge between free cells is
collision-free, since the signed distance is 1-Lipschitz in the translation); one Dijkstra search
from the goal serves every start; a start's grid path is shortened by string pulling and
:func:`resample` spaces it evenly (:see docs/trajopt.md#initial-guess). The same search gives
the path lengths that choose ``dt``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.scene.scene import Scene

FloatArray = NDArray[np.float64]


class GridGraph:
    """Inflated occupancy grid with one Dijkstra search from the goal."""

    def __init__(self, scene: Scene, step: float | None) -> None:
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import dijkstra

        d = scene.dimension
        h = float(step) if step is not None else scene.scale / (150.0 if d == 2 else 40.0)
        self.scene, self.h, self.d = scene, h, d
        self.dsafe = scene.safety_distance
        axes = [
            np.arange(lo, hi + 1e-9, h) for lo, hi in zip(scene.lower, scene.upper, strict=True)
        ]
        self.shape = tuple(len(a) for a in axes)
        self.origin = scene.lower.copy()
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d)  # (G, d)
        self.points = pts
        self.field = scene.min_distance(pts)  # (G,) m
        # Half a cell diagonal: every grid edge (length <= h·sqrt(d)) between free cells keeps
        # every point within that distance of a free end, so it stays >= d_safe.
        self.margin = 0.5 * h * math.sqrt(d)
        free = self.field >= self.dsafe + self.margin
        self.free = free
        g = len(pts)
        idx = np.arange(g).reshape(self.shape)
        rows, cols, weights = [], [], []
        offsets = np.stack(np.meshgrid(*[[-1, 0, 1]] * d, indexing="ij"), -1).reshape(-1, d)
        for off in offsets:
            if tuple(off) <= (0,) * d:  # each undirected edge once
                continue
            src = [slice(max(0, -o), s - max(0, o)) for o, s in zip(off, self.shape, strict=True)]
            dst = [slice(max(0, o), s - max(0, -o)) for o, s in zip(off, self.shape, strict=True)]
            a, b = idx[tuple(src)].ravel(), idx[tuple(dst)].ravel()
            ok = free[a] & free[b]
            rows.append(a[ok])
            cols.append(b[ok])
            weights.append(np.full(int(ok.sum()), h * float(np.linalg.norm(off))))
        # The goal is an extra node joined to nearby free cells by checked straight segments.
        self.goal_node = g
        near, dist = self._attach(scene.goal.reshape(1, d))
        ok = near[0] >= 0
        rows.append(np.full(int(ok.sum()), g))
        cols.append(near[0][ok])
        weights.append(dist[0][ok])
        r, c, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)
        graph = coo_matrix((w, (r, c)), shape=(g + 1, g + 1)).tocsr()
        self.cost, self.pred = dijkstra(graph, directed=False, indices=g, return_predecessors=True)

    def _attach(self, p: FloatArray) -> tuple[NDArray[np.intp], FloatArray]:
        """Cells (B, C) within two cells of each point of ``p`` (B, d) that are free and joined
        to it by a straight segment keeping sd ≥ d_safe (-1 where not), and their distances
        (B, C) in m (inf where not).

        A segment of length L from p to q is certified when sd(p) + sd(q) − L ≥ 2·d_safe (sd is
        1-Lipschitz, so on the segment sd ≥ (sd(p) + sd(q) − L)/2); the rest are sampled.
        """
        offsets = np.stack(np.meshgrid(*[np.arange(-2, 3)] * self.d, indexing="ij"), -1)
        cells = np.round((p - self.origin) / self.h).astype(int)[:, None, :]
        cells = cells + offsets.reshape(1, -1, self.d)  # (B, C, d)
        inside = np.all((cells >= 0) & (cells < np.array(self.shape)), axis=2)
        cells = np.where(inside[..., None], cells, 0)
        flat = np.ravel_multi_index(tuple(np.moveaxis(cells, -1, 0)), self.shape)  # (B, C)
        q = self.points[flat]  # (B, C, d)
        length = np.linalg.norm(q - p[:, None, :], axis=2)  # (B, C)
        sd_p = self.scene.min_distance(p)  # (B,)
        ok = inside & self.free[flat]
        certified = sd_p[:, None] + self.field[flat] - length >= 2.0 * self.dsafe
        check = np.flatnonzero(ok & ~certified)
        if check.size:
            t = np.linspace(0.0, 1.0, 9)[None, :, None]
            p_rep = np.broadcast_to(p[:, None, :], q.shape).reshape(-1, self.d)[check]
            q_chk = q.reshape(-1, self.d)[check]
            samples = p_rep[:, None, :] + t * (q_chk - p_rep)[:, None, :]  # (K, 9, d)
            clear = self.scene.min_distance(samples.reshape(-1, self.d)).reshape(-1, 9)
            ok.flat[check] = clear.min(axis=1) >= self.dsafe
        return np.where(ok, flat, -1), np.where(ok, length, np.inf)

    def path_lengths(self, starts: FloatArray) -> FloatArray:
        """(B,) length of the grid path from each start (B, d) to the goal, m (inf: none)."""
        near, dist = self._attach(np.atleast_2d(starts))
        total = dist + np.where(near >= 0, self.cost[np.maximum(near, 0)], np.inf)
        return total.min(axis=1)

    def path_length(self, start: FloatArray) -> float:
        """Length of the grid path from ``start`` (d,) to the goal, m (inf: not connected)."""
        return float(self.path_lengths(np.reshape(start, (1, -1)))[0])

    def path(self, start: FloatArray) -> FloatArray | None:
        """(K, d) shortened collision-free polyline from ``start`` to the goal, or None."""
        near, dist = self._attach(np.reshape(start, (1, -1)))
        total = dist[0] + np.where(near[0] >= 0, self.cost[np.maximum(near[0], 0)], np.inf)
        k = int(np.argmin(total))
        if not math.isfinite(total[k]):
            return None
        nodes = [int(near[0, k])]
        while nodes[-1] != self.goal_node:
            nodes.append(int(self.pred[nodes[-1]]))
        pts = np.vstack([start, self.points[nodes[:-1]], self.scene.goal])
        # Keep only the turns of the grid path: the straight runs between them are grid edges
        # (collision-free), and string pulling then has a few candidates instead of hundreds.
        step = np.diff(pts, axis=0)
        turn = np.any(np.abs(np.diff(step, axis=0)) > 1e-9 * self.h, axis=1)
        pts = pts[np.concatenate([[True], turn, [True]])]
        return self._shorten(pts)

    def _lower_bound(self, p: FloatArray) -> FloatArray:
        """(B,) lower bound of the signed distance at points (B, d): field at the nearest grid
        point minus the distance to it (1-Lipschitz)."""
        cell = np.clip(
            np.round((p - self.origin) / self.h).astype(int), 0, np.array(self.shape) - 1
        )
        q = self.origin + cell * self.h
        flat = np.ravel_multi_index(tuple(cell.T), self.shape)
        return self.field[flat] - np.linalg.norm(p - q, axis=1)

    def _shorten(self, pts: FloatArray) -> FloatArray:
        """String pulling: from each kept point jump to the farthest later point whose straight
        segment provably keeps sd ≥ d_safe (grid lower bound, samples every h/2)."""
        keep = [0]
        i, k = 0, len(pts)
        while i < k - 1:
            cand = np.arange(i + 1, k)
            seg = pts[cand] - pts[i]  # (C, d)
            n_s = max(2, int(np.ceil(np.linalg.norm(seg, axis=1).max() / (0.5 * self.h))) + 1)
            t = np.linspace(0.0, 1.0, n_s)
            samples = pts[i] + t[None, :, None] * seg[:, None, :]  # (C, S, d)
            lb = self._lower_bound(samples.reshape(-1, self.d)).reshape(len(cand), n_s)
            seg_len = np.linalg.norm(seg, axis=1)
            slack = 0.5 * seg_len / (n_s - 1)  # between samples
            ok = np.all(lb[:, 1:-1] - slack[:, None] >= self.dsafe, axis=1) if n_s > 2 else None
            visible = np.flatnonzero(ok) if ok is not None else np.zeros(0, dtype=int)
            j = int(cand[visible[-1]]) if visible.size else i + 1
            keep.append(j)
            i = j
        return pts[keep]


def resample(polyline: ArrayLike, n_points: int) -> FloatArray:
    """(n_points, d) points evenly spaced by arc length along ``polyline`` (K, d)."""
    p = np.asarray(polyline, dtype=np.float64)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    if s[-1] == 0:
        return np.repeat(p[:1], n_points, axis=0)
    target = np.linspace(0.0, s[-1], n_points)
    return np.column_stack([np.interp(target, s, p[:, i]) for i in range(p.shape[1])])


__all__ = ["GridGraph", "resample"]
