"""The PyBullet back end of the :class:`Simulator` interface (the paper's simulator).

``DIRECT`` mode, no GUI: the robot is one multibody built from the project's hulls (one convex
mesh per link, the payload on a fixed joint at the flange), every obstacle a static body.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.arm.robot import FloatArray, RobotModel
from lyapunov_policy.arm.simulator import (
    LINK_RGBA,
    MARKER_RADIUS,
    PAYLOAD_RGBA,
    SimContact,
    Simulator,
    check_3d,
    default_camera,
    marker_rgba,
    obstacle_rgba,
    quat_wxyz,
)
from lyapunov_policy.errors import SimulationError
from lyapunov_policy.scene.geometry import ConvexHull
from lyapunov_policy.scene.scene import Scene


def _import_pybullet() -> Any:
    try:
        import pybullet
    except ImportError as exc:
        raise SimulationError(
            "the PyBullet simulator needs the 'pybullet' package: "
            "pip install 'lyapunov-policy[sim]'"
        ) from exc
    return pybullet


class PybulletSimulator(Simulator):
    """Kinematic PyBullet simulation (``DIRECT`` mode, no GUI) of ``robot`` in ``scene``: the
    paper's simulator. The robot is one multibody built from the project's hulls (one convex
    mesh per link, the payload on a fixed joint at the flange), every obstacle a static body.
    Contacts come from Bullet's closest-point query within ``margin`` (m); frames from the
    TinyRenderer. Same options as :class:`MujocoSimulator`. Bullet keeps a collision margin of
    about 1 mm around every convex mesh, so it reports pairs up to about 2 mm apart as touching
    (distance offset by about −2 mm): conservative, it never misses a contact.
    """

    def __init__(
        self,
        robot: RobotModel,
        scene: Scene,
        margin: float = 0.0,
        robot_obstacles: Sequence[str] = ("robot_base",),
        width: int = 480,
        height: int = 360,
        camera: tuple[ArrayLike, float, float, float] | None = None,
    ) -> None:
        check_3d(scene)
        p = _import_pybullet()
        self._p = p
        self.robot, self.scene, self.margin = robot, scene, float(margin)
        self.width, self.height = int(width), int(height)
        self.camera = camera or default_camera(scene)
        cid = p.connect(p.DIRECT)
        self._cid = cid

        surfaces = dict(enumerate(robot.link_meshes or ()))  # link index -> its real surface

        def shapes(
            h: ConvexHull, verts: FloatArray, rgba: list[float], link: int = -1
        ) -> tuple[int, int]:
            col = p.createCollisionShape(p.GEOM_MESH, vertices=verts.tolist(), physicsClientId=cid)
            # Frames draw a link's real surface where the model has one, else its hull.
            shown, tri = surfaces[link] if link in surfaces else (verts, h.simplices)
            vis = p.createVisualShape(
                p.GEOM_MESH,
                vertices=np.asarray(shown).tolist(),
                indices=np.concatenate([tri, tri[:, ::-1]]).ravel().tolist(),  # both faces
                rgbaColor=rgba,
                physicsClientId=cid,
            )
            return col, vis

        self._obstacle_bodies = []
        for obs in scene.obstacles:
            rgba = list(obstacle_rgba(obs.name))
            col, vis = shapes(obs.hull, obs.hull.world_vertices, rgba)
            self._obstacle_bodies.append(p.createMultiBody(0.0, col, vis, physicsClientId=cid))
        grey = list(LINK_RGBA)
        base_col, base_vis = shapes(robot.links[0], robot.links[0].vertices, grey, 0)
        cols, viss = [], []
        for k, h in enumerate([*robot.links[1:], robot.payload_hull], start=1):
            rgba = list(PAYLOAD_RGBA) if h is robot.links[-1] else grey
            rgba = list(PAYLOAD_RGBA) if h.name == "payload" else rgba
            c, v = shapes(h, h.vertices, rgba, k if k < len(robot.links) else -1)
            cols.append(c)
            viss.append(v)
        n = robot.n_joints
        tb = robot.T_world_base
        self._body = p.createMultiBody(
            0.0,
            base_col,
            base_vis,
            basePosition=tb[:3, 3].tolist(),
            baseOrientation=_quat_xyzw(tb[:3, :3]),
            linkMasses=[1.0] * (n + 1),
            linkCollisionShapeIndices=cols,
            linkVisualShapeIndices=viss,
            linkPositions=[j.origin.tolist() for j in robot.joints] + [[0.0, 0.0, 0.0]],
            linkOrientations=[[0.0, 0.0, 0.0, 1.0]] * (n + 1),
            # The payload link's centre of mass is the payload centre: getLinkState reports it.
            linkInertialFramePositions=[[0.0, 0.0, 0.0]] * n + [robot.payload.offset.tolist()],
            linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]] * (n + 1),
            linkParentIndices=list(range(n + 1)),  # 0 is the base, k the k-th link
            linkJointTypes=[p.JOINT_REVOLUTE] * n + [p.JOINT_FIXED],
            linkJointAxis=[j.axis.tolist() for j in robot.joints] + [[1.0, 0.0, 0.0]],
            physicsClientId=cid,
        )
        own = set(robot_obstacles)
        self._own = {k for k, o in enumerate(scene.obstacles) if o.name in own}
        self._markers: dict[str, int] = {}
        self.set_joints(robot.clip(robot.rest))

    def set_joints(self, q: ArrayLike) -> None:
        qa = self._checked_joints(q)
        for i, v in enumerate(qa):
            self._p.resetJointState(self._body, i, float(v), physicsClientId=self._cid)
        self._q = qa.copy()

    @property
    def joints(self) -> FloatArray:
        return self._q.copy()

    def payload_position(self) -> FloatArray:
        state = self._p.getLinkState(
            self._body,
            self.robot.n_joints,
            computeForwardKinematics=True,
            physicsClientId=self._cid,
        )
        return np.array(state[0], dtype=np.float64)

    def contacts(self, step: int = -1) -> list[SimContact]:
        names = self.robot.hull_names  # link index -1 is the base, i is hull_names[i + 1]
        out = []
        for j, body in enumerate(self._obstacle_bodies):
            points = self._p.getClosestPoints(
                self._body, body, self.margin, physicsClientId=self._cid
            )
            for pt in points:
                link = int(pt[3])
                part = names[link + 1]
                if link == -1 or (part != "payload" and j in self._own):
                    continue
                out.append(
                    SimContact(
                        step, part, self.scene.obstacles[j].name, float(pt[8]), np.array(pt[5])
                    )
                )
        return out

    def render(self, markers: Sequence[tuple[ArrayLike, str]] = ()) -> NDArray[np.uint8]:
        p, cid = self._p, self._cid
        for k, (pos, kind) in enumerate(markers):
            key = f"{kind}{k}"
            if key not in self._markers:
                vis = p.createVisualShape(
                    p.GEOM_SPHERE,
                    radius=MARKER_RADIUS,
                    rgbaColor=list(marker_rgba(kind)),
                    physicsClientId=cid,
                )
                self._markers[key] = p.createMultiBody(0.0, -1, vis, physicsClientId=cid)
            p.resetBasePositionAndOrientation(
                self._markers[key],
                np.asarray(pos, dtype=float).tolist(),
                [0, 0, 0, 1],
                physicsClientId=cid,
            )
        lookat, dist, az, el = self.camera
        view = p.computeViewMatrixFromYawPitchRoll(
            np.asarray(lookat, dtype=float).tolist(),
            float(dist),
            float(az) - 90.0,
            float(el),
            0.0,
            2,
        )
        proj = p.computeProjectionMatrixFOV(45.0, self.width / self.height, 0.01, 5.0)
        img = p.getCameraImage(
            self.width, self.height, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=cid
        )
        pixels = np.reshape(np.asarray(img[2], dtype=np.uint8), (self.height, self.width, 4))
        return np.ascontiguousarray(pixels[:, :, :3])

    def close(self) -> None:
        if self._cid is not None and self._p.isConnected(self._cid):
            self._p.disconnect(self._cid)
        self._cid = -1


def _quat_xyzw(r: FloatArray) -> list[float]:
    """PyBullet quaternion (x y z w) of a rotation matrix (3, 3)."""
    w, x, y, z = (float(v) for v in quat_wxyz(r))
    return [x, y, z, w]


__all__ = ["PybulletSimulator"]
