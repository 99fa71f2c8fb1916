"""Exact 3D ellipsoids (scene/solids.py, scene/solid_terms.py): the terms against an
independent reference (support function, dense directions, Nelder–Mead) and coal, closed forms,
the kernels, displacements, the exact pair query, the scene key's checks, an ellipsoid robot,
the planner's support and the outline."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy import parse_scene
from lyapunov_policy.errors import GeometryError, SceneError
from lyapunov_policy.scene.clearance import TranslationalClearance
from lyapunov_policy.scene.distance import signed_distance_exact
from lyapunov_policy.scene.hull import ConvexHull, rotation_matrix
from lyapunov_policy.scene.shapes import RoundedHull
from lyapunov_policy.scene.solids import EllipsoidHull, point_terms, solid_terms
from tests.scene.solid_reference import coal_distances, dense_lower_bound, reference

EGG = EllipsoidHull.of([0.5, 0.4, 0.3], [0.2, 0.1, 0.05], [0.3, 0.2, 0.5], name="egg")
ROBOTS = {
    "box": ConvexHull.box([0.0, 0.0, 0.0], [0.06, 0.04, 0.03], [0.1, 0.2, 0.3]),
    "sphere": RoundedHull.sphere([0.0, 0.0, 0.0], 0.02),
    "capsule": RoundedHull.capsule([-0.02, 0.0, 0.0], [0.02, 0.01, 0.0], 0.015),
    "prism": ConvexHull.cylinder([0.0, 0.0, 0.0], 0.0156, 0.03, 12),
}


def _points(n: int, seed: int) -> np.ndarray:
    return EGG.position + np.random.default_rng(seed).normal(size=(n, 3)) * 0.1


def test_support_is_the_shapes_own() -> None:
    u = np.random.default_rng(0).normal(size=(50, 3))
    z = np.random.default_rng(1).normal(size=(20_000, 3))
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    surface = z @ EGG.matrix.T + EGG.position  # points of the ellipsoid's boundary
    assert np.all(EGG.support(u) >= (u @ surface.T).max(axis=1) - 1e-15)
    assert np.abs(EGG.support(u) - (u @ surface.T).max(axis=1)).max() < 2e-3
    t = solid_terms(ROBOTS["box"], EGG)
    corners = -ROBOTS["box"].world_vertices
    np.testing.assert_allclose(t.support(u), EGG.support(u) + (u @ corners.T).max(1), atol=1e-15)


@pytest.mark.parametrize("name", ["box", "sphere", "capsule"])
def test_terms_match_the_independent_reference_inside_and_outside(name: str) -> None:
    t = solid_terms(ROBOTS[name], EGG)
    x = _points(16, 2)
    sd, normal = t.evaluate(x)
    assert (sd < 0).sum() >= 4 and (sd > 0).sum() >= 4
    ref = reference(t.support, x)
    # The reference is a lower bound that its polish brings within ~1e-12 of the maximum.
    assert np.all(sd >= ref - 1e-14)
    assert np.abs(sd - ref).max() < 1e-10
    x2 = _points(400, 3)
    assert np.all(t.evaluate(x2)[0] >= dense_lower_bound(t.support, x2) - 1e-14)
    # The normal attains the maximum, and is the gradient of sd where it is smooth.
    np.testing.assert_allclose(np.linalg.norm(normal, axis=1), 1.0, atol=1e-12)
    phi = np.einsum("bd,bd->b", x, normal) - t.support(normal)
    np.testing.assert_allclose(phi, sd, atol=1e-14)
    h = 1e-6
    grad = np.stack([(t.evaluate(x + h * e)[0] - t.evaluate(x - h * e)[0]) / (2 * h)
                     for e in np.eye(3)], axis=1)  # fmt: skip
    far = np.abs(sd) > 0.005
    assert np.abs(normal[far] - grad[far]).max() < 1e-5


@pytest.mark.parametrize("name", ["box", "sphere", "prism"])
def test_terms_match_coal(name: str) -> None:
    x = _points(60, 4)
    sd, _ = solid_terms(ROBOTS[name], EGG).evaluate(x)
    got = coal_distances(ROBOTS[name], EGG, x)
    out, ins = sd > 1e-3, sd < -1e-3
    assert out.sum() > 15 and ins.sum() > 10
    # coal's GJK on its Ellipsoid stops near 1e-7 m here, its EPA near 1e-6 m.
    assert np.abs(got - sd)[out].max() < 1e-6
    assert np.abs(got - sd)[ins].max() < 1e-5


def test_closed_forms() -> None:
    ball = RoundedHull.sphere([0.0, 0.0, 0.0], 0.01)
    e = EllipsoidHull.of([0.1, 0.2, 0.3], [0.3, 0.2, 0.1])
    t = solid_terms(ball, e)
    c = np.array([0.1, 0.2, 0.3])
    # On the axes: |x − c| − a − r outside; inside, the short axis' tips nearest the centre.
    x = c + np.array([[0.7, 0, 0], [0, -0.5, 0], [0, 0, 0.25], [0, 0, 0.02], [0.29, 0, 0]])
    sd, n = t.evaluate(x)
    np.testing.assert_allclose(sd, [0.4 - 0.01, 0.3 - 0.01, 0.15 - 0.01, -0.08 - 0.01,
                                    -0.01 - 0.01], atol=1e-14)  # fmt: skip
    np.testing.assert_allclose(n[:4], [[1, 0, 0], [0, -1, 0], [0, 0, 1], [0, 0, 1]], atol=1e-9)
    # A ball given as an ellipsoid equals the exact sphere kernel.
    round_e = EllipsoidHull.of([0.5, 0.5, 0.5], [0.2, 0.2, 0.2], [0.4, 0.1, 0.2])
    box = ROBOTS["box"]
    x = np.random.default_rng(5).uniform(0, 1, (300, 3))
    a, na = solid_terms(box, round_e).evaluate(x)
    b, nb = TranslationalClearance(box, [RoundedHull.sphere([0.5, 0.5, 0.5], 0.2)])(x)
    assert np.abs(a - b[:, 0]).max() < 1e-13
    assert np.abs(na - nb[:, 0])[np.abs(a) > 1e-3].max() < 1e-8


def _scene(robot: str = "box = { center = [0.0, 0.0, 0.0], size = [0.06, 0.04, 0.03] }",
           egg: str = "semi_axes = [0.2, 0.07, 0.1], rpy = [0.3, 0.2, 0.5]") -> str:  # fmt: skip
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
name = "block"
box = {{ center = [0.2, 0.2, 0.2], size = [0.1, 0.1, 0.1] }}
[[obstacles]]
name = "egg"
ellipsoid = {{ center = [0.6, 0.6, 0.5], {egg} }}
"""


