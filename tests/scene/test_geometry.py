"""Signed distance: closed forms, independent references (QP, SAT), batched vs loop."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import minimize

from lyapunov_policy.errors import GeometryError
from lyapunov_policy.scene.geometry import (
    ConvexHull,
    TranslationalClearance,
    signed_distance,
    signed_distances_coal,
)

TOL = 1e-6


def box(center, size, angle=0.0):
    return ConvexHull.box(center, size, angle)


def regular_polygon(center, radius, n, phase=0.0):
    t = phase + 2 * np.pi * np.arange(n) / n
    return ConvexHull(np.column_stack([np.cos(t), np.sin(t)]) * radius + center)


def random_hull(rng, d, n, scale=0.3, center=None):
    c = rng.normal(size=d) if center is None else np.asarray(center, dtype=float)
    return ConvexHull.of_points(rng.normal(size=(n, d)) * scale + c)


# ---- independent references -----------------------------------------------------------------


def qp_distance(a: ConvexHull, b: ConvexHull) -> float:
    """min ‖Σλ_i a_i − Σμ_j b_j‖ over the two simplices (SLSQP, warm-started)."""
    pa, pb = a.world_vertices, b.world_vertices
    na, nb = len(pa), len(pb)

    def f(z):
        diff = z[:na] @ pa - z[na:] @ pb
        return diff @ diff

    def g(z):
        diff = z[:na] @ pa - z[na:] @ pb
        return np.concatenate([2 * pa @ diff, -2 * pb @ diff])

    z0 = np.concatenate([np.full(na, 1 / na), np.full(nb, 1 / nb)])
    cons = [
        {
            "type": "eq",
            "fun": lambda z: z[:na].sum() - 1,
            "jac": lambda z: np.r_[np.ones(na), np.zeros(nb)],
        },
        {
            "type": "eq",
            "fun": lambda z: z[na:].sum() - 1,
            "jac": lambda z: np.r_[np.zeros(na), np.ones(nb)],
        },
    ]
    res = minimize(
        f,
        z0,
        jac=g,
        bounds=[(0, 1)] * (na + nb),
        constraints=cons,
        method="SLSQP",
        options={"ftol": 1e-16, "maxiter": 1000},
    )
    return float(np.sqrt(max(res.fun, 0.0)))


def vertex_edge_distance_2d(a: ConvexHull, b: ConvexHull) -> float:
    """Separated convex polygons: the distance is attained between a vertex and an edge."""
    best = np.inf
    for p, q in ((a, b), (b, a)):
        v = q.world_vertices
        edges = list(zip(v, np.roll(v, -1, axis=0), strict=True))
        for x in p.world_vertices:
            for e0, e1 in edges:
                t = np.clip(np.dot(x - e0, e1 - e0) / np.dot(e1 - e0, e1 - e0), 0, 1)
                best = min(best, np.linalg.norm(x - (e0 + t * (e1 - e0))))
    return float(best)


def sat_depth(a: ConvexHull, b: ConvexHull) -> float:
    """Penetration depth by the separating-axis theorem over every candidate axis."""
    pa, pb = a.world_vertices, b.world_vertices
    axes = [a.facet_normals @ a.rotation.T, b.facet_normals @ b.rotation.T]
    if a.dimension == 3:
        ea = [pa[i] - pa[j] for i, j in itertools.combinations(range(len(pa)), 2)]
        eb = [pb[i] - pb[j] for i, j in itertools.combinations(range(len(pb)), 2)]
        cross = np.array([np.cross(u, w) for u in ea for w in eb])
        n = np.linalg.norm(cross, axis=1)
        axes.append(cross[n > 1e-9] / n[n > 1e-9, None])
    ax = np.vstack(axes)
    pa_p, pb_p = pa @ ax.T, pb @ ax.T
    overlap = np.minimum(pa_p.max(0) - pb_p.min(0), pb_p.max(0) - pa_p.min(0))
    return float(overlap.min())


# ---- closed-form cases -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("offset", "expected", "normal"),
    [
        ((1.5, 0.0), 0.5, (1, 0)),
        ((0.0, -1.25), 0.25, (0, -1)),
        ((0.8, 0.0), -0.2, (1, 0)),
        ((0.3, 0.9), -0.1, (0, 1)),
    ],
)
def test_box_box_2d_closed_form(offset, expected, normal):
    a = box(offset, (1.0, 1.0))
    b = box((0.0, 0.0), (1.0, 1.0))
    c = signed_distance(a, b)
    assert c.distance == pytest.approx(expected, abs=TOL)
    np.testing.assert_allclose(c.normal, normal, atol=1e-6)


def test_box_box_3d_closed_form_and_witnesses():
    a = box((0.0, 0.0, 2.0), (1.0, 1.0, 1.0))
    b = box((0.0, 0.0, 0.0), (2.0, 2.0, 2.0))
    c = signed_distance(a, b)
    assert c.distance == pytest.approx(0.5, abs=TOL)
    np.testing.assert_allclose(c.normal, [0, 0, 1], atol=1e-6)
    assert c.point_a[2] == pytest.approx(1.5, abs=TOL)
    assert c.point_b[2] == pytest.approx(1.0, abs=TOL)
    deep = signed_distance(a.at((0.0, 0.0, -1.2)), b)  # a is placed relative to its own frame
    assert deep.distance == pytest.approx(-(1.0 - 0.8 + 0.5), abs=TOL)  # a spans z ∈ [0.3, 1.3]


def test_rotated_box_corner_distance():
    # A square rotated 45° whose corner points at the other box: gap = offset − 0.5 − √2/2.
    a = box((2.0, 0.0), (1.0, 1.0), angle=np.pi / 4)
    b = box((0.0, 0.0), (1.0, 1.0))
    assert signed_distance(a, b).distance == pytest.approx(2.0 - 0.5 - np.sqrt(0.5), abs=TOL)


def test_box_versus_sphere_like_polygon():
    # A regular 64-gon with a vertex pointing at the box face: gap = centre distance − R − 0.5.
    disc = regular_polygon((0.0, 2.0), 0.7, 64, phase=-np.pi / 2)
    b = box((0.0, 0.0), (1.0, 1.0))
    assert signed_distance(disc, b).distance == pytest.approx(2.0 - 0.7 - 0.5, abs=TOL)
    # Overlapping by 0.1 along y.
    assert signed_distance(disc.at((0.0, -0.9)), b).distance == pytest.approx(-0.1, abs=TOL)


# ---- random hulls against references -----------------------------------------------------------


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("n_vertices", [4, 8, 20])
def test_random_separated_against_qp(d, n_vertices):
    rng = np.random.default_rng(10 * d + n_vertices)
    checked = 0
    while checked < 6:
        a = random_hull(rng, d, n_vertices, center=np.zeros(d))
        b = random_hull(rng, d, n_vertices, center=rng.normal(size=d) * 1.5)
        c = signed_distance(a, b)
        if c.distance < 0.05:
            continue
        assert c.distance == pytest.approx(qp_distance(a, b), abs=TOL)
        if d == 2:
            assert c.distance == pytest.approx(vertex_edge_distance_2d(a, b), abs=1e-9)
        # Witness points are on the hulls and realise the distance along the normal.
        assert np.linalg.norm(c.point_a - c.point_b) == pytest.approx(c.distance, abs=TOL)
        np.testing.assert_allclose(c.point_a - c.point_b, c.distance * c.normal, atol=1e-6)
        checked += 1


@pytest.mark.parametrize("d", [2, 3])
def test_random_penetrating_against_sat(d):
    rng = np.random.default_rng(d)
    checked = 0
    while checked < 8:
        a = random_hull(rng, d, 10, center=np.zeros(d))
        b = random_hull(rng, d, 10, center=rng.normal(size=d) * 0.15)
        c = signed_distance(a, b)
        if c.distance > -0.01:
            continue
        assert c.distance == pytest.approx(-sat_depth(a, b), abs=TOL)
        # Moving a along the normal by the depth brings it to contact.
        shifted = a.at(a.position + (-c.distance + 1e-4) * c.normal)
        assert signed_distance(shifted, b).distance == pytest.approx(1e-4, abs=1e-5)
        checked += 1


@pytest.mark.parametrize("d", [2, 3])
def test_symmetry(d):
    rng = np.random.default_rng(7 + d)
    for _ in range(10):
        a = random_hull(rng, d, 8)
        b = random_hull(rng, d, 8)
        ab, ba = signed_distance(a, b), signed_distance(b, a)
        assert ab.distance == pytest.approx(ba.distance, abs=TOL)
        np.testing.assert_allclose(ab.normal, -ba.normal, atol=1e-5)


def test_normal_stays_correct_through_contact():
    # Slide a box towards another through contact into penetration: the normal never flips.
    b = box((0.0, 0.0), (1.0, 1.0))
    a = box((0.0, 0.0), (0.4, 0.4))
    for x in np.linspace(1.5, 0.5, 21):
        c = signed_distance(a.at((x, 0.1)), b)
        assert c.distance == pytest.approx(x - 0.7, abs=TOL)
        np.testing.assert_allclose(c.normal, [1.0, 0.0], atol=1e-6)


def test_repeated_queries_do_not_return_stale_results():
    b = box((0.0, 0.0), (1.0, 1.0))
    a = box((0.0, 0.0), (0.2, 0.2))
    far = signed_distance(a.at((3.0, 0.0)), b).distance
    near = signed_distance(a.at((0.65, 0.0)), b).distance
    inside = signed_distance(a.at((0.3, 0.0)), b).distance
    assert (far, near, inside) == pytest.approx((2.4, 0.05, -0.3), abs=TOL)


# ---- batched form ------------------------------------------------------------------------------


@pytest.mark.parametrize("d", [2, 3])
def test_batched_equals_coal_loop(d):
    rng = np.random.default_rng(100 + d)
    robot = random_hull(rng, d, 8, scale=0.1, center=np.zeros(d))
    obstacles = [random_hull(rng, d, 12, scale=0.3) for _ in range(4)]
    x = rng.normal(size=(60, d))
    tc = TranslationalClearance(robot, obstacles)
    dist, normal = tc(x)
    ref_d, ref_n = signed_distances_coal(robot, x, obstacles)
    assert dist.shape == (60, 4) and normal.shape == (60, 4, d)
    np.testing.assert_allclose(dist, ref_d, atol=TOL)
    np.testing.assert_allclose(normal, ref_n, atol=1e-5)
    assert (dist < 0).any() and (dist > 0).any()  # both regimes exercised
    np.testing.assert_allclose(tc.min_distance(x), ref_d.min(axis=1), atol=TOL)


def test_batched_single_equals_batch_rows():
    robot = box((0.0, 0.0), (0.1, 0.1))
    tc = TranslationalClearance(robot, [box((1.0, 0.0), (0.5, 0.5)), box((0.0, 1.0), (0.3, 0.2))])
    xs = np.array([[0.2, 0.3], [0.9, 0.1], [0.0, 0.95]])
    batch_d, batch_n = tc(xs)
    for i, x in enumerate(xs):
        d1, n1 = tc(x)
        np.testing.assert_array_equal(d1[0], batch_d[i])
        np.testing.assert_array_equal(n1[0], batch_n[i])


# ---- validation ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("points", "message"),
    [
        ([[0, 0], [1, 1], [2, 2]], "degenerate"),
        ([[0, 0], [1, 0]], "at least 3"),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], "degenerate"),
        ([[0, 0], [2, 0], [0.5, 0.5], [2, 2], [0, 2]], "not convex"),
        ([[0, 0], [np.nan, 0], [0, 1]], "NaN"),
        ([[0, 0, 0, 0], [1, 0, 0, 0], [0, 1, 0, 0]], "shape"),
    ],
)
def test_bad_hulls_raise_clear_errors(points, message):
    with pytest.raises(GeometryError, match=message):
        ConvexHull(points, name="bad")


def test_points_on_edges_are_accepted_and_dropped():
    h = ConvexHull([[0, 0], [1, 0], [2, 0], [2, 2], [0, 2]])
    assert len(h.vertices) == 4


def test_box_validation_and_contains():
    with pytest.raises(GeometryError, match="side length"):
        ConvexHull.box((0, 0), (1, 0))
    h = ConvexHull.box((0, 0, 0), (2, 2, 2), (0.0, 0.0, np.pi / 4))
    assert h.contains([[0, 0, 0]])[0]
    assert h.contains([[1.3, 0, 0]])[0]  # inside the rotated corner region
    assert not h.contains([[1.3, 1.3, 0]])[0]
    with pytest.raises(GeometryError, match="dimensions"):
        signed_distance(ConvexHull.box((0, 0), (1, 1)), h)
