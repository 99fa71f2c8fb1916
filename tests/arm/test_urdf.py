"""URDF arms: ``RobotModel.from_urdf`` against MuJoCo, Pinocchio and PyBullet, hulls, bad input.

Reference kinematics come from three independent URDF readers: MuJoCo and Pinocchio (float64,
compared to 1e-9 m) and PyBullet (its transforms are float32: compared to 1e-6 m). The Panda
ships in the pybullet wheel; the Meca500 URDF is the shared reference folder (skipped when
absent, as in test_robot.py).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import ConvexHull as QHull
from scipy.spatial.transform import Rotation

from lyapunov_policy.arm.meca500 import meca500
from lyapunov_policy.arm.robot import RobotModel
from lyapunov_policy.arm.urdf import UrdfChain, read_urdf
from lyapunov_policy.errors import RobotError

from .test_robot import MECA, needs_reference

pybullet_data = pytest.importorskip("pybullet_data")
PANDA = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
POS_TOL = 1e-9  # m, float64 references
PYBULLET_TOL = 1e-6  # m (and rotation entries): PyBullet stores transforms in float32
MESH_TOL = 1e-7  # m: MuJoCo stores mesh vertices in float32
ARMS = {
    "panda": (PANDA, "panda_link0", "panda_hand", PANDA.parent / "meshes" / "collision"),
    "meca500": (MECA / "meca_500_r3.urdf", None, None, MECA / "meshes"),
}


def _arm_param(name: str) -> object:
    marks = [needs_reference] if name == "meca500" else []
    return pytest.param(name, marks=marks, id=name)


ARM_PARAMS = [_arm_param(n) for n in ARMS]


@pytest.fixture(scope="module")
def loaded() -> dict[str, tuple[RobotModel, UrdfChain]]:
    cache: dict[str, tuple[RobotModel, UrdfChain]] = {}

    class Lazy(dict):  # type: ignore[type-arg]
        def __missing__(self, key: str) -> tuple[RobotModel, UrdfChain]:
            path, base, tip, _ = ARMS[key]
            cache[key] = (RobotModel.from_urdf(path, base, tip), read_urdf(path, base, tip))
            return cache[key]

    return Lazy()


def _configs(robot: RobotModel, n: int = 40, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(robot.lower, robot.upper, (n, robot.n_joints))


def _urdf_frames(robot: RobotModel, chain: UrdfChain, q: np.ndarray) -> np.ndarray:
    """World frames (B, n + 1, 4, 4) of the URDF links ``chain.link_names``."""
    return robot.forward_kinematics(q) @ np.linalg.inv(chain.T_urdf_model)


def _stripped(path: Path, meshdir: Path, absolute: bool) -> ET.Element:
    """The URDF without visuals, collision meshes named by file name (or absolute path)."""
    root = ET.parse(path).getroot()
    for link in root.findall("link"):
        for vis in link.findall("visual"):
            link.remove(vis)
        for mesh in link.iterfind("collision/geometry/mesh"):
            name = mesh.get("filename", "").split("/")[-1]
            mesh.set("filename", str(meshdir / name) if absolute else name)
    return root


def _mujoco(root: ET.Element, meshdir: Path | None) -> object:
    mujoco = pytest.importorskip("mujoco")
    ext = ET.SubElement(root, "mujoco")
    opts = {"fusestatic": "false", "balanceinertia": "true"}
    ET.SubElement(ext, "compiler", opts | ({"meshdir": str(meshdir)} if meshdir else {}))
    return mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))


def _mujoco_frames(model: object, robot: RobotModel, names: tuple[str, ...], q: np.ndarray):
    """World frames (B, len(names), 4, 4) of MuJoCo bodies ``names`` and its data per q."""
    import mujoco

    data = mujoco.MjData(model)
    out = np.tile(np.eye(4), (len(q), len(names), 1, 1))
    adr = [model.jnt_qposadr[model.joint(j.name).id] for j in robot.joints]
    for k, qk in enumerate(q):
        data.qpos[adr] = qk
        mujoco.mj_kinematics(model, data)
        for i, name in enumerate(names):
            b = model.body(name).id
            out[k, i, :3, :3] = data.xmat[b].reshape(3, 3)
            out[k, i, :3, 3] = data.xpos[b]
    return out


# -- the Meca500 ------------------------------------------------------------------------------
@needs_reference
def test_meca500_urdf_equals_handmade_model(loaded) -> None:
    robot, _ = loaded["meca500"]
    ref = meca500()
    q = _configs(ref, 200)
    err = np.abs(robot.forward_kinematics(q) - ref.forward_kinematics(q)).max()
    assert err < POS_TOL
    np.testing.assert_array_equal(robot.lower, ref.lower)
    np.testing.assert_array_equal(robot.upper, ref.upper)
    np.testing.assert_array_equal(robot.max_speed, ref.max_speed)
    np.testing.assert_array_equal(robot.T_world_base, ref.T_world_base)


# -- FK against the reference readers ---------------------------------------------------------
@pytest.mark.parametrize("arm", ARM_PARAMS)
def test_fk_matches_mujoco(arm: str, loaded) -> None:
    robot, chain = loaded[arm]
    path, _, _, meshdir = ARMS[arm]
    model = _mujoco(_stripped(path, meshdir, absolute=False), meshdir)
    q = _configs(robot)
    ours = _urdf_frames(robot, chain, q)[:, 1:]
    theirs = _mujoco_frames(model, robot, chain.link_names[1:], q)
    assert np.abs(ours - theirs).max() < POS_TOL


@pytest.mark.parametrize("arm", ARM_PARAMS)
def test_fk_and_jacobian_match_pinocchio(arm: str, loaded) -> None:
    pin = pytest.importorskip("pinocchio")
    robot, chain = loaded[arm]
    model = pin.buildModelFromUrdf(str(ARMS[arm][0]))
    data = model.createData()
    adr = [model.joints[model.getJointId(j.name)].idx_q for j in robot.joints]
    q = _configs(robot)
    ours = _urdf_frames(robot, chain, q)
    err = 0.0
    for k, qk in enumerate(q):
        qp = pin.neutral(model)
        qp[adr] = qk
        pin.framesForwardKinematics(model, data, qp)
        for i, name in enumerate(chain.link_names):
            err = max(err, np.abs(data.oMf[model.getFrameId(name)].homogeneous - ours[k, i]).max())
        tip = model.getFrameId(chain.link_names[-1])
        jac = pin.computeFrameJacobian(model, data, qp, tip, pin.LOCAL_WORLD_ALIGNED)
        cols = [model.joints[model.getJointId(j.name)].idx_v for j in robot.joints]
        err = max(err, np.abs(jac[:, cols] - robot.jacobian(qk, point=np.zeros(3))).max())
    assert err < POS_TOL


@pytest.mark.parametrize("arm", ARM_PARAMS)
def test_fk_matches_pybullet(arm: str, loaded, tmp_path: Path) -> None:
    p = pytest.importorskip("pybullet")
    robot, chain = loaded[arm]
    path, _, _, meshdir = ARMS[arm]
    local = tmp_path / "arm.urdf"
    local.write_text(ET.tostring(_stripped(path, meshdir, absolute=True), encoding="unicode"))
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(local), useFixedBase=True, physicsClientId=cid)
        info = [p.getJointInfo(body, i, physicsClientId=cid) for i in range(p.getNumJoints(body))]
        joint = {row[1].decode(): row[0] for row in info}
        link = {row[12].decode(): row[0] for row in info}
        q = _configs(robot)
        ours = _urdf_frames(robot, chain, q)
        err = 0.0
        for k, qk in enumerate(q):
            for j, v in zip(robot.joints, qk, strict=True):
                p.resetJointState(body, joint[j.name], v, physicsClientId=cid)
            for i, name in enumerate(chain.link_names[1:], start=1):
                st = p.getLinkState(body, link[name], computeForwardKinematics=True)
                err = max(err, np.abs(np.array(st[4]) - ours[k, i, :3, 3]).max())
                rot = Rotation.from_quat(st[5]).as_matrix()
                err = max(err, np.abs(rot - ours[k, i, :3, :3]).max())
    finally:
        p.disconnect(cid)
    assert err < PYBULLET_TOL


# -- Jacobian and CasADi ----------------------------------------------------------------------
@pytest.mark.parametrize("arm", ARM_PARAMS)
def test_jacobian_matches_finite_differences(arm: str, loaded) -> None:
    robot, _ = loaded[arm]
    q = _configs(robot, 5, seed=3)
    n, h = robot.n_joints, 1e-6
    for link, point in ((-1, None), (3, [0.01, -0.02, 0.03])):
        jac = robot.jacobian(q, link=link, point=point)
        p_local = robot.payload.offset if point is None else np.asarray(point)
        for i in range(n):
            dq = np.zeros(n)
            dq[i] = h
            tp, tm = (
                robot.forward_kinematics(q + dq)[:, link],
                robot.forward_kinematics(q - dq)[:, link],
            )
            dp = ((tp[:, :3, :3] - tm[:, :3, :3]) @ p_local + tp[:, :3, 3] - tm[:, :3, 3]) / (2 * h)
            np.testing.assert_allclose(jac[:, :3, i], dp, atol=1e-8)
            tf = robot.forward_kinematics(q)[:, link]
            w = (tp[:, :3, :3] - tm[:, :3, :3]) / (2 * h) @ np.swapaxes(tf[:, :3, :3], 1, 2)
            omega = np.stack([w[:, 2, 1], w[:, 0, 2], w[:, 1, 0]], axis=1)
            np.testing.assert_allclose(jac[:, 3:, i], omega, atol=1e-8)


def test_casadi_fk_matches_numpy(loaded) -> None:
    import casadi as ca

    robot, _ = loaded["panda"]
    qs = ca.SX.sym("q", robot.n_joints)
    f = ca.Function("fk", [qs], robot.casadi_forward_kinematics(qs))
    for qk in _configs(robot, 5):
        ours = np.stack([np.array(t) for t in f(qk)])
        np.testing.assert_allclose(ours, robot.forward_kinematics(qk), atol=1e-12)


# -- link hulls -------------------------------------------------------------------------------
@pytest.mark.parametrize("arm", ARM_PARAMS)
def test_collision_meshes_inside_link_hulls(arm: str, loaded) -> None:
    """Every vertex of every collision mesh, placed by MuJoCo (its own mesh reader, its own
    FK), lies in its link hull placed by our FK, at random configurations."""
    import mujoco

    robot, chain = loaded[arm]
    path, _, _, meshdir = ARMS[arm]
    model = _mujoco(_stripped(path, meshdir, absolute=False), meshdir)
    data = mujoco.MjData(model)
    owner = {ln: k for k, names in enumerate(chain.merged) for ln in names}
    adr = [model.jnt_qposadr[model.joint(j.name).id] for j in robot.joints]
    rng = np.random.default_rng(5)
    q = _configs(robot, 10, seed=5)
    tf = robot.forward_kinematics(q)
    checked, worst = 0, -np.inf
    for k, qk in enumerate(q):
        data.qpos[:] = rng.uniform(model.jnt_range[:, 0], model.jnt_range[:, 1])  # fingers too
        data.qpos[adr] = qk
        mujoco.mj_kinematics(model, data)
        for g in range(model.ngeom):
            if model.geom_dataid[g] < 0:
                continue
            m = model.geom_dataid[g]
            verts = model.mesh_vert[
                model.mesh_vertadr[m] : model.mesh_vertadr[m] + model.mesh_vertnum[m]
            ]
            world = verts @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g]
            i = owner[model.body(model.geom_bodyid[g]).name]
            local = (world - tf[k, i, :3, 3]) @ tf[k, i, :3, :3]
            hull = robot.links[i]
            depth = (local @ hull.facet_normals.T - hull.facet_offsets).max()
            worst = max(worst, depth)
            checked += len(verts)
    print(arm, "worst", worst)
    assert checked > 1000 and worst < MESH_TOL


@pytest.mark.parametrize("arm", ARM_PARAMS)
def test_hull_margin_and_tightness(arm: str, loaded) -> None:
    """With a margin every collision vertex is at least that deep inside its hull; without,
    the capped hull is at most 1.35x the volume of the exact convex hull of the link."""
    path, base, tip, _ = ARMS[arm]
    margin = 0.005
    inflated = read_urdf(path, base, tip, mesh_margin=margin)
    _, chain = loaded[arm]
    for k, hull in enumerate(inflated.links):
        pts = inflated.collision_points[k]
        depth = (hull.facet_offsets[None] - pts @ hull.facet_normals.T).min()
        assert depth >= margin - 1e-9 and len(hull.vertices) <= 32
        tight = chain.links[k]
        ratio = QHull(tight.vertices).volume / QHull(chain.collision_points[k]).volume
        assert 1.0 - 1e-9 <= ratio < 1.35, (chain.link_names[k], ratio)


# -- written URDFs: any chain length, fixed and continuous joints, primitives -------------------
INERTIAL = (
    '<inertial><mass value="1"/>'
    '<inertia ixx="1e-3" iyy="1e-3" izz="1e-3" ixy="0" ixz="0" iyz="0"/></inertial>'
)
PRIMITIVES = (
    '<box size="0.04 0.03 0.05"/>',
    '<cylinder radius="0.02" length="0.06"/>',
    '<sphere radius="0.025"/>',
)


def _link(name: str, geometry: str | None, rng: np.random.Generator) -> str:
    col = ""
    if geometry is not None:
        xyz, rpy = rng.uniform(-0.03, 0.03, 3), rng.uniform(-np.pi, np.pi, 3)
        col = (
            f'<collision><origin xyz="{_s(xyz)}" rpy="{_s(rpy)}"/>'
            f"<geometry>{geometry}</geometry></collision>"
        )
    return f'<link name="{name}">{INERTIAL}{col}</link>'


def _s(v: np.ndarray) -> str:
    return " ".join(repr(float(x)) for x in v)


def _joint(name: str, kind: str, parent: str, child: str, rng, axis=None, xyz=None) -> str:
    axis = rng.normal(size=3) if axis is None else axis
    xyz = rng.uniform(-0.1, 0.1, 3) if xyz is None else xyz
    lim = {
        "revolute": '<limit lower="-2" upper="2.5" velocity="3" effort="1"/>',
        "continuous": '<limit velocity="4" effort="1"/>',
    }.get(kind, "")
    return (
        f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{_s(xyz)}" rpy="{_s(rng.uniform(-np.pi, np.pi, 3))}"/>'
        f'<axis xyz="{_s(axis / np.linalg.norm(axis))}"/>{lim}</joint>'
    )


def _random_chain(n: int, seed: int) -> tuple[str, np.ndarray]:
    """A URDF with n moving joints (revolute and continuous), fixed joints between some, a
    primitive per link and a tool behind a fixed joint along the last axis; the last axis."""
    rng = np.random.default_rng(seed)
    parts, parent = [_link("base", PRIMITIVES[0], rng)], "base"
    axis = np.zeros(3)
    for i in range(n):
        if rng.random() < 0.5:  # a fixed link in between
            parts += [
                _link(f"fixed{i}", None, rng),
                _joint(f"fj{i}", "fixed", parent, f"fixed{i}", rng),
            ]
            parent = f"fixed{i}"
        kind = "continuous" if i % 3 == 1 else "revolute"
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        parts += [
            _link(f"l{i}", PRIMITIVES[i % 3], rng),
            _joint(f"j{i}", kind, parent, f"l{i}", rng, axis),
        ]
        parent = f"l{i}"
    parts += [
        _link("tool", PRIMITIVES[1], rng),
        _joint("tj", "fixed", parent, "tool", rng, xyz=0.07 * axis),
    ]
    return f'<robot name="r{n}">{"".join(parts)}</robot>', axis


@pytest.mark.parametrize("n", [1, 2, 4, 8])
def test_written_chains_match_mujoco_and_pinocchio(n: int, tmp_path: Path) -> None:
    pin = pytest.importorskip("pinocchio")
    text, _ = _random_chain(n, seed=n)
    path = tmp_path / "arm.urdf"
    path.write_text(text)
    robot = RobotModel.from_urdf(path, tip_link="tool")
    chain = read_urdf(path, tip_link="tool")
    assert robot.n_joints == n and chain.link_names[-1] == "tool"
    for j in robot.joints:  # continuous joints: one turn
        assert (j.lower, j.upper) == ((-np.pi, np.pi) if j.max_speed == 4 else (-2.0, 2.5))
    q = _configs(robot, 20, seed=n)
    ours = _urdf_frames(robot, chain, q)
    theirs = _mujoco_frames(_mujoco(ET.parse(path).getroot(), None), robot, chain.link_names, q)
    assert np.abs(ours - theirs).max() < POS_TOL
    model = pin.buildModelFromUrdf(str(path))
    data = model.createData()
    for k, qk in enumerate(q):
        qp = pin.neutral(model)
        for j, v in zip(robot.joints, qk, strict=True):
            jm = model.joints[model.getJointId(j.name)]
            qp[jm.idx_q : jm.idx_q + jm.nq] = [np.cos(v), np.sin(v)] if jm.nq == 2 else [v]
        pin.framesForwardKinematics(model, data, qp)
        for i, name in enumerate(chain.link_names):
            assert np.abs(data.oMf[model.getFrameId(name)].homogeneous - ours[k, i]).max() < POS_TOL


def _primitive_surface(element: ET.Element) -> np.ndarray:
    """Points on a URDF primitive's surface (its own frame)."""
    g = element.find("geometry")[0]  # type: ignore[index]
    u = np.random.default_rng(0).normal(size=(500, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    if g.tag == "sphere":
        return float(g.get("radius")) * u
    if g.tag == "box":
        size = np.array(g.get("size").split(), dtype=float)
        return np.array(np.meshgrid(*[[-0.5, 0.5]] * 3)).reshape(3, -1).T * size
    r, length = float(g.get("radius")), float(g.get("length"))
    a = np.linspace(0, 2 * np.pi, 360)
    rim = np.column_stack([r * np.cos(a), r * np.sin(a), np.zeros_like(a)])
    half = np.array([0.0, 0.0, length / 2])
    return np.vstack([rim + half, rim - half])


@pytest.mark.parametrize("margin", [0.0, 0.004])
def test_primitives_inside_link_hulls(margin: float, tmp_path: Path) -> None:
    """Boxes, cylinders and spheres, placed by MuJoCo's FK of the written URDF, lie (with the
    margin) in the hulls placed by ours."""
    text, _ = _random_chain(4, seed=11)
    path = tmp_path / "arm.urdf"
    path.write_text(text)
    robot = RobotModel.from_urdf(path, tip_link="tool", mesh_margin=margin)
    chain = read_urdf(path, tip_link="tool", mesh_margin=margin)
    root = ET.parse(path).getroot()
    names = tuple(e.get("name") for e in root.findall("link") if e.find("collision") is not None)
    owner = {ln: k for k, merged in enumerate(chain.merged) for ln in merged}
    q = _configs(robot, 10, seed=2)
    body = _mujoco_frames(_mujoco(root, None), robot, names, q)  # (B, links, 4, 4)
    tf = robot.forward_kinematics(q)
    for i, name in enumerate(names):
        col = next(e for e in root.findall("link") if e.get("name") == name).find("collision")
        o = col.find("origin")
        t_link_col = np.eye(4)
        t_link_col[:3, :3] = Rotation.from_euler(
            "xyz", np.array(o.get("rpy").split(), dtype=float)
        ).as_matrix()
        t_link_col[:3, 3] = np.array(o.get("xyz").split(), dtype=float)
        pts = _primitive_surface(col)
        k = owner[name]
        hull = robot.links[k]
        for b in range(len(q)):
            t = body[b, i] @ t_link_col
            world = pts @ t[:3, :3].T + t[:3, 3]
            local = (world - tf[b, k, :3, 3]) @ tf[b, k, :3, :3]
            depth = (hull.facet_offsets - local @ hull.facet_normals.T).min()
            assert depth >= margin - POS_TOL, (name, depth)


# -- bad input ----------------------------------------------------------------------------------
GOOD = """<robot name="bad">
<link name="base"/>
<link name="a"><collision><geometry>{geom}</geometry></collision></link>
<link name="b"/>
<joint name="ja" type="{kind}"><parent link="base"/><child link="a"/>
<axis xyz="0 0 1"/>{limit}</joint>
<joint name="jb" type="revolute"><parent link="base"/><child link="b"/><axis xyz="0 1 0"/>
<limit lower="-1" upper="1" velocity="1"/></joint>
</robot>"""
LIMIT = '<limit lower="-1" upper="1" velocity="1" effort="1"/>'
FLAT_OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n"
BAD = {
    "does not parse": ("<robot><link name='a'></robot>", {}, "does not parse"),
    "not a robot": ("<model/>", {}, "not <robot>"),
    "missing mesh": (
        GOOD.format(
            geom='<mesh filename="package://pkg/nowhere.stl"/>', kind="revolute", limit=LIMIT
        ),
        {"tip_link": "a"},
        "nowhere.stl",
    ),
    "tip off chain": (
        GOOD.format(geom='<box size="1 1 1"/>', kind="revolute", limit=LIMIT),
        {"base_link": "a", "tip_link": "b"},
        "'b' is not on a chain from base link 'a'",
    ),
    "unknown tip": (
        GOOD.format(geom='<box size="1 1 1"/>', kind="revolute", limit=LIMIT),
        {"tip_link": "hand"},
        "tip link 'hand'",
    ),
    "no tip given": (
        GOOD.format(geom='<box size="1 1 1"/>', kind="revolute", limit=LIMIT),
        {},
        "name tip_link",
    ),
    "degenerate mesh": (
        GOOD.format(geom='<mesh filename="flat.obj"/>', kind="revolute", limit=LIMIT),
        {"tip_link": "a"},
        "link 'a': its collision geometry (",
    ),
    "no limits": (
        GOOD.format(geom='<box size="1 1 1"/>', kind="revolute", limit=""),
        {"tip_link": "a"},
        "joint 'ja' (revolute) has no <limit>",
    ),
    "no range": (
        GOOD.format(geom='<box size="1 1 1"/>', kind="revolute", limit='<limit velocity="1"/>'),
        {"tip_link": "a"},
        "joint 'ja' has no position range",
    ),
    "no velocity": (
        GOOD.format(geom='<box size="1 1 1"/>', kind="continuous", limit='<limit effort="1"/>'),
        {"tip_link": "a"},
        "joint 'ja' has no velocity limit",
    ),
    "prismatic on chain": (
        GOOD.format(geom='<box size="1 1 1"/>', kind="prismatic", limit=LIMIT),
        {"tip_link": "a"},
        "joint 'ja' between 'base' and 'a' is prismatic",
    ),
    "unknown link": (
        GOOD.replace('<child link="b"/>', '<child link="c"/>'),
        {},
        "joint 'jb' names link 'c'",
    ),
    "bad number": (
        GOOD.format(geom='<box size="1 x 1"/>', kind="revolute", limit=LIMIT),
        {"tip_link": "a"},
        "link 'a' box size",
    ),
}


@pytest.mark.parametrize("case", list(BAD), ids=list(BAD))
def test_bad_urdf_raises_robot_error(case: str, tmp_path: Path) -> None:
    text, kwargs, message = BAD[case]
    path = tmp_path / f"{case.replace(' ', '_')}.urdf"
    path.write_text(text)
    (tmp_path / "flat.obj").write_text(FLAT_OBJ)
    with pytest.raises(RobotError) as err:
        RobotModel.from_urdf(path, **kwargs)
    assert message in str(err.value)
    if case != "degenerate mesh":
        assert str(path) in str(err.value) or "nowhere.stl" in str(err.value)


def test_missing_file_and_tip_across_last_axis(tmp_path: Path) -> None:
    with pytest.raises(RobotError, match="does not exist"):
        RobotModel.from_urdf(tmp_path / "none.urdf")
    text = GOOD.format(geom='<box size="1 1 1"/>', kind="revolute", limit=LIMIT).replace(
        "</robot>",
        '<link name="t"/><joint name="jt" type="fixed"><parent link="a"/>'
        '<child link="t"/><origin xyz="0.1 0 0"/></joint></robot>',
    )
    path = tmp_path / "arm.urdf"
    path.write_text(text)
    with pytest.raises(RobotError, match=r"across the axis of joint 'ja'.*tip_link='a'"):
        RobotModel.from_urdf(path, tip_link="t")
    assert RobotModel.from_urdf(path, tip_link="a").n_joints == 1
