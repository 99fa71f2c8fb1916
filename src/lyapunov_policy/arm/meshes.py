"""Collision shapes of a URDF link and the one convex hull that contains them all.

A link's collision elements (meshes read with trimesh, boxes, cylinders, spheres) become
:class:`Shape` objects in the link's frame, each known by its support function
h(d) = max over the shape of d · x. :func:`link_hull` returns a validated
:class:`~lyapunov_policy.scene.hull.ConvexHull` that contains every shape inflated by ``margin``
(every point within ``margin`` of a shape is inside) with at most ``max_vertices`` vertices:

* point sets (meshes, boxes) with no margin whose exact hull is small enough: that hull;
* otherwise an outer polytope: the intersection of half-spaces d · x <= h(d) + margin, starting
  from the bounding box and adding, one at a time, the candidate direction (the exact hull's
  facet normals and a spread of directions on the sphere) along which the polytope sticks out
  furthest, while the vertex count stays within the cap. Every half-space is a supporting one,
  so the polytope contains the shapes whatever the stopping point.

Units: m. Shapes and hulls are in the link frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull as _QhullHull
from scipy.spatial import HalfspaceIntersection, QhullError

from lyapunov_policy.errors import GeometryError, RobotError
from lyapunov_policy.scene.hull import ConvexHull

FloatArray = NDArray[np.float64]

#: Default cap on the vertices of one link hull (each vertex adds rows to the arm NLP).
MAX_LINK_HULL_VERTICES = 32
#: Candidate directions spread on the sphere for the outer polytope.
_N_DIRECTIONS = 400
#: Stop refining the outer polytope when it sticks out less than this fraction of its size.
_REL_GAP = 1e-6
#: Surface samples of a curved primitive (candidate directions and the degeneracy check only).
_N_SAMPLES = 64


@dataclass(frozen=True)
class Shape:
    """One collision element in the link frame: a point set (``points`` (m, 3), its hull is the
    shape) or a cylinder (axis z of ``rotation``) / sphere of ``radius`` about ``center``."""

    kind: str  # "points", "cylinder" or "sphere"
    source: str  # what the URDF names (a mesh file, "box", ...) for error messages
    points: FloatArray | None = None  # (m, 3) m, link frame
    center: FloatArray | None = None  # (3,) m, link frame
    rotation: FloatArray | None = None  # (3, 3), shape frame -> link frame
    radius: float = 0.0  # m
    length: float = 0.0  # m, a cylinder's full length
    faces: NDArray[np.int64] | None = None  # (f, 3) a mesh's triangles (for rendering)
    render: bool = True  # drawn in frames (False: one end of a swept finger's travel)

    def surface(self) -> tuple[FloatArray, NDArray[np.int64]]:
        """Triangles to draw: (vertices (m, 3), faces (f, 3)); a mesh's own, the convex hull of
        :meth:`samples` for boxes and primitives."""
        pts = self.samples()
        if self.faces is not None:
            return pts, self.faces
        from scipy.spatial import ConvexHull as QHull

        return pts, np.asarray(QHull(pts).simplices, dtype=np.int64)

    def support(self, dirs: FloatArray) -> FloatArray:
        """h(d) = max over the shape of d · x for unit rows ``dirs`` (k, 3); (k,) m."""
        if self.points is not None:
            return np.max(dirs @ self.points.T, axis=1)
        assert self.center is not None
        h = dirs @ self.center + self.radius * np.linalg.norm(dirs, axis=1)
        if self.kind == "cylinder":
            assert self.rotation is not None
            local = dirs @ self.rotation  # (k, 3): the directions in the cylinder frame
            h = dirs @ self.center + self.radius * np.linalg.norm(local[:, :2], axis=1)
            h = h + 0.5 * self.length * np.abs(local[:, 2])
        return h

    def samples(self) -> FloatArray:
        """Points on the shape (m, 3): the points of a point set, a ring of surface points of a
        primitive."""
        if self.points is not None:
            return self.points
        assert self.center is not None
        dirs = fibonacci_sphere(_N_SAMPLES)
        if self.kind == "sphere":
            return self.center + self.radius * dirs
        assert self.rotation is not None
        a = np.linspace(0.0, 2.0 * np.pi, _N_SAMPLES // 2, endpoint=False)
        ring = np.column_stack([self.radius * np.cos(a), self.radius * np.sin(a)])
        caps = [np.column_stack([ring, np.full(len(a), z)]) for z in (-0.5, 0.5)]
        local = np.vstack(caps) * [1.0, 1.0, self.length]
        return local @ self.rotation.T + self.center


def fibonacci_sphere(n: int) -> FloatArray:
    """``n`` unit vectors (n, 3) spread evenly over the sphere."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5.0**0.5) * i
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def box_shape(size: FloatArray, transform: FloatArray, source: str = "box") -> Shape:
    """A box of full side lengths ``size`` (3,) placed by ``transform`` (4, 4)."""
    corners = np.array(np.meshgrid(*[[-0.5, 0.5]] * 3, indexing="ij")).reshape(3, -1).T * size
    return Shape("points", source, points=corners @ transform[:3, :3].T + transform[:3, 3])


