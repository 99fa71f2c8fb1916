"""An exact 2D ellipse robot hull (scene/ellipse.py): its terms against every obstacle shape,
checked against an independent dense boundary of C = O ⊕ (−R) and against coal; the scene key,
both kernels, the B = 1 twin, the exact pair query, the planner's support and the drawing."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy import parse_scene
from lyapunov_policy.errors import SceneError
from lyapunov_policy.scene.clearance import PlanarClearance
from lyapunov_policy.scene.distance import signed_distance_exact
from lyapunov_policy.scene.ellipse import EllipseHull, ellipse_terms
from lyapunov_policy.scene.hull import ConvexHull
from lyapunov_policy.scene.shapes import RoundedHull

ROBOT = EllipseHull.robot_ellipse([0.006, -0.004], [0.04, 0.015], 0.3)
OBSTACLES = {
    "box": ConvexHull.box([0.5, 0.45], [0.2, 0.1], 0.4, name="box"),
    "circle": RoundedHull.circle([0.35, 0.6], 0.1, name="circle"),
    "capsule": RoundedHull.capsule([0.2, 0.2], [0.45, 0.28], 0.03, name="capsule"),
    "ellipse": EllipseHull.ellipse([0.6, 0.3], [0.15, 0.02], 0.7, name="ellipse"),
}


def _dense_boundary(robot: EllipseHull, obstacle: ConvexHull, n: int = 100_000) -> np.ndarray:
    """(n, 2) support points of C = O ⊕ (−R) over n directions: s_O(u) − s_R(−u)."""
    th = np.arange(n) * (2 * np.pi / n)
    u = np.stack([np.cos(th), np.sin(th)], 1)
    w = -u @ robot.matrix
    s_r = robot.rotation @ robot.offset + (w / np.linalg.norm(w, axis=1, keepdims=True)) @ (
        robot.matrix.T
    )
    if isinstance(obstacle, EllipseHull):
        wo = u @ obstacle.matrix
        s_o = obstacle.world_centre + (wo / np.linalg.norm(wo, axis=1, keepdims=True)) @ (
            obstacle.matrix.T
        )
    elif isinstance(obstacle, RoundedHull):
        core = obstacle.world_core
        s_o = core[np.argmax(u @ core.T, axis=1)] + obstacle.radius * u
    else:
        v = obstacle.world_vertices
        s_o = v[np.argmax(u @ v.T, axis=1)]
    return s_o - s_r


def _polyline_distance(b: np.ndarray, x: np.ndarray) -> np.ndarray:
    e = np.roll(b, -1, axis=0) - b
    ee = np.maximum((e * e).sum(1), 1e-300)
    out = []
    for p in x:
        t = np.clip(((p - b) * e).sum(1) / ee, 0, 1)
        out.append(np.sqrt(((p - b - t[:, None] * e) ** 2).sum(1).min()))
    return np.array(out)


def _points(obstacle: ConvexHull, rng: np.random.Generator) -> np.ndarray:
    c = obstacle.world_vertices.mean(axis=0)
    far = rng.uniform(0.05, 0.95, (25, 2))
    near = c + rng.normal(size=(40, 2)) * 0.06
    return np.vstack([far, near])


@pytest.mark.parametrize("name", OBSTACLES, ids=list(OBSTACLES))
def test_terms_match_a_dense_boundary_inside_and_outside(name: str) -> None:
    obstacle = OBSTACLES[name]
    x = _points(obstacle, np.random.default_rng(11))
    terms = ellipse_terms(ROBOT, obstacle)
    sd, normal = terms.evaluate(x)
    assert (sd < 0).sum() >= 8 and (sd > 0).sum() >= 20
    ref = _polyline_distance(_dense_boundary(ROBOT, obstacle), x)
    # Chord error of the dense polyline ≤ ρ (2π/n)²/8 ≈ 1e-9 m (ρ ≤ 0.15²/0.015 + 0.04²/0.015).
    assert np.abs(np.abs(sd) - ref).max() < 1e-8
    np.testing.assert_allclose(np.linalg.norm(normal, axis=1), 1.0, atol=1e-12)
    a, na = terms.evaluate_numpy(x)
    assert np.abs(a - sd).max() < 1e-15 and np.abs(na - normal).max() < 1e-8
    # The normal is the gradient of sd where it is smooth (central differences).
    h = 1e-6
    grad = np.stack([(terms.evaluate(x + h * ek)[0] - terms.evaluate(x - h * ek)[0]) / (2 * h)
                     for ek in np.eye(2)], axis=1)  # fmt: skip
    far = np.abs(sd) > 0.005
    assert np.abs(normal[far] - grad[far]).max() < 1e-5


@pytest.mark.parametrize("name", OBSTACLES, ids=list(OBSTACLES))
def test_terms_match_coal(name: str) -> None:
    import coal

    obstacle = OBSTACLES[name]
    x = _points(obstacle, np.random.default_rng(12))
    sd, _ = ellipse_terms(ROBOT, obstacle).evaluate(x)
    req = coal.DistanceRequest()
    req.gjk_tolerance = 1e-12
    req.gjk_max_iterations = 1000
    req.enable_signed_distance = True
    res = coal.DistanceResult()
    errs, inside = [], []
    for p, s in zip(x, sd, strict=True):
        res.clear()
        placed = ROBOT.at(p)
        geoms = (placed.coal_geometry(), placed.coal_transform(), obstacle.coal_geometry())
        d = coal.distance(*geoms, obstacle.coal_transform(), req, res)
        (errs if s > 1e-3 else inside).append(abs(d - s))
    assert len(errs) > 15 and max(errs) < 1e-9
    assert max(inside) < 1e-4  # coal's EPA on its smooth ellipsoids stops near 1e-5 m


def test_the_offset_centre_is_a_translation() -> None:
    centred = EllipseHull.robot_ellipse([0.0, 0.0], [0.04, 0.015], 0.3)
    x = np.random.default_rng(13).uniform(0, 1, (50, 2))
    for obstacle in OBSTACLES.values():
        a, _ = ellipse_terms(ROBOT, obstacle).evaluate(x)
        b, _ = ellipse_terms(centred, obstacle).evaluate(x + np.array([0.006, -0.004]))
        assert np.abs(a - b).max() < 1e-14
    assert ROBOT.contains(np.zeros((1, 2)))[0]
    np.testing.assert_allclose(ROBOT.world_centre, [0.006, -0.004], atol=1e-17)
    np.testing.assert_allclose(ROBOT.at([1.0, 2.0]).boundary(8).mean(0), [1.006, 1.996])


def _scene(robot: str) -> str:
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
[[obstacles]]
name = "disc"
circle = {{ center = [0.3, 0.7], radius = 0.1 }}
"""


