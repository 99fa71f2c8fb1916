"""A serial chain read from a URDF file, in the joint-table form of :class:`RobotModel`.

:func:`read_urdf` parses the URDF (stdlib XML, no ROS), walks the chain from ``base_link`` to
``tip_link`` and returns a :class:`UrdfChain`: one row per moving joint in the form of
:data:`~lyapunov_policy.arm.meca500.MECA500_JOINTS` (name, origin, axis, lower, upper, speed),
one hull per model link, and the base pose. ``RobotModel.from_urdf`` builds the model from it,
so URDF arms run through the same NumPy and CasADi kinematics as the hand-made Meca500.

The model's joint has no origin rotation (``Trans(origin) · Rot(axis, q)``), a URDF joint has
one (``Trans(xyz) · RPY(rpy) · Rot(axis, q)``). Model frame k is therefore URDF link k's frame
turned by a constant rotation Q_k, ``T_urdf_model[k] = [Q_k | 0]``: with
Q_{k-1} = R_k · Q_k (R_k the rotation of everything fixed before joint k) the origin rotations
vanish, origins become Q_{k-1}ᵀ t_k and axes Q_kᵀ a_k. Q_n is chosen so that the last model frame
*is* the tip link's frame; Q_0 then gives the base its rotation (in ``T_world_base``). A chain
without origin rotations (the Meca500) has every Q_k = I: its table is the URDF's numbers.

* fixed joints merge their child into the parent link (geometry and transform);
* revolute joints give their limits and velocity; continuous joints get [-π, π] (one turn:
  every orientation once, bounded for sampling and the NLP) and their velocity limit;
* off-chain subtrees hanging from a chain link through fixed joints are merged into that link,
  through prismatic joints (a gripper's fingers) as the hull swept over their range; subtrees
  behind other joints are left out and listed in ``UrdfChain.ignored_links``;
* the tip may sit behind fixed joints after the last moving joint when that offset lies along
  the last axis (the Panda's hand); otherwise name the last moving link as the tip.

Every malformed input raises :class:`RobotError` naming the file and the link or joint.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.arm.meshes import MAX_LINK_HULL_VERTICES, Shape, link_hull
from lyapunov_policy.arm.urdf_tree import (
    UrdfJoint,
    joint_limits,
    origin_transform,
    parse_floats,
    resolve_mesh,
    subtree_shapes,
)
from lyapunov_policy.errors import RobotError
from lyapunov_policy.scene.hull import ConvexHull

FloatArray = NDArray[np.float64]
#: One joint-table row: (name, origin (3,) m, axis (3,) unit, lower, upper rad, speed rad/s).
JointRow = tuple[str, FloatArray, FloatArray, float, float, float]

#: Joint types a chain may hold: moving ones become model joints, fixed ones merge.
MOVING_TYPES = ("revolute", "continuous")
#: Side length (m) of the placeholder hull of a model link with no collision geometry.
EMPTY_LINK_SIZE = 1e-3


@dataclass(frozen=True)
class UrdfChain:
    """What :func:`read_urdf` reads: the model's joint table, hulls and frames."""

    name: str  # the URDF robot name
    path: Path
    joints: tuple[JointRow, ...]
    links: tuple[ConvexHull, ...]  # n + 1 hulls, model link frames
    link_names: tuple[str, ...]  # the URDF link of each model frame: base, moving links, tip
    T_world_base: FloatArray  # (4, 4) model base frame in the world (= the URDF base link)
    T_urdf_model: FloatArray  # (n + 1, 4, 4) model frame k in URDF link k's frame
    collision_points: tuple[FloatArray, ...]  # (m_k, 3) sampled collision geometry, model frames
    merged: tuple[tuple[str, ...], ...]  # URDF links whose geometry each model link holds
    ignored_links: tuple[str, ...]  # links behind off-chain moving joints (not in any hull)
    # per model link: its collision surfaces to draw (vertices (m, 3), faces (f, 3)), model frame
    meshes: tuple[tuple[FloatArray, NDArray[np.int64]], ...] = ()


