"""The pieces of a URDF file that :mod:`lyapunov_policy.arm.urdf` reads element by element.

Numbers and ``<origin>`` transforms of an element, a joint (:class:`UrdfJoint`) and its
``<limit>``, ``<mesh filename>`` look-up (:func:`resolve_mesh`), the collision shapes of a link,
and the off-chain subtree below a chain link: merged through fixed joints, swept over the range
of prismatic ones, left out (and listed) behind any other joint.
"""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.arm.meshes import Shape, box_shape, mesh_shape
from lyapunov_policy.errors import RobotError
from lyapunov_policy.scene.hull import rotation_matrix

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class UrdfJoint:
    """One ``<joint>`` of the file: its links, origin transform and unit axis."""

    name: str
    kind: str
    parent: str
    child: str
    T_parent_joint: FloatArray  # (4, 4) origin transform
    axis: FloatArray  # (3,) unit, joint frame
    element: ET.Element = field(repr=False)


def parse_floats(text: str | None, n: int, default: float, where: str) -> FloatArray:
    """(n,) finite numbers of an attribute's text; ``default`` everywhere when it is absent."""
    if text is None:
        return np.full(n, default)
    try:
        vals = np.array([float(v) for v in text.split()], dtype=np.float64)
    except ValueError:
        raise RobotError(f"{where}: {text!r} is not {n} numbers") from None
    if vals.size != n or not np.all(np.isfinite(vals)):
        raise RobotError(f"{where}: {text!r} is not {n} finite numbers")
    return vals


def origin_transform(origin: ET.Element | None, where: str) -> FloatArray:
    """(4, 4) of an ``<origin xyz rpy>`` (URDF: R = Rz(yaw) Ry(pitch) Rx(roll))."""
    t = np.eye(4)
    if origin is not None:
        t[:3, :3] = rotation_matrix(parse_floats(origin.get("rpy"), 3, 0.0, f"{where} rpy"), 3)
        t[:3, 3] = parse_floats(origin.get("xyz"), 3, 0.0, f"{where} xyz")
    return t


def joint_limits(j: UrdfJoint, where: str) -> tuple[float, float, float]:
    """(lower, upper, velocity) of a moving joint, rad and rad/s."""
    lim = j.element.find("limit")
    if lim is None:
        raise RobotError(f"{where}: joint {j.name!r} ({j.kind}) has no <limit> element")
    speed = parse_floats(lim.get("velocity"), 1, np.nan, f"{where}: joint {j.name!r} velocity")[0]
    if not speed > 0:
        raise RobotError(f"{where}: joint {j.name!r} has no velocity limit > 0 in <limit>")
    if j.kind == "continuous":
        return -np.pi, np.pi, float(speed)
    lo = parse_floats(lim.get("lower"), 1, 0.0, f"{where}: joint {j.name!r} lower")[0]
    hi = parse_floats(lim.get("upper"), 1, 0.0, f"{where}: joint {j.name!r} upper")[0]
    if not lo < hi:
        raise RobotError(
            f"{where}: joint {j.name!r} has no position range (lower {lo} >= upper {hi}); "
            "a revolute joint needs <limit lower upper>"
        )
    return float(lo), float(hi), float(speed)


def resolve_mesh(filename: str, urdf_dir: Path, package_dirs: tuple[Path, ...]) -> Path:
    """The file a ``<mesh filename>`` names: ``package://pkg/rel`` is looked up as
    ``d/pkg/rel`` and ``d/rel`` for each of ``package_dirs``, then the URDF's folder and its
    parent; ``file://`` and plain paths are relative to the URDF's folder."""
    if filename.startswith("package://"):
        pkg, _, rel = filename[len("package://") :].partition("/")
        tries = [d / pkg / rel for d in package_dirs] + [d / rel for d in package_dirs]
        tries += [urdf_dir / pkg / rel, urdf_dir / rel, urdf_dir.parent / rel]
        return next((t for t in tries if t.is_file()), tries[-2])
    if filename.startswith("file://"):
        filename = filename[len("file://") :]
    return urdf_dir / filename