ROBOT_KEY = "ellipse = { center = [0.005, 0.0], semi_axes = [0.04, 0.02], angle = 0.3 }"


def test_scene_kernels_twin_and_exact_pairs() -> None:
    scene = parse_scene(_scene(ROBOT_KEY))
    assert isinstance(scene.robot, EllipseHull)
    fast, general = scene.fast_clearance, scene.clearance
    assert isinstance(fast, PlanarClearance)
    x = np.random.default_rng(14).uniform(0, 1, (200, 2))
    a, na = fast(x)
    b, nb = general(x)
    assert np.abs(a - b).max() < 1e-14 and np.abs(na - nb).max() < 1e-12
    for j, o in enumerate(scene.obstacles):
        ref, _ = ellipse_terms(scene.robot, o.hull).evaluate(x)
        np.testing.assert_array_equal(a[:, j], ref)
    for p, row in zip(x[:10], a[:10], strict=True):
        one = fast.components_one(float(p[0]), float(p[1]))
        assert max(abs(one[j][0] - row[j]) for j in range(3)) < 1e-15
        for j, o in enumerate(scene.obstacles):
            c = signed_distance_exact(scene.robot.at(p), o.hull)
            assert abs(c.distance - row[j]) < 1e-14
            np.testing.assert_allclose(c.point_a - c.point_b, c.distance * c.normal, atol=1e-14)
    # Every column is exact: the terms' boundary of C lies on sd = 0.
    for t in general.ellipse_terms:
        assert t is not None
        assert np.abs(t.evaluate(t.boundary(64))[0]).max() < 1e-12


def test_planner_support_and_drawing() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lyapunov_policy.demos.planner import Planner
    from lyapunov_policy.plotting.scene import draw_cspace

    scene = parse_scene(_scene(ROBOT_KEY))
    planner = Planner(scene)
    path = np.array([[0.1, 0.9], [0.5, 0.9], [0.9, 0.5], [0.9, 0.1]])
    a, b = planner._hyperplane_guess(path)
    # Each half-space a·y <= b holds C_j: b is C_j's support, so sd at the boundary is zero.
    for j, t in enumerate(scene.clearance.ellipse_terms):
        assert t is not None
        pts = t.boundary(512)
        assert np.all(pts @ a[:, j].T <= b[:, j] + 1e-7)
    fig, ax = plt.subplots()
    draw_cspace(ax, scene)
    assert len(ax.patches) == 3
    plt.close(fig)


@pytest.mark.parametrize(
    ("fields", "problem"),
    [
        ("semi_axes = [0.0, 0.02]", "must be > 0"),
        ("semi_axes = [nan, 0.02]", "finite"),
        ("semi_axes = [0.04]", "expected 2 numbers"),
    ],
)
def test_bad_ellipse_robots_name_the_robot(fields: str, problem: str) -> None:
    text = _scene(ROBOT_KEY.replace("semi_axes = [0.04, 0.02]", fields))
    with pytest.raises(SceneError, match="robot") as err:
        parse_scene(text)
    assert problem in str(err.value)
    far = "ellipse = { center = [0.5, 0.0], semi_axes = [0.04, 0.02] }"
    with pytest.raises(SceneError, match="reference point"):
        parse_scene(_scene(far))
