"""The exact batched clearance kernels: the planar kernel against the general one, its
plain-float twin against its batched form, and the scene's choice of kernel."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull as QHull

from lyapunov_policy.errors import GeometryError
from lyapunov_policy.scene.clearance import (
    PlanarClearance,
    TranslationalClearance,
    clearance_for,
)
from lyapunov_policy.scene.hull import ConvexHull
from lyapunov_policy.scene.scene import load_scene, parse_scene


def random_polygons(rng: np.random.Generator, n: int) -> list[ConvexHull]:
    out = []
    for j in range(n):
        c = rng.uniform(0.15, 0.85, 2)
        pts = c + rng.uniform(0.05, 0.2) * rng.uniform(-1, 1, (12, 2)) * rng.uniform(0.3, 1, 2)
        out.append(ConvexHull(pts[QHull(pts).vertices], name=f"o{j}"))
    return out


def random_robot(rng: np.random.Generator) -> ConvexHull:
    """A random convex polygon around the origin, rotated (the kernels keep its rotation)."""
    angles = np.sort(rng.uniform(0, 2 * np.pi, 7))
    radii = rng.uniform(0.02, 0.04, 7)[:, None]
    pts = radii * np.column_stack([np.cos(angles), np.sin(angles)])
    hull = ConvexHull.of_points(pts, name="robot")
    c, s = np.cos(0.3), np.sin(0.3)
    return ConvexHull(hull.vertices, name="robot", rotation=np.array([[c, -s], [s, c]]))


def cases():
    """(robot, obstacles, positions): the built-in 2D scenes and random polygons."""
    rng = np.random.default_rng(1)
    for name in ("hallway", "cross"):
        scene = load_scene(name)
        yield scene.robot, scene.obstacle_hulls, rng.uniform(-0.2, 1.2, (3000, 2))
    for _ in range(5):
        yield random_robot(rng), random_polygons(rng, 4), rng.uniform(-0.1, 1.1, (2000, 2))


@pytest.mark.parametrize("case", list(cases()), ids=lambda c: f"{len(c[1])}obs")
def test_planar_kernel_equals_translational_kernel(case) -> None:
    """Same distances (to 1e-12 m), normals, conventions and dtype, inside and outside."""
    robot, obstacles, x = case
    sd, n = PlanarClearance(robot, obstacles)(x)
    sd_ref, n_ref = TranslationalClearance(robot, obstacles)(x)
    assert sd.dtype == sd_ref.dtype == n.dtype == np.float64
    assert sd.shape == sd_ref.shape == (len(x), len(obstacles))
    assert n.shape == n_ref.shape == (len(x), len(obstacles), 2)
    assert np.abs(sd - sd_ref).max() < 1e-12
    assert np.abs(n - n_ref).max() < 1e-8
    assert (sd < 0).sum() > 20 and (sd > 0).sum() > 20  # both regimes exercised
    assert np.allclose(np.linalg.norm(n, axis=2), 1.0)
    # the normal points from the obstacle to the robot: moving along it increases sd
    out = sd > 1e-3
    step = sd[out]  # (K,)
    b, j = np.nonzero(out)
    moved = PlanarClearance(robot, obstacles)(x[b] + 1e-4 * n[b, j])[0][np.arange(len(b)), j]
    assert np.all(moved > step)


def test_planar_twin_equals_batched_kernel() -> None:
    """:meth:`PlanarClearance.components_one` (plain floats) equals :meth:`components` row by
    row, over many random positions inside, outside and next to the C-space vertices. Exactly
    on a vertex (a tie between two facets, broken by rounding) each may return either adjacent
    facet's normal; both are checked to be facet normals there."""
    rng = np.random.default_rng(2)
    for robot, obstacles, x in cases():
        pc = PlanarClearance(robot, obstacles)
        vertices = np.vstack([c.vertices for c in pc.minkowski])
        x = np.vstack([x[:500], vertices + rng.normal(0, 1e-9, vertices.shape), vertices])
        sd_b, nx_b, ny_b = pc.components(x)
        one = np.array([pc.components_one(x0, x1) for x0, x1 in x.tolist()])  # (B, J, 3)
        assert np.allclose(one[..., 0], sd_b, atol=1e-15, rtol=0)
        tie = np.zeros(x.shape[0], dtype=bool)
        tie[-len(vertices) :] = True
        assert np.allclose(one[~tie, :, 1], nx_b[~tie], atol=1e-12, rtol=0)
        assert np.allclose(one[~tie, :, 2], ny_b[~tie], atol=1e-12, rtol=0)
        for j, c in enumerate(pc.minkowski):  # on a vertex of C_j: a facet normal of C_j
            rows = np.flatnonzero(tie & (np.abs(sd_b[:, j]) < 1e-15))
            assert len(rows) >= len(c.vertices)
            for nrm in (one[rows, j, 1:], np.stack([nx_b[rows, j], ny_b[rows, j]], axis=1)):
                gap = np.abs(nrm[:, None, :] - c.facet_normals[None]).max(axis=2).min(axis=1)
                assert np.all(gap < 1e-12)


