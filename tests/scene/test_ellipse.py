"""Exact ellipses (scene/ellipse.py): the batched terms against coal and an independent dense
boundary, closed forms, the kernels (both, the B = 1 twin, displacements, copy), the scene
key's checks and the outline."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lyapunov_policy import parse_scene
from lyapunov_policy.errors import SceneError
from lyapunov_policy.scene.builder import SceneBuilder
from lyapunov_policy.scene.clearance import PlanarClearance, TranslationalClearance
from lyapunov_policy.scene.distance import signed_distance, signed_distance_exact
from lyapunov_policy.scene.ellipse import EllipseHull, ellipse_terms
from lyapunov_policy.scene.hull import ConvexHull, rotation_matrix
from lyapunov_policy.scene.shapes import RoundedHull, core_of, radius_of

ROBOTS = {
    "box": ConvexHull.box([0.0, 0.0], [0.06, 0.04], angle=0.3),
    "circle": RoundedHull.circle([0.0, 0.0], 0.03),
    "capsule": RoundedHull.capsule([-0.02, 0.0], [0.02, 0.01], 0.02),
}
ELLIPSES = {
    "plain": EllipseHull.ellipse([0.5, 0.4], [0.2, 0.05], 0.6, name="plain"),
    "thin": EllipseHull.ellipse([0.5, 0.4], [0.3, 0.006], -0.2, name="thin"),
}


def _dense_reference(robot: ConvexHull, ell: EllipseHull, x: np.ndarray, n: int = 100_000):
    """|sd| from the polyline through n support points of C (chord error ≤ ρ·(2π/n)²/8 ≈ 7e-9
    m for the thin ellipse, ρ = a²/b = 15 m)."""
    th = np.arange(n) * (2 * np.pi / n)
    u = np.stack([np.cos(th), np.sin(th)], 1)
    pts = -(core_of(robot) @ robot.rotation.T)
    w = u @ ell.matrix
    b = ell.position + (w / np.linalg.norm(w, axis=1, keepdims=True)) @ ell.matrix.T
    b = b + pts[np.argmax(u @ pts.T, axis=1)] + radius_of(robot) * u
    e = np.roll(b, -1, axis=0) - b
    ee = (e * e).sum(1)
    out = []
    for p in x:
        t = np.clip(((p - b) * e).sum(1) / ee, 0, 1)
        out.append(np.sqrt(((p - b - t[:, None] * e) ** 2).sum(1).min()))
    return np.array(out)


def _points(ell: EllipseHull, rng: np.random.Generator) -> np.ndarray:
    far = rng.uniform(0.05, 0.95, (30, 2))
    near = ell.position + rng.normal(size=(40, 2)) * 0.05
    edge = ell.boundary(40) + rng.normal(size=(40, 2)) * 0.01
    return np.vstack([far, near, edge])


COMBOS = [("box", "thin"), ("capsule", "plain")]


@pytest.mark.parametrize(("rname", "ell"), COMBOS, ids=["-".join(c) for c in COMBOS])
def test_terms_match_an_independent_dense_boundary_inside_and_outside(rname: str, ell: str) -> None:
    robot, e = ROBOTS[rname], ELLIPSES[ell]
    x = _points(e, np.random.default_rng(3))
    terms = ellipse_terms(robot, e)
    sd, normal = terms.evaluate(x)
    ref = _dense_reference(robot, e, x)
    assert (sd < 0).sum() > 20 and (sd > 0).sum() > 20
    assert np.abs(np.abs(sd) - ref).max() < 1e-8
    # The normal is the gradient of sd (central differences, error ~1e-10 where sd is smooth).
    np.testing.assert_allclose(np.linalg.norm(normal, axis=1), 1.0, atol=1e-12)
    h = 1e-6
    grad = np.stack([(terms.evaluate(x + h * ek)[0] - terms.evaluate(x - h * ek)[0]) / (2 * h)
                     for ek in np.eye(2)], axis=1)  # fmt: skip
    far = sd > 0.005
    assert np.abs(normal[far] - grad[far]).max() < 1e-6


@pytest.mark.parametrize("rname", ROBOTS, ids=list(ROBOTS))
def test_terms_match_coal_outside(rname: str) -> None:
    import coal

    robot, e = ROBOTS[rname], ELLIPSES["plain"]
    x = _points(e, np.random.default_rng(4))
    sd, normal = ellipse_terms(robot, e).evaluate(x)
    req = coal.DistanceRequest()
    req.gjk_tolerance = 1e-12
    req.gjk_max_iterations = 1000
    res = coal.DistanceResult()
    errs, nerrs = [], []
    for p, s, n in zip(x, sd, normal, strict=True):
        if s < 1e-3:
            continue
        res.clear()
        placed = robot.at(p)
        d = coal.distance(placed.coal_geometry(), placed.coal_transform(), e.coal_geometry(),
                          e.coal_transform(), req, res)  # fmt: skip
        errs.append(abs(d - s))
        nerrs.append(np.abs(-res.normal[:2] - n).max())
    assert len(errs) > 25
    assert max(errs) < 1e-9
    assert max(nerrs) < 1e-4  # coal's normal at its tolerance (the dense check pins 1e-6)
    # Inside, coal's EPA on the smooth ellipsoid stops near 1e-5 m.
    inside = x[sd < -1e-3][:20]
    got = [signed_distance(robot.at(p), e).distance for p in inside]
    np.testing.assert_allclose(got, sd[sd < -1e-3][:20], atol=1e-4)


def test_closed_forms() -> None:
    e = EllipseHull.ellipse([0.2, -0.1], [0.3, 0.1], 0.0)
    point = ConvexHull(np.array([[-1e-4, -1e-4], [1e-4, -1e-4], [0.0, 1e-4]]))
    t = ellipse_terms(RoundedHull.circle([0.0, 0.0], 0.02), e)
    # On the major axis: |x − c| − a − r, normal along the axis (outside and inside).
    # (inside, the tip is nearest beyond a − b²/a ≈ 0.267 from the centre)
    x = np.array([[0.2 + 0.7, -0.1], [0.2 - 0.45, -0.1], [0.2 + 0.28, -0.1]])
    sd, n = t.evaluate(x)
    np.testing.assert_allclose(sd, [0.7 - 0.32, 0.45 - 0.32, 0.28 - 0.32], atol=1e-14)
    np.testing.assert_allclose(n, [[1, 0], [-1, 0], [1, 0]], atol=1e-9)
    # A circle given as an ellipse equals the exact circle kernel.
    circ = EllipseHull.ellipse([0.5, 0.5], [0.2, 0.2], 0.4)
    x = np.random.default_rng(0).uniform(0, 1, (300, 2))
    sd, n = ellipse_terms(point, circ).evaluate(x)
    ref, ref_n = TranslationalClearance(point, [RoundedHull.circle([0.5, 0.5], 0.2)])(x)
    ref_sd = ref[:, 0] - 0.0  # the point robot's triangle is tiny; compare to its kernel
    exact = TranslationalClearance(point, [ConvexHull(circ.world_vertices)])  # outline
    assert np.all(sd >= exact(x)[0][:, 0] - 1e-15)  # the outline contains the ellipse
    assert np.abs(sd - ref_sd).max() < 1e-13
    assert np.abs(n - ref_n[:, 0]).max() < 1e-9


def _egg_scene(robot: str = "box = { center = [0.0, 0.0], size = [0.06, 0.04] }") -> str:
    return f"""