def mesh_shape(path: Path, scale: FloatArray, transform: FloatArray, link: str) -> Shape:
    """The vertices of the mesh file ``path`` (STL, OBJ, DAE, ... as trimesh reads them),
    scaled by ``scale`` (3,) and placed by ``transform`` (4, 4); RobotError naming the link and
    the file when it is missing or unreadable."""
    if not path.is_file():
        raise RobotError(f"link {link!r}: collision mesh {str(path)!r} does not exist")
    try:
        import trimesh
    except ImportError:
        raise RobotError(
            "reading URDF meshes needs trimesh: pip install 'lyapunov-policy[urdf]'"
        ) from None
    try:
        mesh: Any = trimesh.load(str(path), force="mesh", process=False)
        verts = np.asarray(mesh.vertices, dtype=np.float64)
    except Exception as exc:  # trimesh raises many kinds (and asks for pycollada on DAE)
        raise RobotError(
            f"link {link!r}: cannot read collision mesh {str(path)!r}: {exc}"
        ) from None
    if verts.ndim != 2 or verts.shape[1] != 3 or len(verts) == 0:
        raise RobotError(f"link {link!r}: collision mesh {str(path)!r} has no vertices")
    if not np.all(np.isfinite(verts)):
        raise RobotError(f"link {link!r}: collision mesh {str(path)!r} has non-finite vertices")
    pts = (verts * scale) @ transform[:3, :3].T + transform[:3, 3]
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    ok = len(faces) > 0 and faces.min() >= 0 and faces.max() < len(pts)
    return Shape("points", str(path), points=pts, faces=faces if ok else None)


def _polytope(dirs: FloatArray, offsets: FloatArray, inside: FloatArray) -> FloatArray:
    """Vertices (v, 3) of {x : dirs · x <= offsets}, ``inside`` a point strictly inside."""
    halfspaces = np.column_stack([dirs, -offsets])
    verts = HalfspaceIntersection(halfspaces, inside).intersections
    return verts[_QhullHull(verts).vertices]


def _outer_polytope(
    shapes: list[Shape], margin: float, max_vertices: int, inside: FloatArray, normals: FloatArray
) -> FloatArray:
    """The greedy outer polytope of the module docstring: vertices (v <= max_vertices, 3)."""
    axes = np.vstack([np.eye(3), -np.eye(3)])
    cand = np.vstack([normals, fibonacci_sphere(_N_DIRECTIONS)])  # (k, 3) unit
    h_cand = np.max([s.support(cand) for s in shapes], axis=0) + margin  # (k,)
    dirs = axes
    offsets = np.max([s.support(axes) for s in shapes], axis=0) + margin
    verts = _polytope(dirs, offsets, inside)
    size = float(np.max(np.ptp(verts, axis=0)))
    while True:
        gap = np.max(cand @ verts.T, axis=1) - h_cand  # (k,) how far it sticks out
        j = int(np.argmax(gap))
        if gap[j] < _REL_GAP * size:
            return verts
        trial = _polytope(np.vstack([dirs, cand[j]]), np.append(offsets, h_cand[j]), inside)
        if len(trial) > max_vertices:
            return verts
        dirs, offsets, verts = np.vstack([dirs, cand[j]]), np.append(offsets, h_cand[j]), trial


def link_hull(
    shapes: list[Shape],
    name: str,
    margin: float = 0.0,
    max_vertices: int = MAX_LINK_HULL_VERTICES,
) -> ConvexHull:
    """The convex hull (link frame) of ``shapes`` inflated by ``margin`` (m), with at most
    ``max_vertices`` vertices; RobotError naming the link when the shapes are degenerate (flat,
    a line, a point) or the hull cannot be built."""
    sources = ", ".join(sorted({s.source for s in shapes}))
    if not np.isfinite(margin) or margin < 0:
        raise RobotError(f"link {name!r}: the hull margin must be finite and >= 0, got {margin}")
    if max_vertices < 8:
        raise RobotError(f"link {name!r}: max_vertices must be >= 8, got {max_vertices}")
    samples = np.vstack([s.samples() for s in shapes])  # (m, 3)
    try:
        exact = _QhullHull(samples)
        scale = float(np.max(np.ptp(samples, axis=0)))
        if exact.volume <= 1e-12 * scale**3:
            raise QhullError("zero volume")
    except (QhullError, ValueError):
        raise RobotError(
            f"link {name!r}: its collision geometry ({sources}) is degenerate (flat, a line or "
            "a point) and has no convex hull with volume"
        ) from None
    all_points = all(s.kind == "points" for s in shapes)
    if all_points and margin == 0.0 and len(exact.vertices) <= max_vertices:
        verts = samples[exact.vertices]
    else:
        normals = np.unique(np.round(exact.equations[:, :3], 9), axis=0)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        inside = samples[exact.vertices].mean(axis=0)
        try:
            verts = _outer_polytope(shapes, margin, max_vertices, inside, normals)
        except QhullError as exc:
            raise RobotError(f"link {name!r}: cannot build the hull of {sources}: {exc}") from None
        verts = _cover(verts, samples, inside, margin)
    try:
        return ConvexHull.of_points(verts, name=name)
    except GeometryError as exc:
        raise RobotError(f"link {name!r}: the hull of {sources} is not valid: {exc}") from None


def _cover(verts: FloatArray, points: FloatArray, center: FloatArray, margin: float) -> FloatArray:
    """``verts`` scaled about ``center`` just enough that the hull holds ``points`` with
    ``margin`` (absorbs the rounding of the half-space intersection)."""
    qh = _QhullHull(verts)
    normals, offsets = qh.equations[:, :3], -qh.equations[:, 3]
    excess = float(np.max(points @ normals.T - offsets)) + margin  # m, > 0 when a point is out
    rho = float(np.min(offsets - normals @ center))  # m, inscribed distance from the centre
    if excess <= 0.0:
        return verts
    return center + (verts - center) * (1.0 + (excess + 1e-12) / rho)


__all__ = [
    "MAX_LINK_HULL_VERTICES",
    "Shape",
    "box_shape",
    "fibonacci_sphere",
    "link_hull",
    "mesh_shape",
]