def _parse(path: Path) -> tuple[str, dict[str, ET.Element], dict[str, UrdfJoint]]:
    """Robot name, links by name and joints by child link name."""
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise RobotError(f"URDF {str(path)!r} does not exist") from None
    except (ET.ParseError, OSError) as exc:
        raise RobotError(f"URDF {str(path)!r} does not parse: {exc}") from None
    if root.tag != "robot":
        raise RobotError(f"URDF {str(path)!r}: the root element is <{root.tag}>, not <robot>")
    links = {str(e.get("name")): e for e in root.findall("link")}
    by_child: dict[str, UrdfJoint] = {}
    for e in root.findall("joint"):
        name, kind = str(e.get("name")), str(e.get("type"))
        where = f"URDF {str(path)!r}: joint {name!r}"
        parent, child = e.find("parent"), e.find("child")
        if parent is None or child is None:
            raise RobotError(f"{where} needs <parent link> and <child link>")
        p, c = str(parent.get("link")), str(child.get("link"))
        for ln in (p, c):
            if ln not in links:
                raise RobotError(f"{where} names link {ln!r}, which the file does not define")
        if c in by_child:
            raise RobotError(f"{where}: link {c!r} already has parent joint {by_child[c].name!r}")
        axis_el = e.find("axis")
        axis = parse_floats(
            None if axis_el is None else axis_el.get("xyz"), 3, 0.0, f"{where} axis"
        )
        if axis_el is None:
            axis = np.array([1.0, 0.0, 0.0])  # the URDF default
        norm = float(np.linalg.norm(axis))
        if kind in (*MOVING_TYPES, "prismatic") and not norm > 1e-9:
            raise RobotError(f"{where} has a zero axis")
        axis = axis / norm if norm > 0 else axis
        tf = origin_transform(e.find("origin"), f"{where} origin")
        by_child[c] = UrdfJoint(name, kind, p, c, tf, axis, e)
    return str(root.get("name", path.stem)), links, by_child


def _chain(
    path: Path,
    links: dict[str, ET.Element],
    by_child: dict[str, UrdfJoint],
    base: str | None,
    tip: str | None,
) -> tuple[str, str, list[UrdfJoint]]:
    """Base, tip and the joints from base to tip in order."""
    where = f"URDF {str(path)!r}"
    roots = [n for n in links if n not in by_child]
    if len(roots) != 1:
        raise RobotError(f"{where}: the links form {len(roots)} trees (roots {roots}), not one")
    base = roots[0] if base is None else base
    children: dict[str, list[str]] = {}
    for j in by_child.values():
        children.setdefault(j.parent, []).append(j.child)
    if tip is None:
        leaves, stack = [], [base]
        while stack:
            ln = stack.pop()
            stack += children.get(ln, [])
            leaves += [] if ln in children else [ln]
        if len(leaves) != 1:
            raise RobotError(f"{where}: several end links {sorted(leaves)}; name tip_link")
        tip = leaves[0]
    for role, ln in (("base", base), ("tip", tip)):
        if ln not in links:
            raise RobotError(f"{where}: {role} link {ln!r} is not a link of the file")
    path_joints: list[UrdfJoint] = []
    ln = tip
    while ln != base:
        if ln not in by_child:
            raise RobotError(
                f"{where}: tip link {tip!r} is not on a chain from base link {base!r} (its "
                f"chain to the root {roots[0]!r} does not pass {base!r})"
            )
        path_joints.append(by_child[ln])
        ln = by_child[ln].parent
    return base, tip, path_joints[::-1]


@dataclass(frozen=True)
class _Segments:
    """The chain cut at its moving joints, fixed joints merged into the link before them."""

    groups: list[list[tuple[str, FloatArray]]]  # per model link: (URDF link, T_first_link)
    moving: list[UrdfJoint]  # the n moving joints, base to tip
    fixed_before: list[FloatArray]  # A_k: U_{k-1} -> joint k frame at q = 0
    pending: FloatArray  # (4, 4) the tip in the last moving joint's child link