def collision_shapes(
    link: ET.Element,
    T_frame_link: FloatArray,
    where: str,
    urdf_dir: Path,
    package_dirs: tuple[Path, ...],
) -> list[Shape]:
    """The collision elements of ``link`` as shapes in the frame ``T_frame_link`` maps from."""
    out = []
    name = str(link.get("name"))
    for col in link.findall("collision"):
        tf = T_frame_link @ origin_transform(
            col.find("origin"), f"{where}: link {name!r} collision"
        )
        geom = col.find("geometry")
        shape = None if geom is None or len(geom) == 0 else geom[0]
        if shape is None:
            raise RobotError(f"{where}: link {name!r} has a <collision> without <geometry>")
        w = f"{where}: link {name!r} {shape.tag}"
        if shape.tag == "mesh":
            fn = shape.get("filename")
            if not fn:
                raise RobotError(f"{w} has no filename")
            mesh = resolve_mesh(fn, urdf_dir, package_dirs)
            scale = parse_floats(shape.get("scale"), 3, 1.0, f"{w} scale")
            out.append(mesh_shape(mesh, scale, tf, name))
        elif shape.tag == "box":
            out.append(box_shape(parse_floats(shape.get("size"), 3, np.nan, f"{w} size"), tf))
        elif shape.tag in ("cylinder", "sphere"):
            r = float(parse_floats(shape.get("radius"), 1, np.nan, f"{w} radius")[0])
            length = 0.0
            if shape.tag == "cylinder":
                length = float(parse_floats(shape.get("length"), 1, np.nan, f"{w} length")[0])
            out.append(Shape(shape.tag, shape.tag, None, tf[:3, 3], tf[:3, :3], r, length))
        else:
            raise RobotError(f"{where}: link {name!r}: unsupported collision <{shape.tag}>")
    return out


def transform_shape(s: Shape, tf: FloatArray) -> Shape:
    """``s`` moved by the (4, 4) transform ``tf``."""
    if s.points is not None:
        pts = s.points @ tf[:3, :3].T + tf[:3, 3]
        return Shape(s.kind, s.source, points=pts, faces=s.faces, render=s.render)
    assert s.center is not None and s.rotation is not None
    c, r = tf[:3, :3] @ s.center + tf[:3, 3], tf[:3, :3] @ s.rotation
    return Shape(s.kind, s.source, None, c, r, s.radius, s.length, render=s.render)


def subtree_shapes(
    start: str,
    T_frame_start: FloatArray,
    on_chain: set[str],
    by_child: dict[str, UrdfJoint],
    links: dict[str, ET.Element],
    ctx: tuple[str, Path, tuple[Path, ...]],
) -> tuple[list[Shape], list[str], list[str]]:
    """Shapes (in the frame ``T_frame_start`` maps from) of ``start`` and of its off-chain
    subtree, the links merged and the links ignored."""
    where, urdf_dir, pkgs = ctx
    shapes = collision_shapes(links[start], T_frame_start, where, urdf_dir, pkgs)
    merged, ignored = [start], []
    for j in by_child.values():
        if j.parent != start or j.child in on_chain:
            continue
        tf = T_frame_start @ j.T_parent_joint
        if j.kind == "fixed":
            sub, m, ig = subtree_shapes(j.child, tf, on_chain, by_child, links, ctx)
        elif j.kind == "prismatic":
            lo, hi, _ = joint_limits(j, where)
            sub, m, ig = [], [], []
            for s in (lo, hi):  # the swept hull: both ends of the travel
                slide = np.eye(4)
                slide[:3, 3] = s * j.axis
                part, m, ig = subtree_shapes(j.child, tf @ slide, on_chain, by_child, links, ctx)
                if s == lo:  # frames draw the finger once, at the upper end (open)
                    part = [dataclasses.replace(x, render=False) for x in part]
                sub += part
        else:
            sub, m, ig = [], [], descendants(j.child, by_child)
        shapes += sub
        merged += m
        ignored += ig
    return shapes, merged, ignored


def descendants(start: str, by_child: dict[str, UrdfJoint]) -> list[str]:
    """``start`` and every link below it."""
    out = [start]
    for j in by_child.values():
        if j.parent == start:
            out += descendants(j.child, by_child)
    return out


__all__ = [
    "UrdfJoint",
    "collision_shapes",
    "descendants",
    "joint_limits",
    "origin_transform",
    "parse_floats",
    "resolve_mesh",
    "subtree_shapes",
    "transform_shape",
]
