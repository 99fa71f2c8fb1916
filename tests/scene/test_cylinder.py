"""Exact 3D cylinders (``exact_cylinder``; scene/solids.py, scene/solid_terms.py): a closed form
for a ball robot, an independent reference (support function, dense directions, Nelder–Mead)
and coal for polytope and capsule robots, the kernels and displacements, the scene key's checks
(``cylinder`` stays the prism), a cylinder robot."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy import parse_scene
from lyapunov_policy.errors import SceneError
from lyapunov_policy.scene.clearance import TranslationalClearance
from lyapunov_policy.scene.distance import signed_distance_exact
from lyapunov_policy.scene.hull import ConvexHull, rotation_matrix
from lyapunov_policy.scene.shapes import RoundedHull
from lyapunov_policy.scene.solids import CylinderHull, solid_terms
from tests.scene.solid_reference import coal_distances, dense_lower_bound, reference

CAN = CylinderHull.of([0.5, 0.4, 0.3], 0.1, 0.3, [1.0, 1.0, 0.5], name="can")
ROBOTS = {
    "box": ConvexHull.box([0.0, 0.0, 0.0], [0.06, 0.04, 0.03], [0.1, 0.2, 0.3]),
    "capsule": RoundedHull.capsule([-0.02, 0.0, 0.0], [0.02, 0.01, 0.0], 0.015),
    "prism": ConvexHull.cylinder([0.0, 0.0, 0.0], 0.0156, 0.03, 12),
}


def _points(n: int, seed: int) -> np.ndarray:
    return CAN.position + np.random.default_rng(seed).normal(size=(n, 3)) * 0.12


def _closed_form(cyl: CylinderHull, x: np.ndarray) -> np.ndarray:
    """The signed distance of points to the cylinder from its radial and axial gaps."""
    z = cyl.local(x)
    dr = np.hypot(z[:, 0], z[:, 1]) - cyl.radius
    dz = np.abs(z[:, 2]) - cyl.half_height
    outside = np.hypot(np.maximum(dr, 0.0), np.maximum(dz, 0.0))
    return np.where((dr <= 0) & (dz <= 0), np.maximum(dr, dz), outside)


def test_a_ball_robot_matches_the_closed_form() -> None:
    ball = RoundedHull.sphere([0.0, 0.0, 0.0], 0.02)
    t = solid_terms(ball, CAN)
    on_axis = CAN.position + CAN.axis * np.linspace(-0.2, 0.2, 51)[:, None]  # ρ = 0
    x = np.vstack([_points(400, 1), on_axis])
    sd, normal = t.evaluate(x)
    ref = _closed_form(CAN, x) - 0.02
    assert (sd < 0).sum() > 50 and (sd > 0).sum() > 50
    assert np.abs(sd - ref).max() < 1e-14
    np.testing.assert_allclose(np.einsum("bd,bd->b", x, normal) - t.support(normal), sd,
                               atol=1e-14)  # fmt: skip
    np.testing.assert_array_equal(CAN.contains(x), _closed_form(CAN, x) <= 0)


@pytest.mark.parametrize("name", ["box", "capsule"])
def test_terms_match_the_independent_reference_inside_and_outside(name: str) -> None:
    t = solid_terms(ROBOTS[name], CAN)
    x = _points(16, 3)
    sd, normal = t.evaluate(x)
    assert (sd < 0).sum() >= 4 and (sd > 0).sum() >= 4
    ref = reference(t.support, x)
    assert np.all(sd >= ref - 1e-14)
    assert np.abs(sd - ref).max() < 1e-10
    x2 = _points(400, 4)
    assert np.all(t.evaluate(x2)[0] >= dense_lower_bound(t.support, x2) - 1e-14)
    np.testing.assert_allclose(np.linalg.norm(normal, axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize("name", ["box", "prism", "capsule"])
def test_terms_match_coal(name: str) -> None:
    x = _points(60, 5)
    sd, _ = solid_terms(ROBOTS[name], CAN).evaluate(x)
    got = coal_distances(ROBOTS[name], CAN, x)
    out, ins = sd > 1e-3, sd < -1e-3
    assert out.sum() > 15 and ins.sum() > 10
    assert np.abs(got - sd)[out].max() < 1e-6
    assert np.abs(got - sd)[ins].max() < 1e-5


def _scene(robot: str = "box = { center = [0.0, 0.0, 0.0], size = [0.06, 0.04, 0.03] }",
           can: str = "radius = 0.08, height = 0.3, axis = [0, 1, 1]") -> str:  # fmt: skip
    return f"""