def _base_pose(base_pose: ArrayLike | None, where: str) -> FloatArray:
    """(4, 4) pose of the URDF base link in the world, default identity."""
    pose = np.eye(4) if base_pose is None else np.asarray(base_pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise RobotError(f"{where}: base_pose must be a finite (4, 4) transform")
    return pose


def _merge_fixed(chain: list[UrdfJoint], where: str, base: str, tip: str) -> _Segments:
    """Cut the chain at its moving joints; each fixed joint merges its child into the link
    before it."""
    groups: list[list[tuple[str, FloatArray]]] = [[(base, np.eye(4))]]
    moving: list[UrdfJoint] = []
    fixed_before: list[FloatArray] = []  # A_k: U_{k-1} -> joint k frame at q = 0
    pending = np.eye(4)
    for j in chain:
        if j.kind == "fixed":
            pending = pending @ j.T_parent_joint
            groups[-1].append((j.child, pending))
        elif j.kind in MOVING_TYPES:
            fixed_before.append(pending @ j.T_parent_joint)
            moving.append(j)
            groups.append([(j.child, np.eye(4))])
            pending = np.eye(4)
        else:
            raise RobotError(
                f"{where}: joint {j.name!r} between {base!r} and {tip!r} is {j.kind}; the "
                f"chain may hold only {', '.join(MOVING_TYPES)} and fixed joints"
            )
    if not moving:
        raise RobotError(f"{where}: no moving joint between {base!r} and {tip!r}")
    return _Segments(groups, moving, fixed_before, pending)


def _frames(seg: _Segments, where: str, tip: str) -> tuple[list[FloatArray], FloatArray, float]:
    """(Q_k (3, 3) for k = 0..n, T_urdf_model (n + 1, 4, 4), the tip's offset along the last
    axis, m): the constant rotations that take the origin rotations out of the joints."""
    moving, fixed_before, pending = seg.moving, seg.fixed_before, seg.pending
    last = moving[-1]
    along = float(pending[:3, 3] @ last.axis)
    if np.linalg.norm(pending[:3, 3] - along * last.axis) > 1e-9:
        raise RobotError(
            f"{where}: tip link {tip!r} is offset from {last.child!r} across the axis of joint "
            f"{last.name!r}, which the model cannot hold; use tip_link={last.child!r}"
        )
    n = len(moving)
    rot = [np.eye(3)] * (n + 1)  # Q_k: model frame k in URDF link k's frame
    rot[n] = pending[:3, :3]
    for k in range(n, 0, -1):
        rot[k - 1] = fixed_before[k - 1][:3, :3] @ rot[k]
    S = np.tile(np.eye(4), (n + 1, 1, 1))  # (n + 1, 4, 4) T_urdf_model
    S[:, :3, :3] = rot
    S[n, :3, 3] = along * last.axis
    return rot, S, along


def _joint_table(seg: _Segments, rot: list[FloatArray], along: float, where: str) -> list[JointRow]:
    """One row per moving joint: origin and axis in the model frames, limits and speed."""
    moving, fixed_before = seg.moving, seg.fixed_before
    n = len(moving)
    joints = []
    for k, (j, a) in enumerate(zip(moving, fixed_before, strict=True), start=1):
        shift = along * j.axis if k == n else np.zeros(3)
        origin = rot[k - 1].T @ (a[:3, 3] + a[:3, :3] @ shift)
        joints.append((j.name, origin, rot[k].T @ j.axis, *joint_limits(j, where)))
    return joints


def _hulls(
    seg: _Segments,
    S: FloatArray,
    tip: str,
    tree: tuple[set[str], dict[str, UrdfJoint], dict[str, ET.Element]],
    ctx: tuple[str, Path, tuple[Path, ...]],
    mesh_margin: float,
    cap: int,
) -> tuple[list[ConvexHull], list[FloatArray], list[tuple[str, ...]], list[str], list[Any]]:
    """Per model link: its hull, its sampled collision points (model frame), the URDF links
    merged into it; the links left out; per model link, its surfaces to draw
    (:func:`_surfaces`). ``tree`` is (links on the chain, joints by child, links by name)."""
    on_chain, by_child, links = tree
    n = len(seg.moving)
    hulls: list[ConvexHull] = []
    points: list[FloatArray] = []
    merged: list[tuple[str, ...]] = []
    ignored: list[str] = []
    meshes: list[Any] = []
    for k, group in enumerate(seg.groups):
        name = tip if k == n else group[0][0]
        model_from_urdf = np.linalg.inv(S[k])
        shapes: list[Shape] = []
        names: list[str] = []
        for ln, tf in group:
            sub, m, ig = subtree_shapes(ln, model_from_urdf @ tf, on_chain, by_child, links, ctx)
            shapes, names, ignored = shapes + sub, names + m, ignored + ig
        if shapes:
            hull = link_hull(shapes, name, mesh_margin, cap)
            points.append(np.vstack([s.samples() for s in shapes]))
        else:  # RobotModel holds one hull per link: a placeholder at the frame origin
            hull = ConvexHull.box(np.zeros(3), [EMPTY_LINK_SIZE] * 3, [0.0, 0.0, 0.0], name=name)
            points.append(np.zeros((0, 3)))
        hulls.append(hull)
        merged.append(tuple(names))
        meshes.append(_surfaces(shapes, hull))
    return hulls, points, merged, ignored, meshes


def _surfaces(shapes: list[Shape], hull: ConvexHull) -> tuple[FloatArray, NDArray[np.int64]]:
    """One link's collision surfaces as one triangle mesh (vertices (m, 3), faces (f, 3)): the
    shapes drawn in frames (:attr:`Shape.render`), or the hull where the link has none."""
    verts: list[FloatArray] = []
    faces: list[NDArray[np.int64]] = []
    count = 0
    for shape in shapes:
        if shape.render:
            v, f = shape.surface()
            verts.append(v)
            faces.append(f + count)
            count += len(v)
    if not verts:
        return _surfaces([Shape("points", hull.name, points=hull.vertices)], hull)
    return np.vstack(verts), np.vstack(faces)


def read_urdf(
    path: str | Path,
    base_link: str | None = None,
    tip_link: str | None = None,
    mesh_margin: float = 0.0,
    package_dirs: tuple[str | Path, ...] = (),
    base_pose: ArrayLike | None = None,
    max_hull_vertices: int | None = None,
) -> UrdfChain:
    """The chain of ``path`` from ``base_link`` (default: the root) to ``tip_link`` (default:
    the one end link below the base) as a :class:`UrdfChain`; ``mesh_margin`` (m) inflates
    every link hull, ``base_pose`` (4, 4) places the URDF base link in the world (default:
    identity), ``package_dirs`` resolve ``package://`` mesh names (:func:`resolve_mesh`),
    ``max_hull_vertices`` caps each link hull (default :data:`MAX_LINK_HULL_VERTICES`)."""
    path = Path(path)
    cap = MAX_LINK_HULL_VERTICES if max_hull_vertices is None else max_hull_vertices
    robot_name, links, by_child = _parse(path)
    where = f"URDF {str(path)!r}"
    base, tip, chain = _chain(path, links, by_child, base_link, tip_link)
    pose = _base_pose(base_pose, where)
    seg = _merge_fixed(chain, where, base, tip)
    rot, S, along = _frames(seg, where, tip)
    joints = _joint_table(seg, rot, along, where)
    on_chain = {base, *(j.child for j in chain)}
    ctx = (where, path.parent, tuple(Path(d) for d in package_dirs))
    tree = (on_chain, by_child, links)
    hulls, points, merged, ignored, meshes = _hulls(seg, S, tip, tree, ctx, mesh_margin, cap)
    n = len(seg.moving)
    T_base_model = np.eye(4)
    T_base_model[:3, :3] = rot[0]
    return UrdfChain(
        name=robot_name,
        path=path,
        joints=tuple(joints),
        links=tuple(hulls),
        link_names=(base, *(j.child for j in seg.moving[:-1]), tip),
        T_world_base=pose @ T_base_model,
        T_urdf_model=np.concatenate([S[:n], np.eye(4)[None]]),  # the flange is the tip
        collision_points=tuple(points),
        merged=tuple(merged),
        ignored_links=tuple(ignored),
        meshes=tuple(meshes),
    )


def default_rest(chain: UrdfChain) -> FloatArray:
    """The IK starting posture of a URDF arm (n,) rad: 0 where that is strictly inside a
    joint's limits, else the middle of its range."""
    lower = np.array([j[3] for j in chain.joints])
    upper = np.array([j[4] for j in chain.joints])
    return np.where((lower < 0.0) & (0.0 < upper), 0.0, 0.5 * (lower + upper))


__all__ = [
    "EMPTY_LINK_SIZE",
    "MOVING_TYPES",
    "UrdfChain",
    "default_rest",
    "read_urdf",
    "resolve_mesh",
]
