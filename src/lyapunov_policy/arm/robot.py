"""A serial arm of the project's own: kinematics, link hulls and the payload.

Frames follow the URDF convention: link i's frame is its parent's frame moved by the joint
origin and then rotated about the joint axis by q_i,
``T_world_link[i] = T_world_link[i-1] · Trans(origin_i) · Rot(axis_i, q_i)``.

Every link carries one convex hull (a box in its own frame, sized to the real link), and the
flange holds a convex payload (a box, or an upright cylinder). The task-space robot of a scene
is the payload: its centre is the position the policy moves, and IK
(:mod:`lyapunov_policy.arm.ik`) keeps its orientation (``payload_rotation``), up to a turn about
the vertical with ``free_yaw`` (:meth:`RobotModel.task_hull` is then the hull the payload
sweeps); see docs/shelf.md#how-the-tracker-gets-through-a-free-yaw-joint-clamping-the-link-guard.
The Meca500 R3 is built by :func:`lyapunov_policy.arm.meca500.meca500`.

Shapes are batch first: q (B, n) in rad, positions (B, 3) in m, transforms (B, ..., 4, 4).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.errors import GeometryError, RobotError
from lyapunov_policy.scene.geometry import ConvexHull

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Joint:
    """One revolute joint: its origin in the parent link frame, axis, limits and top speed."""

    name: str
    origin: FloatArray  # (3,) m, translation parent frame -> joint frame
    axis: FloatArray  # (3,) unit, in the joint frame
    lower: float  # rad
    upper: float  # rad
    max_speed: float  # rad/s


#: Payload shapes (:class:`Payload`).
PAYLOAD_SHAPES = ("box", "cylinder")


@dataclass(frozen=True)
class Payload:
    """An object held at the flange, centred at ``offset`` (flange frame, m): a box of full side
    lengths ``size``, or an upright cylinder (axis along the flange's z) of diameter ``size[0]``
    (= ``size[1]``) and height ``size[2]``, as the ``sides``-gon prism that contains it."""

    size: FloatArray  # (3,) m
    offset: FloatArray  # (3,) m, centre in the flange frame
    shape: str = "box"
    sides: int = 12  # the cylinder's prism (each vertex adds rows to the optimizer's NLP)

    @property
    def hull(self) -> ConvexHull:
        """The payload in the flange frame."""
        if self.shape == "cylinder":
            return ConvexHull.cylinder(
                self.offset, self.size[0] / 2, self.size[2], self.sides, name="payload"
            )
        return ConvexHull.box(self.offset, self.size, [0.0, 0.0, 0.0], name="payload")


def _rotation_about(axis: FloatArray, angle: FloatArray) -> FloatArray:
    """Rotation matrices (B, 3, 3) about a unit ``axis`` (3,) by ``angle`` (B,) (Rodrigues)."""
    k = np.array(
        [[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]]
    )  # (3, 3)
    s = np.sin(angle)[:, None, None]
    c = np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


class RobotModel:
    """A serial chain of revolute joints with one convex hull per link and a payload.

    ``links`` are the hulls of the base link and of the n moving links (n + 1, link frames);
    ``T_world_base`` (4, 4) places the base in the world. ``payload_rotation`` (3, 3) is the
    world orientation of the flange that IK holds (default: the orientation at q = 0).
    """

    def __init__(
        self,
        name: str,
        joints: list[Joint],
        links: list[ConvexHull],
        payload: Payload,
        T_world_base: ArrayLike | None = None,
        link_names: list[str] | None = None,
        payload_rotation: ArrayLike | None = None,
        rest: ArrayLike | None = None,
        free_yaw: bool = False,
        hold_orientation: bool | None = None,
        link_meshes: tuple[tuple[FloatArray, NDArray[np.int64]], ...] | None = None,
    ) -> None:
        if not joints:
            raise RobotError(f"robot {name!r}: needs at least one joint")
        if len(links) != len(joints) + 1:
            raise RobotError(
                f"robot {name!r}: {len(joints)} joints need {len(joints) + 1} link hulls "
                f"(base + one per joint), got {len(links)}"
            )
        for j in joints:
            if not j.lower < j.upper:
                raise RobotError(f"robot {name!r}: joint {j.name!r} has lower >= upper")
            if not j.max_speed > 0:
                raise RobotError(f"robot {name!r}: joint {j.name!r} needs max_speed > 0")
            if abs(float(np.linalg.norm(j.axis)) - 1.0) > 1e-9:
                raise RobotError(f"robot {name!r}: joint {j.name!r} axis is not a unit vector")
        for h in [*links, payload.hull]:
            if h.dimension != 3:
                raise GeometryError(f"robot {name!r}: hull {h.name!r} is not 3D")
        self.name = name
        self.joints = tuple(joints)
        self.links = tuple(links)
        self.link_names = tuple(link_names or [h.name for h in links])
        self.payload = payload
        tb = np.eye(4) if T_world_base is None else np.asarray(T_world_base, dtype=np.float64)
        if tb.shape != (4, 4):
            raise RobotError(f"robot {name!r}: T_world_base must be (4, 4), got {tb.shape}")
        self.T_world_base = tb
        self.lower = np.array([j.lower for j in joints])  # (n,) rad
        self.upper = np.array([j.upper for j in joints])  # (n,) rad
        self.max_speed = np.array([j.max_speed for j in joints])  # (n,) rad/s
        self.rest = np.zeros(self.n_joints) if rest is None else np.asarray(rest, dtype=np.float64)
        self.free_yaw = bool(free_yaw)
        # An arm with fewer than 6 joints cannot hold a 3D orientation everywhere: it carries
        # the payload at whatever orientation its position gives (position-only IK and NLP).
        self.hold_orientation = (
            len(joints) >= 6 if hold_orientation is None else bool(hold_orientation)
        )
        # The links' real surfaces for frames (vertices (m, 3), faces (f, 3) per link, link
        # frames; None: frames draw the hulls), e.g. a URDF's collision meshes.
        if link_meshes is not None and len(link_meshes) != len(links):
            raise RobotError(f"robot {name!r}: link_meshes needs one mesh per link hull")
        self.link_meshes = None if link_meshes is None else tuple(link_meshes)
        if payload_rotation is None:
            payload_rotation = self.flange(np.zeros(self.n_joints))[:3, :3]
        self.payload_rotation = np.asarray(payload_rotation, dtype=np.float64).reshape(3, 3)

    @classmethod
    def from_urdf(
        cls,
        path: str | Path,
        base_link: str | None = None,
        tip_link: str | None = None,
        payload: Payload | None = None,
        mesh_margin: float = 0.0,
        *,
        package_dirs: tuple[str | Path, ...] = (),
        base_pose: ArrayLike | None = None,
        rest: ArrayLike | None = None,
        payload_rotation: ArrayLike | None = None,
        free_yaw: bool = False,
        max_hull_vertices: int | None = None,
    ) -> RobotModel:
        """The arm of a URDF file from ``base_link`` (default: the root) to ``tip_link``
        (default: the one end link), read by :func:`lyapunov_policy.arm.urdf.read_urdf`: joint
        table, limits and speeds, the hull of each link's collision geometry inflated by
        ``mesh_margin`` (m, at most ``max_hull_vertices`` vertices, default 32). The flange is
        the tip link's frame; ``payload`` is in it (default: a 2 cm cube at its origin). ``rest``
        defaults to 0 where inside the limits (else mid-range), ``payload_rotation`` to the
        flange orientation at ``rest``. See docs/robots.md."""
        from lyapunov_policy.arm.urdf import default_rest, read_urdf

        chain = read_urdf(
            path, base_link, tip_link, mesh_margin, package_dirs, base_pose, max_hull_vertices
        )
        joints = [Joint(*row) for row in chain.joints]
        held = Payload(np.full(3, 0.02), np.zeros(3)) if payload is None else payload
        q0 = default_rest(chain) if rest is None else np.asarray(rest, dtype=np.float64)
        if q0.shape != (len(joints),):
            raise RobotError(
                f"robot {chain.name!r}: rest has shape {q0.shape}, one angle per joint needs "
                f"({len(joints)},)"
            )
        args = (chain.name, joints, list(chain.links), held, chain.T_world_base)
        meshes = chain.meshes or None
        robot = cls(*args, list(chain.link_names), payload_rotation, q0, free_yaw)
        held_rotation = robot.flange(q0)[:3, :3] if payload_rotation is None else payload_rotation
        names = list(chain.link_names)
        return cls(*args, names, held_rotation, q0, free_yaw, link_meshes=meshes)

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def payload_hull(self) -> ConvexHull:
        """The payload hull in the flange frame."""
        return self.payload.hull

    def task_hull(self, sides: int = 12) -> ConvexHull:
        """The payload in world axes with its centre at the origin, at ``payload_rotation``: the
        translating robot hull of a scene. With ``free_yaw`` it is the hull the payload sweeps
        turning about the vertical: the upright ``sides``-gon prism around the circle its
        vertices reach (for a cylindrical payload, barely larger than the payload itself)."""
        verts = (self.payload_hull.vertices - self.payload.offset) @ self.payload_rotation.T
        if not self.hold_orientation:  # any orientation: the cube around the payload's ball
            radius = float(np.max(np.linalg.norm(verts, axis=1)))
            return ConvexHull.box(np.zeros(3), np.full(3, 2.0 * radius), [0.0, 0.0, 0.0],
                                  name="payload")  # fmt: skip
        if self.free_yaw:
            radius = float(np.max(np.linalg.norm(verts[:, :2], axis=1)))
            z0, z1 = float(verts[:, 2].min()), float(verts[:, 2].max())
            swept = ConvexHull.cylinder([0.0, 0.0, (z0 + z1) / 2], radius, z1 - z0, sides)
            verts = swept.vertices
        return ConvexHull(verts, name="payload", reference=np.zeros(3))

    def _q(self, q: ArrayLike) -> tuple[FloatArray, bool]:
        arr = np.asarray(q, dtype=np.float64)
        single = arr.ndim == 1
        arr = np.atleast_2d(arr)
        if arr.ndim != 2 or arr.shape[1] != self.n_joints:
            raise RobotError(
                f"robot {self.name!r}: q must have shape (B, {self.n_joints}) or "
                f"({self.n_joints},), got {np.shape(q)}"
            )
        if not np.all(np.isfinite(arr)):
            raise RobotError(f"robot {self.name!r}: q contains NaN or infinite values")
        return arr, single

    # -- forward kinematics ------------------------------------------------------------------
    def forward_kinematics(self, q: ArrayLike) -> FloatArray:
        """T_world_link (B, n + 1, 4, 4) of the base and every link (the last one is the flange);
        (n + 1, 4, 4) for q of shape (n,)."""
        qa, single = self._q(q)
        b = len(qa)
        out = np.empty((b, self.n_joints + 1, 4, 4))
        t = np.broadcast_to(self.T_world_base, (b, 4, 4)).copy()
        out[:, 0] = t
        for i, j in enumerate(self.joints):
            local = np.zeros((b, 4, 4))
            local[:, :3, :3] = _rotation_about(j.axis, qa[:, i])
            local[:, :3, 3] = j.origin
            local[:, 3, 3] = 1.0
            t = t @ local
            out[:, i + 1] = t
        return out[0] if single else out

    def flange(self, q: ArrayLike) -> FloatArray:
        """T_world_flange (B, 4, 4) (the last link's frame)."""
        return self.forward_kinematics(q)[..., -1, :, :]

    def payload_position(self, q: ArrayLike) -> FloatArray:
        """World position (B, 3) of the payload centre (the task-space point), m."""
        t = self.flange(q)
        return t[..., :3, :3] @ self.payload.offset + t[..., :3, 3]

    def link_vertices(self, q: ArrayLike, frames: FloatArray | None = None) -> list[FloatArray]:
        """World vertices of every hull: n + 2 arrays (B, v_k, 3): base, links 1..n, payload.
        ``frames`` is :meth:`forward_kinematics` of q when the caller has it already."""
        qa, _ = self._q(q)
        tf = self.forward_kinematics(qa) if frames is None else frames  # (B, n+1, 4, 4)
        out = []
        for k, h in enumerate(self.links):
            out.append(h.vertices @ np.swapaxes(tf[:, k, :3, :3], 1, 2) + tf[:, k, None, :3, 3])
        f = tf[:, -1]
        out.append(self.payload_hull.vertices @ np.swapaxes(f[:, :3, :3], 1, 2) + f[:, None, :3, 3])
        return out

    @property
    def hull_names(self) -> tuple[str, ...]:
        """Names matching :meth:`link_vertices`: the links, then ``"payload"``."""
        return (*self.link_names, "payload")

    def jacobian(self, q: ArrayLike, link: int = -1, point: ArrayLike | None = None) -> FloatArray:
        """Geometric Jacobian (B, 6, n) of a point fixed to ``link`` (index into the n + 1
        frames; default the flange): rows 0-2 map q̇ to the point's linear velocity (m/s), rows
        3-5 to the link's angular velocity (rad/s), both in the world frame. ``point`` (3,) is in
        the link frame (default: the payload centre for the flange, else the frame origin)."""
        qa, single = self._q(q)
        n = self.n_joints
        k = link % (n + 1)
        if point is None:
            point = self.payload.offset if k == n else np.zeros(3)
        p_local = np.asarray(point, dtype=np.float64).reshape(3)
        tf = self.forward_kinematics(qa)
        p = tf[:, k, :3, :3] @ p_local + tf[:, k, :3, 3]  # (B, 3)
        jac = np.zeros((len(qa), 6, n))
        for i in range(k):
            z = tf[:, i + 1, :3, :3] @ self.joints[i].axis  # (B, 3) joint axis, world
            o = tf[:, i + 1, :3, 3]
            jac[:, :3, i] = np.cross(z, p - o)
            jac[:, 3:, i] = z
        return jac[0] if single else jac

    # -- CasADi -----------------------------------------------------------------------------
    def casadi_forward_kinematics(self, q: Any) -> list[Any]:
        """T_world_link as n + 1 CasADi 4×4 expressions of ``q`` (an SX/MX vector of n)."""
        import casadi as ca

        t = ca.DM(self.T_world_base)
        out = [t]
        for i, j in enumerate(self.joints):
            ax = j.axis
            kx = ca.DM([[0.0, -ax[2], ax[1]], [ax[2], 0.0, -ax[0]], [-ax[1], ax[0], 0.0]])  # (3, 3)
            rot = ca.DM.eye(3) + ca.sin(q[i]) * kx + (1 - ca.cos(q[i])) * (kx @ kx)
            local = ca.vertcat(
                ca.horzcat(rot, ca.DM(j.origin.reshape(3, 1))), ca.DM([[0.0, 0.0, 0.0, 1.0]])
            )
            t = t @ local
            out.append(t)
        return out

    def casadi_hull_vertices(self, q: Any) -> list[Any]:
        """World vertices of every hull as CasADi (v_k, 3) expressions (order of
        :meth:`link_vertices`)."""
        import casadi as ca

        tf = self.casadi_forward_kinematics(q)
        out = []
        hulls = [*self.links, self.payload_hull]
        for k, h in enumerate(hulls):
            t = tf[min(k, self.n_joints)]
            out.append(ca.DM(h.vertices) @ t[:3, :3].T + ca.repmat(t[:3, 3].T, len(h.vertices), 1))
        return out

    def clip(self, q: ArrayLike) -> FloatArray:
        """q clipped to the joint limits."""
        return np.clip(np.asarray(q, dtype=np.float64), self.lower, self.upper)


__all__ = [
    "PAYLOAD_SHAPES",
    "FloatArray",
    "Joint",
    "Payload",
    "RobotError",
    "RobotModel",
]