dimension = 3
goal = [0.9, 0.1, 0.1]
lower = [0.0, 0.0, 0.0]
upper = [1.0, 1.0, 1.0]
velocity_limit = 0.5
safety_distance = 0.02
[robot]
{robot}
[[obstacles]]
name = "prism"
cylinder = {{ center = [0.2, 0.2, 0.2], radius = 0.05, height = 0.1, sides = 8 }}
[[obstacles]]
name = "can"
exact_cylinder = {{ center = [0.4, 0.7, 0.4], {can} }}
"""


def test_scene_keys_kernels_and_displacements() -> None:
    scene = parse_scene(_scene())
    prism, can = scene.obstacles[0].hull, scene.obstacles[1].hull
    assert type(prism) is ConvexHull and len(prism.vertices) == 16  # `cylinder`: the prism
    assert isinstance(can, CylinderHull)
    np.testing.assert_allclose(can.axis, [0.0, 2**-0.5, 2**-0.5], atol=1e-15)
    x = np.random.default_rng(6).uniform(0, 1, (200, 3))
    a, _ = scene.clearance(x)
    np.testing.assert_array_equal(a[:, 1], solid_terms(scene.robot, can).evaluate(x)[0])
    assert scene.clearance.ellipse_terms[0] is None  # the prism keeps the polytope path
    poly = TranslationalClearance(scene.robot, [prism])(x)
    np.testing.assert_array_equal(a[:, 0], poly[0][:, 0])
    for p, row in zip(x[:10], a[:10], strict=True):
        c = signed_distance_exact(scene.robot.at(p), can)
        assert abs(c.distance - row[1]) < 1e-15
        assert can.contains(c.point_b[None], margin=1e-12)[0]
    kernel = TranslationalClearance(scene.robot, [o.hull for o in scene.obstacles])
    rot = np.stack([np.eye(3), rotation_matrix([0.4, -0.3, 0.8], 3)])
    trans = np.array([[0.01, 0.0, 0.0], [0.05, -0.3, 0.1]])
    kernel.set_displacements(rot, trans)
    moved = [o.hull.at(r @ o.hull.position + t, r @ o.hull.rotation)
             for o, r, t in zip(scene.obstacles, rot, trans, strict=True)]  # fmt: skip
    m, _ = kernel(x)
    f, _ = TranslationalClearance(scene.robot, moved)(x)
    assert np.abs(m - f).max() < 1e-14


BAD = [
    ("radius = 0.0, height = 0.3", "must be > 0"),
    ("radius = 0.08, height = -0.3", "must be > 0"),
    ("radius = nan, height = 0.3", "finite"),
    ("radius = 0.08, height = 0.3, axis = [0, 0, 0]", "not zero"),
    ("radius = 0.08, height = 0.3, axis = [0, nan, 1]", "finite"),
    ("radius = 0.08, height = 1e-5", "too thin"),
    ("radius = 0.08, height = 0.3, sides = 12", "sides"),
    ("height = 0.3", "missing"),
]


@pytest.mark.parametrize(("fields", "problem"), BAD, ids=[b[1] + str(i) for i, b in enumerate(BAD)])
def test_bad_cylinders_name_the_obstacle_and_the_problem(fields: str, problem: str) -> None:
    with pytest.raises(SceneError, match="obstacles\\[1\\]") as err:
        parse_scene(_scene(can=fields))
    assert problem in str(err.value)
    if "thin" in problem or "zero" in problem:
        assert "'can'" in str(err.value)


def test_a_cylinder_robot() -> None:
    robot = CylinderHull.of([0.0, 0.0, 0.004], 0.02, 0.04, [1.0, 0.0, 1.0]).as_robot()
    assert robot.contains(np.zeros((1, 3)))[0]
    rng = np.random.default_rng(7)
    for obstacle in (ConvexHull.box([0.5, 0.5, 0.5], [0.2, 0.1, 0.15], [0.2, 0.1, 0.0]),
                     RoundedHull.sphere([0.5, 0.5, 0.5], 0.08)):  # fmt: skip
        t = solid_terms(robot, obstacle)
        x = 0.5 + rng.normal(size=(40, 3)) * 0.1
        sd, _ = t.evaluate(x)
        assert (sd < 0).sum() > 5
        assert np.abs(sd[:8] - reference(t.support, x[:8])).max() < 1e-10
        assert np.abs(coal_distances(robot, obstacle, x) - sd)[sd > 1e-3].max() < 1e-6
    with pytest.raises(SceneError, match="no exact kernel"):
        parse_scene(_scene(robot="exact_cylinder = { center = [0, 0, 0], radius = 0.02, "
                                 "height = 0.04 }"))  # fmt: skip


def test_builder_round_trip() -> None:
    from lyapunov_policy.scene.builder import SceneBuilder
    from lyapunov_policy.scene.solids import EllipsoidHull

    builder = (
        SceneBuilder(3).limits([0, 0, 0], [1, 1, 1]).goal([0.9, 0.1, 0.1]).velocity_limit(0.5)
        .safety_distance(0.02).robot_box([0.06, 0.04, 0.03])
        .exact_cylinder_obstacle("can", [0.5, 0.5, 0.5], 0.1, 0.3, axis=[1.0, 0.0, 0.0])
        .ellipsoid_obstacle("egg", [0.3, 0.7, 0.5], [0.1, 0.05, 0.08], rpy=[0.1, 0.0, 0.2])
    )  # fmt: skip
    scene = builder.build()
    can, egg = scene.obstacles[0].hull, scene.obstacles[1].hull
    assert isinstance(can, CylinderHull) and isinstance(egg, EllipsoidHull)
    again = parse_scene(builder.to_toml())
    np.testing.assert_array_equal(again.obstacles[0].hull.axis, can.axis)
    np.testing.assert_array_equal(again.obstacles[1].hull.semi_axes, [0.1, 0.05, 0.08])


def test_the_example_scene() -> None:
    from pathlib import Path

    from lyapunov_policy.scene.scene import load_scene
    from lyapunov_policy.scene.solids import EllipsoidHull

    path = Path(__file__).parents[2] / "examples" / "scenes" / "solids.toml"
    scene = load_scene(str(path))
    kinds = [type(o.hull) for o in scene.obstacles]
    assert kinds == [EllipsoidHull, CylinderHull, ConvexHull]
    x = np.random.default_rng(9).uniform(0, 1, (50, 3))
    sd, _ = scene.clearance(x)
    for j in (0, 1):
        ref, _ = solid_terms(scene.robot, scene.obstacles[j].hull).evaluate(x)
        np.testing.assert_array_equal(sd[:, j], ref)
