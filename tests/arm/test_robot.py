"""The Meca500 model: FK against Mecademic's URDF (MuJoCo), Jacobian, CasADi FK, hulls, IK."""

from __future__ import annotations

import os
import struct
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import ConvexHull as QHull
from scipy.spatial.transform import Rotation

from lyapunov_policy.arm.ik import IKSettings, solve_ik, tilt_and_yaw
from lyapunov_policy.arm.meca500 import meca500
from lyapunov_policy.arm.robot import RobotError
from lyapunov_policy.errors import SettingsError

# The only use of the shared reference folder in the project (tests only, never the library).
SHARED = Path(os.environ.get("LYAPUNOV_POLICY_SHARED", Path(__file__).parents[3] / "shared"))
MECA = SHARED / "reference" / "meca500"
needs_reference = pytest.mark.skipif(
    not (MECA / "meca_500_r3.urdf").is_file(),
    reason=f"Mecademic reference description not found at {MECA} (set LYAPUNOV_POLICY_SHARED)",
)
MESHES = ("base", "j1", "j2", "j3", "j4", "j5", "j6")


def _urdf_model() -> object:
    mujoco = pytest.importorskip("mujoco")
    root = ET.parse(MECA / "meca_500_r3.urdf").getroot()
    for link in root.findall("link"):
        for vis in link.findall("visual"):
            link.remove(vis)
        for col in link.findall("collision"):
            mesh = col.find("geometry/mesh")
            assert mesh is not None
            mesh.set("filename", mesh.get("filename", "").split("/")[-1])
    ext = ET.SubElement(root, "mujoco")
    ET.SubElement(
        ext,
        "compiler",
        {"meshdir": str(MECA / "meshes"), "fusestatic": "false", "balanceinertia": "true"},
    )
    return mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))


def _stl_vertices(path: Path) -> np.ndarray:
    data = path.read_bytes()
    n = struct.unpack("<I", data[80:84])[0]
    rec = np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    return np.frombuffer(data[84 : 84 + 50 * n], dtype=rec)["v"].reshape(-1, 3).astype(float)


@needs_reference
def test_fk_matches_mecademic_urdf_in_mujoco() -> None:
    import mujoco

    model = _urdf_model()
    data = mujoco.MjData(model)
    robot = meca500()
    rng = np.random.default_rng(0)
    q = rng.uniform(robot.lower, robot.upper, size=(50, 6))
    tf = robot.forward_kinematics(q)
    pos_err = rot_err = 0.0
    for k in range(len(q)):
        data.qpos[:] = q[k]
        mujoco.mj_kinematics(model, data)
        for i in range(6):
            b = model.body(f"meca_axis_{i + 1}_link").id
            pos_err = max(pos_err, float(np.abs(data.xpos[b] - tf[k, i + 1, :3, 3]).max()))
            rot = data.xmat[b].reshape(3, 3)
            rot_err = max(rot_err, float(np.abs(rot - tf[k, i + 1, :3, :3]).max()))
    assert pos_err < 1e-6
    assert rot_err < 1e-6
    # Limits and speeds read from the URDF.
    for i, joint in enumerate(robot.joints):
        lo, hi = model.jnt_range[i]
        assert abs(lo - joint.lower) < 1e-4 and abs(hi - joint.upper) < 1e-4


@needs_reference
def test_link_hulls_cover_the_collision_meshes() -> None:
    robot = meca500()
    for name, hull in zip(MESHES, robot.links, strict=True):
        v = _stl_vertices(MECA / "meshes" / f"meca_500_r3_{name}_collision.stl")
        assert hull.contains(v, margin=1e-4).all(), name
        # Not wildly larger than the link: at most 1.7x the volume of the mesh's convex hull
        # (plus 5 cm³, the 1 mm margin on the flange disc).
        assert QHull(hull.vertices).volume < 1.7 * QHull(v).volume + 5e-6, name