def test_scene_kernels_exact_pairs_and_displacements() -> None:
    scene = parse_scene(_scene())
    hull = scene.obstacles[1].hull
    assert isinstance(hull, EllipsoidHull)
    x = np.random.default_rng(6).uniform(0, 1, (200, 3))
    a, _ = scene.fast_clearance(x)
    b, _ = scene.clearance(x)
    np.testing.assert_array_equal(a, b)
    ref, _ = solid_terms(scene.robot, hull).evaluate(x)
    np.testing.assert_array_equal(a[:, 1], ref)
    for p, row in zip(x[:10], a[:10], strict=True):
        c = signed_distance_exact(scene.robot.at(p), hull)
        assert abs(c.distance - row[1]) < 1e-15
        np.testing.assert_allclose(c.point_a - c.point_b, c.distance * c.normal, atol=1e-14)
        assert hull.contains(c.point_b[None], margin=1e-12)[0]
    kernel = TranslationalClearance(scene.robot, [o.hull for o in scene.obstacles])
    twin = kernel.copy()
    rot = np.stack([np.eye(3), rotation_matrix([0.4, -0.3, 0.8], 3)])
    trans = np.array([[0.01, 0.0, 0.0], [0.05, -0.3, 0.1]])
    kernel.set_displacements(rot, trans)
    moved = [o.hull.at(r @ o.hull.position + t, r @ o.hull.rotation)
             for o, r, t in zip(scene.obstacles, rot, trans, strict=True)]  # fmt: skip
    fresh = TranslationalClearance(scene.robot, moved)
    m, nm = kernel(x)
    f, nf = fresh(x)
    assert np.abs(m - f).max() < 1e-14 and np.abs(nm - nf).max() < 1e-10
    np.testing.assert_array_equal(twin(x)[0], a)
    terms = kernel.ellipse_terms[1]
    assert terms is not None
    np.testing.assert_allclose(terms.centre, rot[1] @ hull.position + trans[1], atol=1e-15)


BAD = [
    ("semi_axes = [0.0, 0.1, 0.1]", "must be > 0"),
    ("semi_axes = [-0.2, 0.1, 0.1]", "must be > 0"),
    ("semi_axes = [nan, 0.1, 0.1]", "finite"),
    ("semi_axes = [0.2, 1e-12, 0.1]", "too small for its coordinates"),
    ("semi_axes = [0.3, 1e-4, 0.1]", "too thin"),
    ("semi_axes = [0.3, 0.1]", "expected 3 numbers"),
    ("semi_axes = [0.2, 0.1, 0.1], rpy = [0, inf, 0]", "finite"),
    ("semi_axes = [0.2, 0.1, 0.1], tilt = 0.3", "tilt"),
]


@pytest.mark.parametrize(("fields", "problem"), BAD, ids=[b[1] + str(i) for i, b in enumerate(BAD)])
def test_bad_ellipsoids_name_the_obstacle_and_the_problem(fields: str, problem: str) -> None:
    with pytest.raises(SceneError, match="obstacles\\[1\\]") as err:
        parse_scene(_scene(egg=fields))
    assert problem in str(err.value)
    if "coordinates" in problem or "thin" in problem or "> 0" in problem:
        assert "'egg'" in str(err.value)