dimension = 2
goal = [0.9, 0.1]
lower = [0.0, 0.0]
upper = [1.0, 1.0]
velocity_limit = 0.5
safety_distance = 0.02
[robot]
{robot}
[[obstacles]]
name = "block"
box = {{ center = [0.2, 0.2], size = [0.1, 0.1] }}
[[obstacles]]
name = "egg"
ellipse = {{ center = [0.6, 0.6], semi_axes = [0.2, 0.07], angle = 0.5 }}
"""


def test_kernels_agree_and_the_single_state_twin() -> None:
    scene = parse_scene(_egg_scene())
    x = np.random.default_rng(1).uniform(0, 1, (400, 2))
    fast, general = scene.fast_clearance, scene.clearance
    assert isinstance(fast, PlanarClearance)
    a, na = fast(x)
    b, nb = general(x)
    assert np.abs(a - b).max() < 1e-14 and np.abs(na - nb).max() < 1e-12
    ref, _ = ellipse_terms(scene.robot, scene.obstacles[1].hull).evaluate(x)
    np.testing.assert_array_equal(a[:, 1], ref)
    for p, row, nrow in zip(x[:20], a[:20], na[:20], strict=True):
        one = fast.components_one(float(p[0]), float(p[1]))
        assert abs(one[1][0] - row[1]) < 1e-15 and abs(one[0][0] - row[0]) < 1e-15
        np.testing.assert_allclose(one[1][1:], nrow[1], atol=1e-15)


@pytest.mark.parametrize("kind", [PlanarClearance, TranslationalClearance])
def test_displacements_move_and_rotate_the_ellipse(kind: type) -> None:
    scene = parse_scene(_egg_scene())
    kernel = kind(scene.robot, [o.hull for o in scene.obstacles])
    rot = np.stack([np.eye(2), rotation_matrix([0.8], 2)])
    trans = np.array([[0.01, 0.0], [0.05, -0.3]])
    twin = kernel.copy()
    kernel.set_displacements(rot, trans)
    moved = [o.hull.at(r @ o.hull.position + t, r @ o.hull.rotation)
             for o, r, t in zip(scene.obstacles, rot, trans, strict=True)]  # fmt: skip
    fresh = kind(scene.robot, moved)
    x = np.random.default_rng(2).uniform(0, 1, (300, 2))
    a, na = kernel(x)
    b, nb = fresh(x)
    assert np.abs(a - b).max() < 1e-14 and np.abs(na - nb).max() < 1e-12
    # Σ → R Σ Rᵀ, the centre moved.
    e0, e1 = scene.obstacles[1].hull, kernel.ellipse_terms[1]
    assert e1 is not None
    sigma0 = e0.matrix @ e0.matrix.T
    np.testing.assert_allclose(e1.matrix @ e1.matrix.T, rot[1] @ sigma0 @ rot[1].T, atol=1e-15)
    np.testing.assert_allclose(e1.centre, rot[1] @ e0.position + trans[1], atol=1e-15)
    # The copy kept the scene-file pose, and a copy of the moved kernel stays moved.
    home = kind(scene.robot, [o.hull for o in scene.obstacles])(x)[0]
    np.testing.assert_array_equal(twin(x)[0], home)
    np.testing.assert_array_equal(kernel.copy()(x)[0], a)
    kernel.set_displacements(np.stack([np.eye(2)] * 2), np.zeros((2, 2)))
    np.testing.assert_allclose(kernel(x)[0], home, atol=1e-15, rtol=0)  # the merge rounds


BAD = [
    ("semi_axes = [0.0, 0.1]", "must be > 0"),
    ("semi_axes = [-0.2, 0.1]", "must be > 0"),
    ("semi_axes = [nan, 0.1]", "finite"),
    ("semi_axes = [0.2, 1e-12]", "too small for its coordinates"),
    ("semi_axes = [0.3, 1e-4]", "too thin"),
    ("semi_axes = [0.3]", "expected 2 numbers"),
    ("semi_axes = [0.2, 0.1], angle = inf", "finite"),
    ("semi_axes = [0.2, 0.1], tilt = 0.3", "tilt"),
]


@pytest.mark.parametrize(("fields", "problem"), BAD, ids=[b[1] + str(i) for i, b in enumerate(BAD)])
def test_bad_ellipses_name_the_obstacle_and_the_problem(fields: str, problem: str) -> None:
    text = _egg_scene().replace("semi_axes = [0.2, 0.07], angle = 0.5", fields)
    with pytest.raises(SceneError, match="obstacles\\[1\\]") as err:
        parse_scene(text)
    assert problem in str(err.value)
    if "coordinates" in problem or "thin" in problem or "> 0" in problem:
        assert "'egg'" in str(err.value)


def test_refused_forms() -> None:
    with pytest.raises(SceneError, match=r"ellipse\.center.*missing"):
        parse_scene(_egg_scene().replace("center = [0.6, 0.6], ", ""))
    # An ellipse robot is exact now (tests/scene/test_ellipse_robot.py); it must hold its
    # reference point, the origin.
    robot = "ellipse = { center = [0.5, 0.0], semi_axes = [0.03, 0.02] }"
    with pytest.raises(SceneError, match="reference point"):
        parse_scene(_egg_scene(robot))
    three = """