def test_flange_at_published_position() -> None:
    robot = meca500()
    np.testing.assert_allclose(robot.flange(np.zeros(6))[:3, 3], [0.202498, 0.0, 0.308], atol=1e-9)
    np.testing.assert_allclose(robot.payload_position(np.zeros(6)), [0.218998, 0.0, 0.308])
    # The scene's task-space hull: a box payload in world axes; the default upright can, whose
    # yaw IK leaves free, as the prism it sweeps turning (corners within 1.1 mm of the can).
    box = meca500(payload_shape="box")
    assert not box.free_yaw and robot.free_yaw
    np.testing.assert_allclose(np.ptp(box.task_hull().vertices, axis=0), [0.03, 0.03, 0.03])
    v = robot.task_hull().vertices
    radius = np.linalg.norm(v[:, :2], axis=1)
    assert 0.015 < radius.min() and radius.max() < 0.0161
    np.testing.assert_allclose(np.ptp(v[:, 2]), 0.03)


def test_batched_fk_equals_loop() -> None:
    robot = meca500()
    q = np.random.default_rng(1).uniform(robot.lower, robot.upper, size=(10, 6))
    batched = robot.forward_kinematics(q)
    for k in range(10):
        np.testing.assert_allclose(batched[k], robot.forward_kinematics(q[k]), atol=1e-14)


def test_jacobian_matches_finite_differences() -> None:
    robot = meca500()
    q = np.random.default_rng(2).uniform(robot.lower, robot.upper, size=(4, 6))
    jac = robot.jacobian(q)
    h = 1e-6
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = h
        dp = (robot.payload_position(q + dq) - robot.payload_position(q - dq)) / (2 * h)
        np.testing.assert_allclose(jac[:, :3, i], dp, atol=1e-8)
        r_plus, r_minus = robot.flange(q + dq)[:, :3, :3], robot.flange(q - dq)[:, :3, :3]
        w = (r_plus - r_minus) / (2 * h) @ np.swapaxes(robot.flange(q)[:, :3, :3], 1, 2)
        omega = np.stack([w[:, 2, 1], w[:, 0, 2], w[:, 1, 0]], axis=1)
        np.testing.assert_allclose(jac[:, 3:, i], omega, atol=1e-8)
    # A point on link 3 does not move with joints 4-6.
    j3 = robot.jacobian(q, link=3, point=[0.01, 0.02, 0.03])
    assert np.all(j3[:, :, 3:] == 0.0) and np.abs(j3[:, :, :3]).max() > 0.01


def test_casadi_fk_matches_numpy() -> None:
    import casadi as ca

    robot = meca500()
    qs = ca.SX.sym("q", 6)
    fk = ca.Function("fk", [qs], robot.casadi_forward_kinematics(qs))
    verts = ca.Function("v", [qs], robot.casadi_hull_vertices(qs))
    q = np.random.default_rng(3).uniform(robot.lower, robot.upper, size=(5, 6))
    for qk in q:
        ref = robot.forward_kinematics(qk)
        for k, t in enumerate(fk(qk)):
            np.testing.assert_allclose(np.array(t), ref[k], atol=1e-12)
        for a, b in zip(verts(qk), robot.link_vertices(qk), strict=True):
            np.testing.assert_allclose(np.array(a), b[0], atol=1e-12)


def test_ik_reaches_targets_within_limits() -> None:
    robot = meca500()
    rng = np.random.default_rng(4)
    # Round trip: the payload position of a configuration is reached again from the rest pose.
    q_true = np.array([0.3, 0.4, 0.2, 0.1, -0.5, 0.0])
    q_true = solve_ik(robot, robot.payload_position(q_true)).q[0]  # at the held orientation
    res0 = solve_ik(robot, robot.payload_position(q_true))
    assert res0.success.all() and res0.position_error[0] < 1e-6
    targets = rng.uniform([0.15, -0.12, 0.08], [0.3, 0.12, 0.28], size=(60, 3))
    res = solve_ik(robot, targets, free_yaw=False)
    assert res.success.mean() > 0.9
    ok = res.success
    np.testing.assert_allclose(robot.payload_position(res.q[ok]), targets[ok], atol=1e-6)
    assert np.all(res.q >= robot.lower) and np.all(res.q <= robot.upper)
    # Held orientation: the flange keeps payload_rotation.
    rot = robot.flange(res.q[ok])[:, :3, :3]
    np.testing.assert_allclose(rot, np.broadcast_to(np.eye(3), rot.shape), atol=1e-5)
    # Position-only mode also reaches, and an out-of-reach target reports failure.
    free = solve_ik(robot, targets[:10], orientation=False)
    assert free.success.all()
    far = solve_ik(robot, [1.0, 0.0, 0.2])
    assert not far.success[0] and far.position_error[0] > 0.5


