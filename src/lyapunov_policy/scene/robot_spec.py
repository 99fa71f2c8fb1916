"""The arm a scene names: the plain ``[robot] urdf = ...`` spec, read and checked with the scene.

A scene's ``[robot]`` table always holds the task-space hull (the payload as it translates,
``cylinder``/``box``/``vertices``). An arm scene adds the robot that carries it::

    [robot]
    cylinder = { center = [0, 0, 0], radius = 0.031, height = 0.06, sides = 12 }
    urdf = "arms/my_arm.urdf"             # relative: against the scene file's folder
    base_link = "base"                    # default: the URDF's root
    tip_link = "tool0"                    # default: the one end link below the base
    base_pose = { position = [0, 0, 0], rpy = [0, 0, 0] }   # the base link in the world
    payload = { shape = "cylinder", size = [0.06, 0.06, 0.06], offset = [0, 0, 0.1] }
    rest = [0, 0, 0, -1.57, 0, 1.57, 0.785]   # rad: IK's start posture, holds the orientation
    mesh_margin = 0.005                   # m, link hulls inflated by this
    max_hull_vertices = 32
    free_yaw = true                       # default: true for a cylindrical payload
    package_dirs = ["ros_ws/src"]         # package:// mesh roots, relative like urdf

``urdf = "pybullet_data:franka_panda/panda.urdf"`` names a file inside the ``pybullet``
wheel's data folder (the built-in ``panda-shelf`` uses it), found when the robot is built.

This stage only checks the keys, types and shapes (:class:`RobotSpec`); the URDF itself is read
when the robot is built (:func:`lyapunov_policy.arm.from_scene.robot_from_scene`), which is where
a missing file, a bad tip link or a mesh that cannot be hulled is reported (``RobotError``
naming the file, link or joint). A scene is re-parsed from its stored text in models and
datasets, so nothing here touches the file system.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.scene import parse

FloatArray = NDArray[np.float64]

#: The prefix of a URDF path inside pybullet's data folder (``pybullet_data.getDataPath()``).
PYBULLET_DATA_PREFIX = "pybullet_data:"
#: Payload shapes (the arm stage's ``PAYLOAD_SHAPES``).
SPEC_PAYLOAD_SHAPES = ("box", "cylinder")
_PAYLOAD_KEYS = {"shape", "size", "offset", "sides"}
_POSE_KEYS = {"position", "rpy"}
#: Most link-hull vertices a scene may ask for (coal's Convex and the NLP's rows).
MAX_SPEC_HULL_VERTICES = 256


@dataclass(frozen=True, eq=False)
class PayloadSpec:
    """The held object in the tip frame: ``shape`` "cylinder" (diameter ``size[0]`` =
    ``size[1]``, height ``size[2]``, as a ``sides``-gon prism) or "box" (side lengths)."""

    shape: str
    size: FloatArray  # (3,) m
    offset: FloatArray  # (3,) m, centre in the tip frame
    sides: int = 12


@dataclass(frozen=True, eq=False)
class RobotSpec:
    """The arm of a scene, as written (see the module docstring); ``base_dir`` is the folder
    relative paths resolve against ("" for scenes not read from a file: the working
    directory)."""

    urdf: str
    base_dir: str = ""
    base_link: str | None = None
    tip_link: str | None = None
    base_position: FloatArray | None = None  # (3,) m; None: the origin
    base_rpy: FloatArray | None = None  # (3,) rad; None: no rotation
    payload: PayloadSpec | None = None
    rest: tuple[float, ...] | None = None
    mesh_margin: float = 0.0
    max_hull_vertices: int | None = None
    free_yaw: bool | None = None  # None: True for a cylindrical payload
    package_dirs: tuple[str, ...] = ()

    @property
    def base_pose(self) -> FloatArray:
        """(4, 4) the base link in the world: ``Trans(position) · Rz · Ry · Rx`` (rpy)."""
        roll, pitch, yaw = (float(a) for a in self._rpy)
        cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
        cy, sy = np.cos(yaw), np.sin(yaw)
        rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
        rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
        pose = np.eye(4)
        pose[:3, :3] = rz @ ry @ rx
        pose[:3, 3] = self._position
        return pose

    @property
    def _position(self) -> FloatArray:
        return np.zeros(3) if self.base_position is None else self.base_position

    @property
    def _rpy(self) -> FloatArray:
        return np.zeros(3) if self.base_rpy is None else self.base_rpy

    def resolve(self, path: str) -> Path:
        """A relative path of the spec against ``base_dir`` (absolute paths unchanged)."""
        p = Path(path).expanduser()
        return p if p.is_absolute() or not self.base_dir else Path(self.base_dir) / p


def _name(ctx: parse.Context, key: str, value: Any) -> str:
    if not isinstance(value, str) or not value.strip():
        raise ctx.err(key, f"expected a non-empty string, got {value!r}")
    return value


def _payload(ctx: parse.Context, value: Any) -> PayloadSpec:
    key = "robot.payload"
    if not isinstance(value, dict):
        raise ctx.err(key, "expected a table {shape, size, offset, sides}")
    parse.check_keys(ctx, value, _PAYLOAD_KEYS, f"{key}.")
    for req in ("size", "offset"):
        if req not in value:
            raise ctx.err(f"{key}.{req}", "missing")
    shape = value.get("shape", "cylinder")
    if shape not in SPEC_PAYLOAD_SHAPES:
        raise ctx.err(
            f"{key}.shape", f"expected one of {', '.join(SPEC_PAYLOAD_SHAPES)}, got {shape!r}"
        )
    size = parse.vector(ctx, f"{key}.size", value["size"], 3)
    if np.any(size <= 0):
        raise ctx.err(f"{key}.size", f"sizes must be > 0, got {size.tolist()}")
    if shape == "cylinder" and size[0] != size[1]:
        raise ctx.err(
            f"{key}.size", f"a cylinder has one diameter: size[0] == size[1], got {size.tolist()}"
        )
    sides = value.get("sides", 12)
    if not isinstance(sides, int) or isinstance(sides, bool) or not 3 <= sides <= 64:
        raise ctx.err(f"{key}.sides", f"expected an integer in [3, 64], got {sides!r}")
    offset = parse.vector(ctx, f"{key}.offset", value["offset"], 3)
    return PayloadSpec(shape, size, offset, sides)


def _pose(ctx: parse.Context, value: Any) -> tuple[FloatArray, FloatArray]:
    key = "robot.base_pose"
    if not isinstance(value, dict):
        raise ctx.err(key, "expected a table {position = [x, y, z], rpy = [roll, pitch, yaw]}")
    parse.check_keys(ctx, value, _POSE_KEYS, f"{key}.")
    pos = parse.vector(ctx, f"{key}.position", value.get("position", [0.0, 0.0, 0.0]), 3)
    rpy = parse.vector(ctx, f"{key}.rpy", value.get("rpy", [0.0, 0.0, 0.0]), 3)
    if np.any(np.abs(rpy) > 2 * np.pi):
        raise ctx.err(f"{key}.rpy", f"angles are in rad, within ±2π, got {rpy.tolist()}")
    return pos, rpy


def _options(ctx: parse.Context, table: dict[str, Any]) -> dict[str, Any]:
    """The optional scalars and lists of the spec, checked."""
    out: dict[str, Any] = {}
    if "rest" in table:
        rest = table["rest"]
        if not isinstance(rest, list) or not rest:
            raise ctx.err("robot.rest", f"expected a list of joint angles (rad), got {rest!r}")
        out["rest"] = tuple(parse.vector(ctx, "robot.rest", rest, len(rest)).tolist())
    if "mesh_margin" in table:
        m = parse.number(ctx, "robot.mesh_margin", table["mesh_margin"], positive=False)
        if not 0.0 <= m <= 0.1:
            raise ctx.err("robot.mesh_margin", f"expected a margin in [0, 0.1] m, got {m!r}")
        out["mesh_margin"] = m
    if "max_hull_vertices" in table:
        v = table["max_hull_vertices"]
        if not isinstance(v, int) or isinstance(v, bool) or not 8 <= v <= MAX_SPEC_HULL_VERTICES:
            raise ctx.err(
                "robot.max_hull_vertices",
                f"expected an integer in [8, {MAX_SPEC_HULL_VERTICES}], got {v!r}",
            )
        out["max_hull_vertices"] = v
    if "free_yaw" in table:
        if not isinstance(table["free_yaw"], bool):
            raise ctx.err("robot.free_yaw", f"expected true or false, got {table['free_yaw']!r}")
        out["free_yaw"] = table["free_yaw"]
    if "package_dirs" in table:
        dirs = table["package_dirs"]
        if not isinstance(dirs, list):
            raise ctx.err("robot.package_dirs", f"expected a list of folders, got {dirs!r}")
        out["package_dirs"] = tuple(
            _name(ctx, f"robot.package_dirs[{i}]", d) for i, d in enumerate(dirs)
        )
    return out


def read_robot_spec(ctx: parse.Context, data: dict[str, Any], where: str) -> RobotSpec | None:
    """The arm of ``[robot]`` (None when it names no ``urdf``); ``where`` is the scene's source,
    whose folder relative paths resolve against when it is a file."""
    table = data.get("robot")
    if not isinstance(table, dict):
        return None
    arm = {k: v for k, v in table.items() if k in parse.ROBOT_ARM_KEYS}
    if not arm:
        return None
    if "urdf" not in arm:
        raise ctx.err(f"robot.{sorted(arm)[0]}", "an arm key needs 'urdf' (the arm's URDF file)")
    urdf = _name(ctx, "robot.urdf", arm["urdf"])
    if urdf.startswith(PYBULLET_DATA_PREFIX) and not urdf[len(PYBULLET_DATA_PREFIX) :].strip("/"):
        raise ctx.err("robot.urdf", f"{urdf!r} names no file inside pybullet_data")
    base_dir = str(Path(where).resolve().parent) if Path(where).is_file() else ""
    pos, rpy = _pose(ctx, arm["base_pose"]) if "base_pose" in arm else (None, None)
    return RobotSpec(
        urdf=urdf,
        base_dir=base_dir,
        base_link=_name(ctx, "robot.base_link", arm["base_link"]) if "base_link" in arm else None,
        tip_link=_name(ctx, "robot.tip_link", arm["tip_link"]) if "tip_link" in arm else None,
        base_position=pos,
        base_rpy=rpy,
        payload=_payload(ctx, arm["payload"]) if "payload" in arm else None,
        **_options(ctx, arm),
    )


__all__ = ["PYBULLET_DATA_PREFIX", "PayloadSpec", "RobotSpec", "read_robot_spec"]