def test_refused_forms_and_python_checks() -> None:
    with pytest.raises(SceneError, match=r"ellipsoid\.center.*missing"):
        parse_scene(_scene().replace("center = [0.6, 0.6, 0.5], ", ""))
    planar = """
dimension = 2
goal = [0.9, 0.1]
lower = [0.0, 0.0]
upper = [1.0, 1.0]
velocity_limit = 0.5
safety_distance = 0.02
[robot]
circle = { center = [0.0, 0.0], radius = 0.02 }
[[obstacles]]
ellipsoid = { center = [0.5, 0.5], semi_axes = [0.1, 0.1] }
"""
    with pytest.raises(SceneError, match="'ellipsoid' is a 3D shape"):
        parse_scene(planar)
    solid_robot = "ellipsoid = { center = [0.0, 0.0, 0.0], semi_axes = [0.03, 0.02, 0.02] }"
    with pytest.raises(SceneError, match=r"obstacles\[1\].*'egg'.*no exact kernel"):
        parse_scene(_scene(robot=solid_robot))
    with pytest.raises(GeometryError, match="no exact kernel"):
        solid_terms(EGG.as_robot(), EGG)
    with pytest.raises(GeometryError, match=r"'x'.*3 entries"):
        EllipsoidHull.of([0, 0, 0], [0.1, 0.2], name="x")


def test_an_ellipsoid_robot() -> None:
    robot = EllipsoidHull.of([0.005, 0.0, 0.002], [0.04, 0.02, 0.03], [0.1, 0.2, 0.3]).as_robot()
    assert robot.contains(np.zeros((1, 3)))[0]
    np.testing.assert_allclose(robot.at([1.0, 2.0, 3.0]).world_centre, [1.005, 2.0, 3.002])
    rng = np.random.default_rng(7)
    for obstacle in (ConvexHull.box([0.5, 0.5, 0.5], [0.2, 0.1, 0.15], [0.2, 0.1, 0.0]),
                     RoundedHull.capsule([0.4, 0.5, 0.5], [0.6, 0.55, 0.45], 0.05)):  # fmt: skip
        t = solid_terms(robot, obstacle)
        x = 0.5 + rng.normal(size=(40, 3)) * 0.1
        sd, _ = t.evaluate(x)
        assert (sd < 0).sum() > 5
        ref = reference(t.support, x[:8])
        assert np.abs(sd[:8] - ref).max() < 1e-10
        got = coal_distances(robot, obstacle, x)
        assert np.abs(got - sd)[sd > 1e-3].max() < 1e-6
    text = _scene(robot="ellipsoid = { center = [0.0, 0.0, 0.0], semi_axes = [0.03, 0.02, 0.02] }")
    scene = parse_scene(text[: text.index('[[obstacles]]\nname = "egg"')])
    assert isinstance(scene.robot, EllipsoidHull)
    assert scene.clearance.ellipse_terms[0] is not None  # every column exact


def test_planner_support_and_outline() -> None:
    from lyapunov_policy.demos.planner import Planner
    from lyapunov_policy.demos.problem import trajopt_settings

    scene = parse_scene(_scene())
    planner = Planner(scene, trajopt_settings(graph_step=0.1))
    path = np.array([[0.1, 0.9, 0.1], [0.5, 0.9, 0.9], [0.9, 0.5, 0.5], [0.9, 0.1, 0.1]])
    a, b = planner._hyperplane_guess(path)
    t = scene.clearance.ellipse_terms[1]
    assert t is not None
    # b is C's support along a: every boundary point of C lies in a·y <= b, one touches it.
    for n in range(len(a)):
        pts = t.boundary(a[n, 1][None])
        assert abs(float(pts[0] @ a[n, 1]) - b[n, 1]) < 1e-7
    dense = np.random.default_rng(8).normal(size=(2000, 3))
    dense /= np.linalg.norm(dense, axis=1, keepdims=True)
    assert np.all(t.boundary(dense) @ a[:, 1].T <= b[:, 1][None] + 1e-7)
    # The outline circumscribes the ellipsoid; contains() is the exact quadric.
    surface = dense @ EGG.matrix.T + EGG.position
    assert ConvexHull(EGG.world_vertices).contains(surface, margin=1e-12).all()
    p = EGG.position + np.random.default_rng(9).normal(size=(3000, 3)) * 0.1
    q = ((p - EGG.position) @ EGG.rotation) / EGG.semi_axes
    np.testing.assert_array_equal(EGG.contains(p), (q * q).sum(1) <= 1.0)
    sd, _ = point_terms(EGG).evaluate(p)
    np.testing.assert_array_equal(EGG.contains(p, margin=0.01), sd <= 0.01)
    assert np.abs(sd - solid_terms(RoundedHull.sphere([0, 0, 0], 1e-3), EGG).evaluate(p)[0]
                  - 1e-3).max() < 1e-15  # fmt: skip