def test_tilt_and_yaw_split_the_orientation_error() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        yaw, tilt = rng.uniform(-3.0, 3.0), rng.normal(size=3) * [0.3, 0.3, 0.0]
        rz = np.array(
            [[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]]
        )
        held = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
        # The flange turned about the vertical by −yaw from the held frame, then tilted.
        r = Rotation.from_rotvec(-tilt).as_matrix() @ rz.T @ held
        t, y = tilt_and_yaw(r[None], held)
        np.testing.assert_allclose(y[0], yaw, atol=1e-9)
        np.testing.assert_allclose(t[0], tilt, atol=1e-9)


def test_free_yaw_ik_holds_the_payload_upright_and_turns_little() -> None:
    robot = meca500()
    targets = np.random.default_rng(4).uniform([0.15, -0.12, 0.08], [0.3, 0.12, 0.28], (60, 3))
    res = solve_ik(robot, targets)  # free yaw: the Meca500's can
    held = solve_ik(robot, targets, free_yaw=False)
    assert res.success.sum() >= held.success.sum() > 50
    ok = res.success
    np.testing.assert_allclose(robot.payload_position(res.q[ok]), targets[ok], atol=1e-6)
    tilt, yaw = tilt_and_yaw(robot.flange(res.q[ok])[:, :3, :3], robot.payload_rotation)
    assert np.linalg.norm(tilt, axis=1).max() < 1e-5  # upright
    np.testing.assert_allclose(res.yaw[ok], yaw, atol=1e-9)
    # Where the held orientation is reachable, the null-space pull brings the yaw back to it.
    both = ok & held.success
    assert np.median(np.abs(yaw[both[ok]])) < 1e-3


def test_joint_clamping_lets_the_other_joints_take_over() -> None:
    robot = meca500()
    rng = np.random.default_rng(0)
    # Warm starts with one joint at a limit, targets 2 cm away: locking the joint a step pushes
    # out (and solving again with the others) succeeds far more often than clipping it.
    q0 = rng.uniform(robot.lower, robot.upper, (400, 6))
    k = rng.integers(0, 6, 400)
    q0[np.arange(400), k] = np.where(rng.random(400) < 0.5, robot.lower[k], robot.upper[k])
    targets = robot.payload_position(q0) + rng.normal(size=(400, 3)) * 0.02
    clamped = solve_ik(robot, targets, q0=q0, iterations=30)
    clipped = solve_ik(robot, targets, q0=q0, iterations=30, clamp=False)
    assert clamped.success.sum() > 2 * clipped.success.sum()
    assert np.all(clamped.q >= robot.lower) and np.all(clamped.q <= robot.upper)


def test_bad_input_raises() -> None:
    robot = meca500()
    with pytest.raises(RobotError, match="shape"):
        robot.forward_kinematics(np.zeros(5))
    with pytest.raises(RobotError, match="NaN"):
        robot.forward_kinematics(np.full(6, np.nan))
    with pytest.raises(RobotError, match="targets"):
        solve_ik(robot, [0.1, 0.2])
    with pytest.raises(RobotError, match="payload size"):
        meca500(payload_size=(0.0, 0.03, 0.03))
    with pytest.raises(RobotError, match="one diameter"):
        meca500(payload_size=(0.03, 0.02, 0.03))
    with pytest.raises(RobotError, match="payload shape"):
        meca500(payload_shape="sphere")


def test_bad_ik_settings_raise_settings_error() -> None:
    robot = meca500()
    with pytest.raises(SettingsError, match="max_step"):
        solve_ik(robot, [0.2, 0.0, 0.2], max_step=0.0)
    with pytest.raises(SettingsError, match="orientation"):
        IKSettings(orientation="yes")
    with pytest.raises(SettingsError, match="unknown"):
        solve_ik(robot, [0.2, 0.0, 0.2], dampig=0.1)
    assert IKSettings().replace(iterations=3).iterations == 3