dimension = 3
goal = [0.9, 0.1, 0.1]
lower = [0.0, 0.0, 0.0]
upper = [1.0, 1.0, 1.0]
velocity_limit = 0.5
safety_distance = 0.02
[robot]
sphere = { center = [0.0, 0.0, 0.0], radius = 0.02 }
[[obstacles]]
SHAPE
"""
    with pytest.raises(SceneError, match=r"ellipsoid\.semi_axes.*missing"):
        parse_scene(three.replace("SHAPE", "ellipsoid = { center = [0.5, 0.5, 0.5] }"))
    with pytest.raises(SceneError, match="ellipses are 2D"):
        parse_scene(three.replace("SHAPE", "ellipse = { center = [0.5, 0.5, 0.5] }"))


def test_outline_contains_the_ellipse_and_contains_is_exact() -> None:
    e = ELLIPSES["plain"]
    poly = ConvexHull(e.world_vertices)
    assert poly.contains(e.boundary(1000), margin=1e-15).all()
    excess = TranslationalClearance(ConvexHull(np.array([[-1e-6, -1e-6], [1e-6, -1e-6],
                                                          [0.0, 1e-6]])), [poly])  # fmt: skip
    # The outline lies within 1/cos(π/64) − 1 of the semi-major axis of the ellipse.
    assert -excess(e.world_vertices)[0].min() < 0.2 * (1 / math.cos(math.pi / 64) - 1) + 1e-5
    pts = np.random.default_rng(5).uniform(0.2, 0.8, (2000, 2))
    z = ((pts - e.position) @ e.rotation) / e.semi_axes
    np.testing.assert_array_equal(e.contains(pts), (z * z).sum(1) <= 1.0)
    sd, _ = ellipse_terms(ConvexHull(np.array([[-1e-9, -1e-9], [1e-9, -1e-9], [0, 1e-9]])),
                          e).evaluate(pts)  # fmt: skip
    np.testing.assert_array_equal(e.contains(pts, margin=0.01), sd <= 0.01)


def test_exact_fallback_and_builder() -> None:
    tiny = EllipseHull.ellipse([0.5, 0.5], [0.002, 0.001], 0.3, name="tiny")
    assert not tiny.coal_reliable
    robot = ROBOTS["box"]
    for p in ([0.45, 0.5], [0.5, 0.5], [0.52, 0.49]):
        c = signed_distance(robot.at(p), tiny)
        ref, n = ellipse_terms(robot, tiny).evaluate(np.array([p]))
        assert abs(c.distance - ref[0]) < 1e-15
        np.testing.assert_allclose(c.point_a - c.point_b, c.distance * n[0], atol=1e-15)
        assert tiny.contains(c.point_b[None], margin=1e-12)[0]
    swapped = signed_distance_exact(tiny, robot.at([0.45, 0.5]))
    assert abs(swapped.distance - signed_distance(robot.at([0.45, 0.5]), tiny).distance) < 1e-15
    builder = (
        SceneBuilder(2).limits([0, 0], [1, 1]).goal([0.9, 0.1]).velocity_limit(0.5)
        .safety_distance(0.02).robot_box([0.06, 0.04])
        .ellipse_obstacle("egg", [0.5, 0.5], [0.2, 0.06], angle=0.4)
    )  # fmt: skip
    scene = builder.build()
    hull = scene.obstacles[0].hull
    assert isinstance(hull, EllipseHull)
    np.testing.assert_array_equal(hull.semi_axes, [0.2, 0.06])
    assert parse_scene(builder.to_toml()).obstacles[0].hull.semi_axes.tolist() == [0.2, 0.06]


def test_compiled_terms_equal_the_numpy_twin() -> None:
    rng = np.random.default_rng(7)
    for robot in ROBOTS.values():
        for e in ELLIPSES.values():
            t = ellipse_terms(robot, e)
            x = np.vstack(
                [rng.uniform(0, 1, (200, 2)), e.position + rng.normal(size=(200, 2)) * 0.05]
            )
            a, na = t.evaluate(x)
            b, nb = t.evaluate_numpy(x)
            # Equal maxima to rounding; the maximiser of a flat maximum only to ~√ε.
            assert np.abs(a - b).max() < 1e-15
            assert np.abs(na - nb).max() < 1e-8