def test_scene_has_a_general_and_a_fast_exact_kernel() -> None:
    hallway = load_scene("hallway")
    assert isinstance(hallway.clearance, TranslationalClearance)
    assert isinstance(hallway.fast_clearance, PlanarClearance)
    assert hallway.clearance is hallway.clearance  # built once
    assert hallway.fast_clearance is hallway.fast_clearance
    x = np.random.default_rng(3).uniform(0, 1, (200, 2))
    sd, n = hallway.distances(x)
    ref_sd, ref_n = hallway.clearance(x)
    assert np.array_equal(sd, ref_sd) and np.array_equal(n, ref_n)
    assert np.array_equal(hallway.min_distance(x), ref_sd.min(axis=1))
    fast_sd, fast_n = hallway.fast_clearance(x)  # the same contract, to rounding
    np.testing.assert_allclose(fast_sd, sd, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast_n, n, rtol=0, atol=1e-9)
    shelf = load_scene("shelf")
    assert isinstance(shelf.clearance, TranslationalClearance)
    assert shelf.fast_clearance is shelf.clearance
    assert isinstance(clearance_for(shelf.robot, shelf.obstacle_hulls), TranslationalClearance)
    # both kernels expose the same C-space obstacles, in obstacle order
    for a, b in zip(hallway.fast_clearance.minkowski, hallway.clearance.minkowski, strict=True):
        assert np.array_equal(a.vertices, b.vertices)
    empty = parse_scene(
        "dimension = 2\ngoal = [0.5, 0.5]\nlower = [0, 0]\nupper = [1, 1]\n"
        "velocity_limit = 0.5\nsafety_distance = 0.0\n"
        "[robot]\nbox = { center = [0, 0], size = [0.1, 0.1] }\n"
    )
    assert empty.clearance is None
    assert empty.distances(x)[0].shape == (200, 0)
    assert np.all(empty.min_distance(x) == np.inf)


def test_planar_kernel_rejects_bad_input() -> None:
    shelf = load_scene("shelf")
    with pytest.raises(GeometryError, match="2D only"):
        PlanarClearance(shelf.robot, shelf.obstacle_hulls)
    hallway = load_scene("hallway")
    with pytest.raises(GeometryError, match="at least one obstacle"):
        PlanarClearance(hallway.robot, [])
    pc = hallway.clearance
    assert pc is not None
    with pytest.raises(GeometryError, match="shape"):
        pc(np.zeros((4, 3)))
    sd, n = pc(np.array([0.1, 0.1]))  # one position (d,) is a batch of one
    assert sd.shape == (1, 3) and n.shape == (1, 3, 2)


def test_large_batches_run_in_passes_with_the_same_result(monkeypatch) -> None:
    """TranslationalClearance splits a large batch into passes (bounded memory); the rows are
    independent, so the result is the same as one pass."""
    shelf = load_scene("shelf")
    kernel = shelf.clearance
    assert kernel is not None
    x = np.random.default_rng(5).uniform(shelf.lower, shelf.upper, (700, 3))
    one_pass = kernel(x)
    monkeypatch.setattr(TranslationalClearance, "ROWS_PER_PASS", 64)
    passes = kernel(x)
    assert np.array_equal(passes[0], one_pass[0]) and np.array_equal(passes[1], one_pass[1])
