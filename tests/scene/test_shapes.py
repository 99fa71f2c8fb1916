"""Exact rounded shapes (circle, capsule, sphere): construction and validation, the exact
clearance kernels against coal's primitives (robot and obstacles rounded, degenerate cores
included), the scene-file keys and their errors, the compiled control step's radius hook."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy.errors import GeometryError, SceneError
from lyapunov_policy.scene.builder import SceneBuilder
from lyapunov_policy.scene.clearance import PlanarClearance, TranslationalClearance
from lyapunov_policy.scene.distance import signed_distance, signed_distances_coal
from lyapunov_policy.scene.hull import ConvexHull
from lyapunov_policy.scene.scene import parse_scene
from lyapunov_policy.scene.shapes import RoundedHull, outline

ROBOTS_2D = {
    "box": ConvexHull.box([0.0, 0.0], [0.06, 0.04], 0.3, name="robot"),
    "circle": RoundedHull.circle([0.0, 0.0], 0.03, "robot"),
    "capsule": RoundedHull.capsule([-0.02, 0.0], [0.02, 0.01], 0.02, "robot"),
}
OBSTACLES_2D = [
    RoundedHull.circle([0.5, 0.5], 0.1, "disc"),
    RoundedHull.capsule([0.2, 0.2], [0.4, 0.1], 0.05, "pill"),
    RoundedHull.capsule([0.7, 0.7], [0.9, 0.7], 0.04, "bar"),  # parallel to nothing special
    ConvexHull.box([0.8, 0.3], [0.1, 0.2], 0.4, name="box"),
]
ROBOTS_3D = {
    "box": ConvexHull.box([0.0] * 3, [0.06, 0.04, 0.05], [0.1, 0.2, 0.3], name="robot"),
    "sphere": RoundedHull.sphere([0.0] * 3, 0.03, "robot"),
    "capsule": RoundedHull.capsule([-0.02, 0.0, 0.0], [0.02, 0.01, 0.01], 0.02, "robot"),
}
OBSTACLES_3D = [
    RoundedHull.sphere([0.5, 0.5, 0.5], 0.1, "ball"),
    RoundedHull.capsule([0.2, 0.2, 0.1], [0.4, 0.1, 0.5], 0.05, "pill"),
    ConvexHull.box([0.8, 0.3, 0.4], [0.1, 0.2, 0.3], [0.1, 0.4, 0.0], name="box"),
]


def test_rounded_hull_exact_membership_and_outline() -> None:
    c = RoundedHull.circle([0.5, 0.5], 0.1, "c")
    assert c.contains([[0.5, 0.6 - 1e-12], [0.5 + 0.0708, 0.5 + 0.0708]]).tolist() == [True, False]
    # The outline circumscribes the shape, within 1.2e-3 r of it; the boundary lies on it.
    assert np.all(np.linalg.norm(c.vertices - 0.5, axis=1) >= 0.1 - 1e-15)
    assert np.linalg.norm(c.vertices - 0.5, axis=1).max() <= 0.1 * 1.0013
    assert np.allclose(np.linalg.norm(outline(c) - 0.5, axis=1), 0.1, atol=1e-15)
    k = RoundedHull.capsule([0, 0], [1, 0], 0.2, "k")
    assert np.allclose(np.abs(k.boundary(400)[:, 1]).max(), 0.2)
    moved = k.at([1.0, 1.0])
    assert isinstance(moved, RoundedHull) and moved.contains([[1.5, 1.19]])[0]
    assert np.allclose(k.support([[0.0, 2.0]]), 0.4)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: RoundedHull.circle([0.5, 0.5], 0.0), "radius must be > 0"),
        (lambda: RoundedHull.circle([0.5, 0.5], -1.0), "radius must be > 0"),
        (lambda: RoundedHull.circle([0.5, np.nan], 0.1), "finite"),
        (lambda: RoundedHull.circle([0.5, 0.5, 0.5], 0.1), "2 entries"),
        (lambda: RoundedHull.sphere([0.5, 0.5], 0.1), "3 entries"),
        (lambda: RoundedHull.capsule([0, 0], [1, 0, 0], 0.1), "2 or 3 entries"),
        (lambda: RoundedHull.circle([1e3, 0.0], 1e-12), "too small"),
    ],
)
def test_rounded_hull_rejects_bad_input(make: object, match: str) -> None:
    with pytest.raises(GeometryError, match=match):
        make()  # type: ignore[operator]


@pytest.mark.parametrize("robot_kind", sorted(ROBOTS_2D))
def test_planar_kernels_match_coal_primitives(robot_kind: str) -> None:
    robot = ROBOTS_2D[robot_kind]
    x = np.random.default_rng(3).uniform(-0.1, 1.1, (150, 2))
    ref, ref_n = signed_distances_coal(robot, x, OBSTACLES_2D)
    for cls in (PlanarClearance, TranslationalClearance):
        sd, n = cls(robot, OBSTACLES_2D)(x)
        assert np.abs(sd - ref).max() < 1e-9  # coal's GJK on swept shapes: ~1e-11 m
        assert np.abs(n - ref_n).max() < 1e-6
        assert np.allclose(np.linalg.norm(n, axis=2), 1.0)
    k = PlanarClearance(robot, OBSTACLES_2D)
    one = np.array([[c[0] for c in k.components_one(*xi)] for xi in x[:40]])
    assert np.abs(one - k(x[:40])[0]).max() < 1e-15


@pytest.mark.parametrize("robot_kind", sorted(ROBOTS_3D))
def test_translational_kernel_matches_coal_in_3d(robot_kind: str) -> None:
    robot = ROBOTS_3D[robot_kind]
    x = np.random.default_rng(4).uniform(-0.1, 1.1, (120, 3))
    sd, n = TranslationalClearance(robot, OBSTACLES_3D)(x)
    ref, ref_n = signed_distances_coal(robot, x, OBSTACLES_3D)
    assert np.abs(sd - ref).max() < 1e-9
    assert np.abs(n - ref_n).max() < 1e-6


def test_closed_form_distances_and_degenerate_cores() -> None:
    # Circle robot (r 0.03) against a disc (r 0.1 at (0.5, 0.5)): |x − c| − 0.13, everywhere.
    disc = RoundedHull.circle([0.5, 0.5], 0.1, "disc")
    x = np.array([[0.5, 0.5], [0.5, 0.6], [0.9, 0.5], [0.5, 0.5 + 1e-13]])
    for cls in (PlanarClearance, TranslationalClearance):
        sd, _ = cls(ROBOTS_2D["circle"], [disc])(x)
        assert np.allclose(sd[:, 0], np.linalg.norm(x - 0.5, axis=1) - 0.13, atol=1e-15)
    # Capsule robot against a parallel capsule: the core difference is a segment.
    bar = RoundedHull.capsule([0.2, 0.5], [0.6, 0.5], 0.05, "bar")
    rob = RoundedHull.capsule([-0.05, 0.0], [0.05, 0.0], 0.02, "robot")
    pts = np.array([[0.4, 0.7], [0.0, 0.5], [0.8, 0.52], [0.4, 0.5]])
    want = [0.2 - 0.07, 0.15 - 0.07, np.hypot(0.15, 0.02) - 0.07, -0.07]
    for cls in (PlanarClearance, TranslationalClearance):
        assert np.allclose(cls(rob, [bar])(pts)[0][:, 0], want, atol=1e-15)
    # 3D: sphere robot against a sphere (a point core) and two capsules (a flat core).
    ball = RoundedHull.sphere([0.5, 0.5, 0.5], 0.1, "ball")
    x3 = np.array([[0.5, 0.5, 0.9], [0.5, 0.5, 0.5]])
    sd3, _ = TranslationalClearance(ROBOTS_3D["sphere"], [ball])(x3)
    assert np.allclose(sd3[:, 0], [0.4 - 0.13, -0.13], atol=1e-15)
    cap = RoundedHull.capsule([0.0, 0.0, 0.0], [0.0, 0.1, 0.0], 0.01, "robot")
    rod = RoundedHull.capsule([0.3, 0.5, 0.5], [0.7, 0.5, 0.5], 0.02, "rod")
    # The core difference is a 0.4 × 0.1 rectangle in the plane z = 0.5.
    x4 = np.array([[0.5, 0.45, 0.8], [0.5, 0.45, 0.5], [0.9, 0.45, 0.5]])
    sd4, _ = TranslationalClearance(cap, [rod])(x4)
    assert np.allclose(sd4[:, 0], [0.3 - 0.03, -0.03, 0.2 - 0.03], atol=1e-15)
    ref, _ = signed_distances_coal(cap, x4, [rod])
    assert np.allclose(sd4, ref, atol=1e-9)


def test_signed_distance_exact_fallback_for_small_rounded_shapes() -> None:
    # A 2 mm disc is outside coal's reliable range: the exact kernel answers.
    tiny = RoundedHull.circle([0.5, 0.5], 0.001, "tiny")
    assert not tiny.coal_reliable
    c = signed_distance(ConvexHull.box([0, 0], [0.06, 0.04]).at([0.5, 0.2]), tiny)
    assert np.isclose(c.distance, 0.3 - 0.02 - 0.001, atol=1e-15)
    assert np.allclose(c.point_b, [0.5, 0.499]) and np.allclose(c.point_a, [0.5, 0.22])
    assert np.allclose(c.normal, [0.0, -1.0])


ROUND_SCENE = """
dimension = 2
goal = [0.9, 0.1]
lower = [0.0, 0.0]
upper = [1.0, 1.0]
velocity_limit = 0.5
safety_distance = 0.02
[robot]
ROBOT
[[obstacles]]
name = "disc"
OBSTACLE
"""


def scene_text(robot: str, obstacle: str) -> str:
    return ROUND_SCENE.replace("ROBOT", robot).replace("OBSTACLE", obstacle)


def test_scene_keys_load_exact_shapes() -> None:
    scene = parse_scene(
        scene_text(
            "capsule = { start = [-0.02, 0.0], end = [0.02, 0.0], radius = 0.02 }",
            "circle = { center = [0.5, 0.5], radius = 0.15 }\nreference = [0.5, 0.45]",
        )
    )
    assert isinstance(scene.robot, RoundedHull) and scene.robot.name == "robot"
    hull = scene.obstacles[0].hull
    assert isinstance(hull, RoundedHull) and np.allclose(hull.world_reference, [0.5, 0.45])
    sd, _ = scene.distances([[0.5, 0.2]])
    assert np.isclose(sd[0, 0], 0.3 - 0.15 - 0.02, atol=1e-15)


@pytest.mark.parametrize(
    ("robot", "obstacle", "message"),
    [
        ("", "circle = { center = [0.5, 0.5], radius = 0.0 }", "circle.radius': must be > 0"),
        ("", "circle = { center = [0.5, 0.5], radius = -0.1 }", "circle.radius': must be > 0"),
        ("", "circle = { center = [0.5, 0.5], radius = nan }", "must be finite"),
        ("", "circle = { center = [0.5, 0.5] }", "circle.radius': missing"),
        ("", "circle = { center = [0.5, 0.5], r = 1 }", "circle.r': unknown key"),
        ("", "sphere = { center = [0.5, 0.5], radius = 0.1 }", "a 2D scene takes 'circle'"),
        ("", "capsule = { start = [0.5, 0.5], radius = 0.1 }", "capsule.end': missing"),
        ("", "capsule = { start = [0.5], end = [0.5, 0.6], radius = 0.1 }", "expected 2 numbers"),
        ("", "circle = { center = [0.5, 0.5], radius = 1e-14 }", "too small"),
        (
            "",
            "circle = { center = [0.5, 0.5], radius = 0.1 }\nbox = { center = [0.5, 0.5], "
            "size = [0.1, 0.1] }",
            "exactly one of",
        ),
        ("circle = { center = [0.5, 0.0], radius = 0.03 }", "", "must lie inside its hull"),
    ],
)
def test_bad_shape_keys_name_the_key(robot: str, obstacle: str, message: str) -> None:
    text = scene_text(
        robot or "circle = { center = [0.0, 0.0], radius = 0.03 }",
        obstacle or "circle = { center = [0.5, 0.5], radius = 0.1 }",
    )
    with pytest.raises(SceneError, match=message):
        parse_scene(text, "mine.toml")


def test_builder_writes_rounded_shapes() -> None:
    b = SceneBuilder(dimension=2, name="round").limits([0, 0], [1, 1]).goal([0.9, 0.1])
    b.velocity_limit(0.5).safety_distance(0.02).robot_ball(0.03)
    b.ball_obstacle("disc", [0.5, 0.5], 0.1).capsule_obstacle("pill", [0.2, 0.2], [0.4, 0.1], 0.05)
    scene = parse_scene(b.to_toml())
    assert [type(o.hull).__name__ for o in scene.obstacles] == ["RoundedHull"] * 2
    assert np.isclose(scene.distances([[0.5, 0.8]])[0][0, 0], 0.3 - 0.13, atol=1e-15)


def test_compiled_control_step_subtracts_the_radii() -> None:
    from lyapunov_policy.avoidance.modulation import avoid
    from lyapunov_policy.deploy.fast import ControlStep
    from lyapunov_policy.policy import AttractorPolicy, SpeedProfile

    scene = parse_scene(
        scene_text(
            "circle = { center = [0.0, 0.0], radius = 0.03 }",
            "circle = { center = [0.5, 0.5], radius = 0.15 }",
        )
    )
    speed = SpeedProfile.for_scene(scene.velocity_limit, scene.scale)
    mp = avoid(AttractorPolicy(scene.goal, speed), scene)
    step = ControlStep(mp)
    x = np.array([0.3, 0.62])
    step(x)
    assert np.allclose(step._sd, scene.fast_clearance(x[None])[0][0], atol=1e-15)
    assert np.allclose(step(x), mp.batch_velocity(x[None])[0], atol=1e-12)
